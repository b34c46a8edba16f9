"""QuadratureDecoder in amaranth.sim: counting, direction, filter, illegal transitions."""

import pytest
from amaranth.sim import Simulator

from odoscope.rtl.quadrature import QuadratureDecoder, latency

FORWARD = [(0, 0), (1, 0), (1, 1), (0, 1)]


def waveform(steps, spacing, start=(0, 0)):
    """Pin levels per clock for a list of +1/-1 steps, one every ``spacing`` clocks."""
    state = FORWARD.index(start)
    levels = [FORWARD[state]] * spacing
    for s in steps:
        state = (state + s) % 4
        levels += [FORWARD[state]] * spacing
    return levels


def run(levels, filter_cycles=3, clear_at=None):
    """Drive pin levels, one per clock; return (count, error, error_count) per clock."""
    dut = QuadratureDecoder(error_width=3)
    out = []

    async def tb(ctx):
        ctx.set(dut.filter_cycles, filter_cycles)
        for i, (a, b) in enumerate(levels + [levels[-1]] * 12):
            ctx.set(dut.a, a)
            ctx.set(dut.b, b)
            ctx.set(dut.clear, i == clear_at)
            await ctx.tick()
            out.append((ctx.get(dut.count), ctx.get(dut.error), ctx.get(dut.error_count),
                        ctx.get(dut.error_flag)))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return out


@pytest.mark.parametrize("filter_cycles", [0, 1, 3, 7])
def test_counts_every_edge_in_both_directions(filter_cycles):
    steps = [1] * 9 + [-1] * 4 + [1] * 2
    out = run(waveform(steps, max(filter_cycles, 1) + 1), filter_cycles)
    counts = [c for c, *_ in out if c]
    assert counts == steps
    assert not any(e for _, e, _, _ in out)


def test_count_latency_matches_the_documented_value():
    for f in (0, 2, 5):
        levels = [(0, 0)] * 4 + [(1, 0)] * 20
        out = run(levels, f)
        first = next(i for i, (c, *_) in enumerate(out) if c)
        # level set before tick i is sampled at edge i; out[i] is read after tick i
        assert first - 4 == latency(f) - 1


def test_glitches_shorter_than_the_filter_are_ignored():
    levels = [(0, 0)] * 5
    for width in (1, 2):
        levels += [(1, 0)] * width + [(0, 0)] * 6 + [(0, 1)] * width + [(0, 0)] * 6
    out = run(levels, filter_cycles=3)
    assert not any(c for c, *_ in out)


def test_pulse_as_long_as_the_filter_passes():
    levels = [(0, 0)] * 5 + [(1, 0)] * 3 + [(0, 0)] * 8
    counts = [c for c, *_ in run(levels, filter_cycles=3) if c]
    assert counts == [1, -1]


def test_illegal_transition_flags_and_counts_nothing():
    levels = [(0, 0)] * 5 + [(1, 1)] * 8 + [(0, 0)] * 8 + [(1, 0)] * 8
    out = run(levels, filter_cycles=2)
    assert [c for c, *_ in out if c] == [1]
    assert sum(e for _, e, _, _ in out) == 2
    assert out[-1][2] == 2 and out[-1][3] == 1


def test_error_counter_saturates_and_clears():
    levels = [(0, 0)] * 3
    for _ in range(10):
        levels += [(1, 1)] * 3 + [(0, 0)] * 3
    out = run(levels, filter_cycles=1)
    assert max(n for _, _, n, _ in out) == 7  # 3-bit counter
    out = run(levels, filter_cycles=1, clear_at=len(levels) + 2)
    assert out[-1][2] == 0 and out[-1][3] == 0


def steady(period: float, n_edges: int, phase: float):
    """Pin levels per clock of a steady forward encoder, one edge every ``period``
    clocks (real time, sampled at whole clocks with ``phase``)."""
    times = [phase + 6 + period * k for k in range(n_edges)]
    levels, k = [], 0
    for c in range(int(times[-1]) + 2):
        while k < n_edges and times[k] <= c:
            k += 1
        levels.append(FORWARD[k % 4])
    return levels


@pytest.mark.parametrize("phase", [0.0, 0.3, 0.7])
def test_documented_maximum_rate_is_counted_without_loss(phase):
    # an edge every F/2 clocks: each channel holds exactly F clocks
    out = run(steady(1.5, 300, phase), filter_cycles=3)
    assert sum(c for c, *_ in out) == 300 and not any(e for _, e, _, _ in out)


def test_above_the_maximum_rate_counts_are_lost():
    out = run(steady(1.4, 300, 0.5), filter_cycles=3)
    assert sum(c for c, *_ in out) < 300


def test_parameters_are_checked(refused):
    for name, lo, hi in (("filter_width", 1, 16), ("error_width", 1, 32)):
        for bad in (lo - 1, hi + 1, 8.0, "8", None):
            refused(lambda name=name, bad=bad: QuadratureDecoder(**{name: bad}),
                    f"{name} must be an integer in {lo}..{hi}, not {bad!r}")


def test_errors_are_tracked_only_while_asked():
    dut = QuadratureDecoder(error_width=3)
    flags = []

    async def tb(ctx):
        ctx.set(dut.filter_cycles, 1)
        levels = [(0, 0)] * 4 + [(1, 1)] * 4 + [(0, 0)] * 4 + [(1, 1)] * 4 + [(0, 0)] * 6
        for i, (a, b) in enumerate(levels):
            ctx.set(dut.track_errors, i < 10)
            ctx.set(dut.a, a)
            ctx.set(dut.b, b)
            await ctx.tick()
            flags.append((ctx.get(dut.error), ctx.get(dut.error_count)))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    assert sum(e for e, _ in flags) == 4  # the strobe always fires
    assert flags[-1][1] == 1  # only the first, tracked one is counted
