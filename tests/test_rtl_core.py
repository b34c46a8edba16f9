"""SamplingCore in amaranth.sim against the golden model, bit for bit."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.host.format import SessionHeader
from odoscope.rtl.core import SamplingCore
from odoscope.rtl.quadrature import latency
from odoscope.sim import golden
from odoscope.sim.encoder import QuadratureWaveform, expected_stream
from odoscope.sim.streams import CountStream

FILTER = 2


def random_stream(rng, n, steps, period, reverse=False):
    """Counts slow enough for the byte stream to keep up (a record is 40 + 4 N bytes)."""
    hi = period // 8
    lo = -hi if reverse else 0
    return CountStream(rng.integers(lo, hi + 1, (steps, n)), period)


def simulate_core(n, sd, waves, n_cycles, enable_mask=None, ready=lambda t: True,
                  arm_at=(0,), stop_at=(), short_width=20, trace=False):
    """Run a SamplingCore on ``waves``; arm in the clocks ``arm_at``, stop in ``stop_at``.
    Returns (header, records) or, with ``trace``, (header, records, per-clock trace)."""
    dut = SamplingCore(n, short_width=short_width)
    levels = [w.levels(n_cycles + 1) for w in waves]
    out = bytearray()
    log = []

    async def tb(ctx):
        ctx.set(dut.sd, sd)
        ctx.set(dut.enable_mask, (1 << n) - 1 if enable_mask is None else enable_mask)
        ctx.set(dut.filter_cycles, FILTER)
        ctx.set(dut.imu_timeout, 1000)
        for t in range(n_cycles + 60 * 16 * 4):
            ctx.set(dut.arm, t in arm_at)
            ctx.set(dut.stop, t in stop_at)
            if t <= n_cycles:
                ctx.set(dut.enc_a, sum(int(lv[t, 0]) << i for i, lv in enumerate(levels)))
                ctx.set(dut.enc_b, sum(int(lv[t, 1]) << i for i, lv in enumerate(levels)))
            r = ready(t)
            ctx.set(dut.records.ready, r)
            if r and ctx.get(dut.records.valid):
                out.append(ctx.get(dut.records.payload))
            if trace:
                log.append({"armed": ctx.get(dut.armed), "busy": ctx.get(dut.busy),
                            "samples": ctx.get(dut.sample_count), "bytes": len(out),
                            "qep_flags": ctx.get(dut.qep_error_flags),
                            "qep_counts": ctx.get(dut.qep_error_counts.as_value())})
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    header = SessionHeader(n, max(sd, 1), (80000.0,) * n,
                           tuple(360.0 * i / n for i in range(n)), 0.1, enable_mask=enable_mask)
    records = np.frombuffer(bytes(out), header.record.dtype)
    return (header, records, log) if trace else (header, records)


def waves_for(stream, shift=8):
    lat = latency(FILTER)
    waves = []
    for i in range(stream.n_odometers):
        c, s = stream.edges(i)
        waves.append(QuadratureWaveform.from_counts(c + shift + lat, s, lat))
    return waves


@pytest.mark.parametrize("seed,n,reverse", [(1, 3, False), (2, 4, True), (3, 1, False)])
def test_core_matches_golden_model(seed, n, reverse):
    rng = np.random.default_rng(seed)
    stream = random_stream(rng, n, 40, 64, reverse)
    waves = waves_for(stream)
    n_cycles = stream.n_cycles + 20
    header, got = simulate_core(n, 9, waves, n_cycles)
    want = golden.run(header, expected_stream(waves, n_cycles))
    assert len(want) > 5
    assert np.array_equal(got, want)


def test_parameters_are_checked(refused):
    refused(lambda: SamplingCore(0), "n_odometers must be in 1..16, not 0")
    refused(lambda: SamplingCore(17), "n_odometers must be in 1..16, not 17")
    refused(lambda: SamplingCore(3, short_width=1), "short_width must be at least 2")


def test_core_matches_golden_model_under_back_pressure_with_an_enable_mask():
    rng = np.random.default_rng(7)
    stream = random_stream(rng, 3, 40, 64)
    waves = waves_for(stream)
    n_cycles = stream.n_cycles + 20
    stall = rng.random(n_cycles + 60 * 16 * 4) < 0.5
    header, got = simulate_core(3, 7, waves, n_cycles, enable_mask=0b101,
                                ready=lambda t: not stall[t])
    want = golden.run(header, expected_stream(waves, n_cycles))
    assert len(want) > 5
    assert np.array_equal(got, want)


def session_stream(waves, n_cycles, armed_at):
    """What the golden model sees of a session armed at ``armed_at`` (its cycle 0)."""
    full = expected_stream(waves, n_cycles)
    return CountStream(full.counts[armed_at:], 1)


def test_arm_is_refused_while_the_previous_sessions_records_are_buffered():
    rng = np.random.default_rng(11)
    stream = CountStream(rng.integers(0, 5, (60, 2)), 64)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    stop, early_arm, t2 = 1800, 1810, 2600  # reader stalls until 2000, drains by ~2500
    header, got, log = simulate_core(2, 6, waves, n, arm_at=(0, early_arm, t2),
                                     stop_at=(stop,), ready=lambda t: t > 2000, trace=True)
    assert log[early_arm]["busy"] and not log[early_arm + 1]["armed"]
    assert not log[t2]["busy"] and log[t2 + 1]["armed"]
    first = golden.run(header, session_stream(waves, stop, 0))
    second = golden.run(header, session_stream(waves, n, t2))
    assert len(first) > 5 and len(second) > 5
    assert np.array_equal(got[: len(first)], first)
    assert np.array_equal(got[len(first):], second)


def test_stop_takes_its_own_clock_and_nothing_after():
    stream = CountStream(np.full((40, 3), 4), 48)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    stop = 900
    header, got, log = simulate_core(3, 8, waves, n, stop_at=(stop,), trace=True)
    want = golden.run(header, session_stream(waves, stop, 0))
    assert len(want) > 5 and np.array_equal(got, want)
    assert log[stop]["armed"] and not log[stop + 1]["armed"]
    assert log[-1]["samples"] == len(want)


def test_sd_zero_takes_no_samples():
    waves = waves_for(CountStream(np.full((20, 2), 4), 48))
    _, got, log = simulate_core(2, 0, waves, 1000, trace=True)
    assert len(got) == 0 and log[-1]["samples"] == 0


@pytest.mark.parametrize("short_width,sd", [(4, 7), (8, 127), (8, 1)])
def test_short_width_is_generic_up_to_the_largest_sd(short_width, sd):
    rng = np.random.default_rng(short_width + sd)
    # mostly forward with some reverse, at most one record per 48 clocks on average
    lo, hi = (-1, 1) if sd == 1 else (-2, 8)
    stream = CountStream(rng.integers(lo, hi + 1, (60 if sd < 100 else 400, 3)), 64)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    header, got = simulate_core(3, sd, waves, n, short_width=short_width)
    want = golden.run(header, expected_stream(waves, n))
    assert len(want) >= 5 and np.array_equal(got, want)


def test_illegal_transitions_at_arm_are_ignored_and_after_it_counted():
    lat = latency(FILTER)
    counts = CountStream(np.full((30, 2), 3), 48)
    # an illegal transition whose error strobe falls in the arm clock of the second
    # session, and two more in it, all on odometer 0
    t2 = 400
    c, st = counts.edges(0)
    cycles = c + 8 + lat
    k_arm = int(np.searchsorted(cycles, t2))
    cycles[k_arm:] += t2 - cycles[k_arm]  # move a count to the arm clock
    w0 = QuadratureWaveform.from_counts(np.unique(cycles), st[: len(np.unique(cycles))], lat)
    w0 = w0.with_illegal(k_arm + 9).with_illegal(k_arm + 3).with_illegal(k_arm)
    c1, s1 = counts.edges(1)
    w1 = QuadratureWaveform.from_counts(c1 + 8 + lat, s1, lat)
    assert t2 in w0.error_cycles.tolist()
    n = counts.n_cycles + 20
    header, got, log = simulate_core(2, 5, [w0, w1], n, arm_at=(0, t2), stop_at=(t2 - 10,),
                                     trace=True)
    assert log[t2 + 1]["qep_flags"] == 0 and log[t2 + 1]["qep_counts"] == 0
    assert log[-1]["qep_counts"] & 0xFFFF == 2 and log[-1]["qep_flags"] == 0b01
    errors = w0.error_cycles - t2
    want = golden.run(header, session_stream([w0, w1], n, t2), qep_error_cycles=errors)
    first = golden.run(header, session_stream([w0, w1], t2 - 10, 0))
    assert np.array_equal(got[len(first):], want)
    assert (want["status"] & 2).any()
