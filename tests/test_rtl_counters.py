"""OdometerCounters in amaranth.sim against the contract in its docstring, clock by clock."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.rtl.counters import OdometerCounters


def wrap(value: int, width: int) -> int:
    """Two's complement wrap of ``value`` to ``width`` bits."""
    value &= (1 << width) - 1
    return value - (1 << width) if value >> (width - 1) else value


def simulate(inputs, long_width=32, short_width=20):
    """Drive (count, enable, sample, arm) per clock; returns (long, long_next, short_next)
    read in each clock before its edge."""
    dut = OdometerCounters(long_width, short_width)
    out = []

    async def tb(ctx):
        for count, enable, sample, arm in inputs:
            ctx.set(dut.count, count)
            ctx.set(dut.enable, enable)
            ctx.set(dut.sample, sample)
            ctx.set(dut.arm, arm)
            out.append((ctx.get(dut.long), ctx.get(dut.long_next), ctx.get(dut.short_next)))
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return out


def reference(inputs, long_width=32, short_width=20):
    long = short = 0
    out = []
    for count, enable, sample, arm in inputs:
        step = count if enable else 0
        long_next, short_next = wrap(long + step, long_width), wrap(short + step, short_width)
        out.append((long, long_next, short_next))
        if arm:
            long = short = 0
        else:
            long = long_next
            short = 0 if sample else short_next
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_inputs_follow_the_contract(seed):
    r = np.random.default_rng(seed)
    n = 400
    inputs = list(zip(r.integers(-1, 2, n).tolist(), (r.random(n) < 0.9).tolist(),
                      (r.random(n) < 0.05).tolist(), (r.random(n) < 0.01).tolist(),
                      strict=True))
    assert simulate(inputs) == reference(inputs)


def test_counts_of_the_sample_and_arm_clocks():
    # three counts, then a sample clock that also counts: the short counter restarts at 0
    # (that count is discarded), the long counter keeps it; arm drops its clock's count
    inputs = [(1, 1, 0, 0)] * 3 + [(1, 1, 1, 0), (1, 1, 0, 0), (1, 1, 0, 1), (0, 1, 0, 0)]
    out = simulate(inputs)
    assert [o[1] for o in out] == [1, 2, 3, 4, 5, 6, 0]
    assert [o[2] for o in out] == [1, 2, 3, 4, 1, 2, 0]
    assert out == reference(inputs)


def test_disabled_odometer_does_not_count():
    inputs = [(1, 0, 0, 0)] * 5 + [(-1, 1, 0, 0)] * 2
    out = simulate(inputs)
    assert out[-1] == (-1, -2, -2)


def test_long_counter_wraps_at_its_width():
    inputs = [(1, 1, 0, 0)] * 9 + [(-1, 1, 0, 0)] * 20
    assert simulate(inputs, long_width=4, short_width=6) == reference(inputs, 4, 6)
    assert simulate(inputs, 4, 6)[7][1] == -8  # 7 + 1 wraps in 4 bits


def test_parameters_are_checked(refused):
    for name, lo, hi in (("long_width", 2, 64), ("short_width", 2, 32)):
        for bad in (lo - 1, hi + 1, 20.0, "20", True):
            refused(lambda name=name, bad=bad: OdometerCounters(**{name: bad}),
                    f"{name} must be an integer in {lo}..{hi}, not {bad!r}")
