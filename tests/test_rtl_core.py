"""SamplingCore in amaranth.sim against the golden model, bit for bit."""

from dataclasses import replace

import numpy as np
import pytest
from amaranth.hdl import Module
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out
from amaranth.sim import Simulator

from odoscope.host.format import SessionHeader, Status
from odoscope.rtl.core import SamplingCore
from odoscope.rtl.core_interface import CoreControlSignature, CoreStatusSignature
from odoscope.rtl.layout import RECORD_BEAT, imu_struct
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
                  arm_at=(0,), stop_at=(), short_width=20, trace=False, config_at=None,
                  tail=60 * 16 * 4):
    """Run a SamplingCore on ``waves``; arm in the clocks ``arm_at``, stop in ``stop_at``;
    ``config_at[t]``: control values (``sd``, ``enable_mask``) written in clock t and
    held. Checks the record stream's framing (``last`` on each record's final byte, end
    beats only between sessions) and returns (header, records) or, with ``trace``,
    (header, records, per-clock trace with the clocks of the end beats in ``ends``)."""
    dut = SamplingCore(n, short_width=short_width)
    levels = [w.levels(n_cycles + 1) for w in waves]
    out = bytearray()
    log = []
    ends = []
    mask = (1 << n) - 1 if enable_mask is None else enable_mask

    async def tb(ctx):
        ctx.set(dut.control.sd, sd)
        ctx.set(dut.control.enable_mask, mask)
        ctx.set(dut.control.filter_cycles, FILTER)
        ctx.set(dut.control.imu_timeout, 1000)
        record_bytes = 36 + 4 * n
        for t in range(n_cycles + tail):
            for name, value in (config_at or {}).get(t, {}).items():
                ctx.set(getattr(dut.control, name), value)
            ctx.set(dut.control.arm, t in arm_at)
            ctx.set(dut.control.stop, t in stop_at)
            if t <= n_cycles:
                ctx.set(dut.enc_a, sum(int(lv[t, 0]) << i for i, lv in enumerate(levels)))
                ctx.set(dut.enc_b, sum(int(lv[t, 1]) << i for i, lv in enumerate(levels)))
            r = ready(t)
            ctx.set(dut.records.ready, r)
            if r and ctx.get(dut.records.valid):
                beat = ctx.get(dut.records.payload)
                if beat.end:
                    assert len(out) % record_bytes == 0 and not beat.last and not beat.data
                    ends.append(t)
                else:
                    assert beat.last == (len(out) % record_bytes == record_bytes - 1)
                    out.append(beat.data)
            if trace:
                st = dut.status
                log.append({"armed": ctx.get(st.armed), "busy": ctx.get(st.busy),
                            "samples": ctx.get(st.sample_count), "bytes": len(out),
                            "overflows": ctx.get(st.overflow_count),
                            "written": ctx.get(st.records_written),
                            "qep_flags": ctx.get(st.qep_error_flags),
                            "qep_counts": ctx.get(st.qep_error_counts.as_value()),
                            "ends": list(ends)})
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
    for bad in (0, 17, 3.0, "3", True):
        refused(lambda bad=bad: SamplingCore(bad),
                f"n_odometers must be an integer in 1..16, not {bad!r}")
    for name, lo, hi in (("short_width", 2, 32), ("filter_width", 1, 16),
                         ("error_width", 1, 32), ("timeout_width", 1, 32)):
        for bad in (lo - 1, hi + 1, float(lo)):
            refused(lambda name=name, bad=bad: SamplingCore(3, **{name: bad}),
                    f"{name} must be an integer in {lo}..{hi}, not {bad!r}")
    for bad in (44, 50, 1 << 17):
        refused(lambda bad=bad: SamplingCore(3, buffer_bytes=bad),
                f"buffer_bytes must be a multiple of 4 in 48..65536 (at least one record), "
                f"not {bad}")


def test_control_and_status_are_typed_signatures():
    core = SamplingCore(4, short_width=12, filter_width=5, error_width=7, timeout_width=20)
    members = core.signature.members
    assert members["control"].signature == CoreControlSignature(
        4, short_width=12, filter_width=5, timeout_width=20).flip()
    assert members["status"].signature == CoreStatusSignature(4, error_width=7)
    assert members["records"].signature == stream.Signature(RECORD_BEAT)
    assert members["imu"].signature == stream.Signature(imu_struct()).flip()
    assert len(core.control.sd) == 11 and len(core.control.imu_timeout) == 20
    assert len(core.status.qep_error_counts.as_value()) == 28

    class Controller(wiring.Component):  # a stand-in for the command link
        control: Out(CoreControlSignature(4, short_width=12, filter_width=5,
                                          timeout_width=20))
        status: In(CoreStatusSignature(4, error_width=7))

        def elaborate(self, platform):
            return Module()

    m = Module()
    m.submodules.core = core
    m.submodules.ctrl = ctrl = Controller()
    with pytest.raises(wiring.ConnectionError):  # widths that do not agree do not connect
        wiring.connect(m, CoreControlSignature(4).create(), core.control)
    wiring.connect(m, ctrl.control, core.control)
    wiring.connect(m, ctrl.status, core.status)
    armed = []

    async def tb(ctx):
        ctx.set(ctrl.control.arm, 1)
        await ctx.tick()
        ctx.set(ctrl.control.arm, 0)
        armed.append(ctx.get(ctrl.status.armed))
        ctx.set(ctrl.control.stop, 1)
        await ctx.tick()
        armed.append(ctx.get(ctrl.status.armed))
        armed.append(ctx.get(ctrl.status.busy))  # the end beat waits for the reader

    sim = Simulator(m)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    assert armed == [1, 0, 1]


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


def test_sd_and_enable_mask_written_during_a_session_change_nothing_until_the_next_arm():
    # the trigger uses the values latched at arm: new ones written mid-session take
    # effect only at the next arm
    rng = np.random.default_rng(21)
    stream = random_stream(rng, 3, 60, 64)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    t1, t2 = 1200, 2500
    header, got = simulate_core(3, 9, waves, n, enable_mask=0b101,
                                config_at={t1: {"sd": 4}, t2: {"enable_mask": 0b010}})
    want = golden.run(header, expected_stream(waves, n))
    assert len(want) > 10 and np.array_equal(got, want)
    # the changes would have mattered: live values give other records from t1 on
    live_sd = golden.run(replace(header, sampling_distance=4), expected_stream(waves, n))
    assert not np.array_equal(live_sd["timestamp"][live_sd["timestamp"] > t1],
                              want["timestamp"][want["timestamp"] > t1])
    live_mask = golden.run(replace(header, enable_mask=0b010), expected_stream(waves, n))
    assert not np.array_equal(live_mask["trigger_mask"][live_mask["timestamp"] > t2],
                              want["trigger_mask"][want["timestamp"] > t2])


def test_arm_while_armed_is_refused_and_stop_then_arm_starts_a_new_session():
    stream = CountStream(np.full((60, 2), 4), 48)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    stop, t2 = 1500, 1700
    header, got, log = simulate_core(2, 8, waves, n, arm_at=(0, 700, stop, t2),
                                     stop_at=(stop,), trace=True)
    assert log[701]["armed"] and log[701]["samples"] >= log[699]["samples"] > 0  # no restart
    assert log[stop]["armed"] and not log[stop + 1]["armed"]  # the stop wins: arm refused
    assert log[t2 + 1]["armed"]
    first = golden.run(header, session_stream(waves, stop, 0))
    second = golden.run(header, session_stream(waves, n, t2))
    assert np.array_equal(got[: len(first)], first)
    assert np.array_equal(got[len(first):], second)
    assert log[-1]["ends"] and len(log[-1]["ends"]) == 1  # the second session is not stopped


def test_the_end_beat_follows_the_last_record_and_busy_lasts_until_it_is_taken():
    stream = CountStream(np.full((30, 3), 4), 48)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    stop, reader = 1000, 1400  # the reader stalls from 900 to 1400
    header, got, log = simulate_core(3, 8, waves, n, stop_at=(stop,), trace=True,
                                     ready=lambda t: not 900 <= t < reader)
    want = golden.run(header, session_stream(waves, stop, 0))
    assert len(want) > 5 and np.array_equal(got, want)
    [end] = log[-1]["ends"]
    assert end == next(t for t, e in enumerate(log) if e["bytes"] == len(want) * 48) + 1
    assert all(e["busy"] for e in log[stop + 1 : end + 1])
    assert not log[end + 1]["busy"]


def test_overflow_drops_exactly_the_samples_of_the_golden_buffer_model():
    # the reader stalls for long stretches: the buffer fills and samples are dropped;
    # which ones, and what the kept records carry, is the golden model's RecordBuffer
    rng = np.random.default_rng(31)
    counts = rng.integers(2, 7, (80, 3))
    stream = CountStream(counts, 40)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    total = n + 60 * 16 * 4
    ready = np.ones(total, bool)
    for start in (300, 1900):
        ready[start : start + 1200] = False
    ready[2000:2400] = rng.random(400) < 0.3
    for i, k in ((0, 30), (1, 95), (2, 170), (0, 240)):
        waves[i] = waves[i].with_illegal(k)
    errors = np.concatenate([w.error_cycles for w in waves])
    stop = n
    header, got, log = simulate_core(3, 5, waves, n, stop_at=(stop,), trace=True,
                                     ready=lambda t: bool(ready[t]))
    session = golden.run_buffered(header, expected_stream(waves, n), ready=ready,
                                  qep_error_cycles=errors)
    assert session.overflow_count > 10 and np.any(session.kept & session.held_full)
    assert np.array_equal(got, session.records)
    assert log[-1]["overflows"] == session.overflow_count
    assert log[-1]["written"] == len(session.records)
    assert log[-1]["samples"] == len(session.samples)
    dropped_qep = session.samples["status"][~session.kept] & int(Status.QEP_ERROR)
    assert np.any(dropped_qep), "no illegal transition fell on a dropped sample"


@pytest.mark.parametrize("offset", [0, 1, 2])
def test_stop_in_a_samples_clock_ends_after_that_record(offset):
    # the sample of the stop clock is taken; its record is still held or being moved
    # while the FIFO is empty: the end beat must come after it
    stream = CountStream(np.full((30, 2), 4), 48)
    waves = waves_for(stream)
    n = stream.n_cycles + 20
    full = golden.run(SessionHeader(2, 8, (80000.0,) * 2, (0.0, 180.0), 0.1),
                      expected_stream(waves, n))
    t_sample = int(full["timestamp"][len(full) // 2])
    header, got, log = simulate_core(2, 8, waves, n, stop_at=(t_sample + offset,), trace=True)
    want = golden.run(header, session_stream(waves, t_sample + offset, 0))
    assert np.array_equal(got, want) and got["timestamp"][-1] == t_sample
    [end] = log[-1]["ends"]
    assert log[end]["bytes"] == len(want) * header.record.size
