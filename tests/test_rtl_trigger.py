"""DistanceTrigger in amaranth.sim: any enabled odometer at +-Sd gives one sample."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.rtl.trigger import DistanceTrigger


def simulate(n, cases, short_width=20):
    """Each case: (short_next list, enable_mask, sd, active); returns
    (sample, forward, reverse, mask) per case."""
    dut = DistanceTrigger(n, short_width)
    out = []

    async def tb(ctx):
        for short, enable_mask, sd, active in cases:
            for i, c in enumerate(short):
                ctx.set(dut.short_next[i], c)
            ctx.set(dut.enable_mask, enable_mask)
            ctx.set(dut.sd, sd)
            ctx.set(dut.active, active)
            out.append((ctx.get(dut.sample), ctx.get(dut.forward), ctx.get(dut.reverse),
                        ctx.get(dut.mask)))
            await ctx.delay(1e-6)

    sim = Simulator(dut)
    sim.add_testbench(tb)
    sim.run()
    return out


def reference(short, enable_mask, sd, active):
    en = [active and (enable_mask >> i) & 1 for i in range(len(short))]
    up = [e and c >= sd for e, c in zip(en, short, strict=True)]
    down = [e and c <= -sd for e, c in zip(en, short, strict=True)]
    mask = sum(1 << i for i, (u, d) in enumerate(zip(up, down, strict=True)) if u or d)
    forward = int(any(up))
    return int(any(up) or any(down)), forward, int(not forward and any(down)), mask


@pytest.mark.parametrize("n", [1, 3, 8, 16])
def test_random_candidates_follow_the_contract(n):
    r = np.random.default_rng(n)
    cases = []
    for _ in range(300):
        sd = int(r.integers(1, 40))
        short = r.integers(-sd - 2, sd + 3, n).tolist()
        cases.append((short, int(r.integers(0, 1 << n)), sd, int(r.random() < 0.9)))
    assert simulate(n, cases) == [reference(*c) for c in cases]


def test_several_odometers_at_sd_give_one_sample_with_all_in_the_mask():
    out = simulate(3, [([10, 10, 9], 0b111, 10, 1), ([10, 12, 11], 0b111, 10, 1)])
    assert out == [(1, 1, 0, 0b011), (1, 1, 0, 0b111)]


def test_forward_wins_over_reverse_in_one_clock():
    assert simulate(2, [([-5, 5], 0b11, 5, 1)]) == [(1, 1, 0, 0b11)]
    assert simulate(2, [([-5, 4], 0b11, 5, 1)]) == [(1, 0, 1, 0b01)]


def test_disabled_or_inactive_never_triggers():
    out = simulate(3, [([50, 50, 50], 0b000, 5, 1), ([50, -50, 50], 0b111, 5, 0),
                       ([50, 0, 0], 0b110, 5, 1)])
    assert out == [(0, 0, 0, 0)] * 3


def test_parameters_are_checked(refused):
    for bad in (0, 17, 3.0, "3"):
        refused(lambda bad=bad: DistanceTrigger(bad),
                f"n_odometers must be an integer in 1..16, not {bad!r}")
    for bad in (1, 33, 20.0):
        refused(lambda bad=bad: DistanceTrigger(3, bad),
                f"short_width must be an integer in 2..32, not {bad!r}")
