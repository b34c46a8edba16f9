"""PowerOnReset in amaranth.sim: reset while the PLL is unlocked, exactly hold_cycles
(+ the synchroniser's two flip-flops) after lock, asynchronous assertion by the button
and by a lost lock, synchronous release every time."""

from __future__ import annotations

import pytest
from amaranth.sim import Simulator

from odoscope.rtl.boards.power_on_reset import PowerOnReset

SYNC_STAGES = 2  # amaranth.lib.cdc.ResetSynchronizer's default


def trace(hold: int, events: dict[int, dict[str, int]], clocks: int) -> list[int]:
    """``rst`` just after each clock edge 0..clocks-1, with inputs set from
    ``events`` (clock index -> {port: value}) just after that clock's edge."""
    dut = PowerOnReset(hold)
    out = []

    async def tb(ctx):
        for t in range(clocks):
            for port, value in events.get(t, {}).items():
                ctx.set(getattr(dut, port), value)
            out.append(ctx.get(dut.rst))
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return out


def release_clock(levels: list[int], start: int) -> int:
    """The first index at or after ``start`` where rst is low."""
    return next(i for i in range(start, len(levels)) if not levels[i])


@pytest.mark.parametrize("hold", [1, 5, 40])
def test_held_for_hold_cycles_after_lock(hold):
    lock_at = 7
    rst = trace(hold, {0: {"locked": 0}, lock_at: {"locked": 1}}, lock_at + hold + 20)
    assert all(rst[:lock_at + 1])
    release = release_clock(rst, lock_at)
    assert release - lock_at == SYNC_STAGES + hold
    assert not any(rst[release:])


def test_unlocked_forever_is_reset_forever():
    assert all(trace(3, {}, 200))


@pytest.mark.parametrize("cause", ["button", "lost_lock"])
def test_asserts_at_once_and_releases_synchronously(cause):
    hold = 6
    events = {0: {"locked": 1}}
    press = 40
    if cause == "button":
        events[press] = {"button": 1}
        events[press + 3] = {"button": 0}
    else:
        events[press] = {"locked": 0}
        events[press + 3] = {"locked": 1}
    rst = trace(hold, events, 80)
    assert not rst[press - 1]
    # Asynchronous: rst is high in the same clock the cause appeared, before an edge.
    assert rst[press] == 1
    assert all(rst[press:press + 3])
    assert release_clock(rst, press) - (press + 3) == SYNC_STAGES + hold


def test_parameter_checked(refused):
    refused(lambda: PowerOnReset(0), "hold_cycles must be an integer in 1..4294967295, not 0")
