"""RecordBuilder in amaranth.sim: what each record latches, and back-pressure.

Records are decoded with the host's own dtype (odoscope.host.format), so the byte order
and the layout are checked against the one declaration the host reads.
"""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.host.format import Status, record_layout
from odoscope.rtl.record_builder import RecordBuilder
from odoscope.sim import golden

N = 3
STALE = int(Status.IMU_STALE)


def f32_bits(x: float) -> int:
    return int(np.float32(x).view(np.uint32))


def simulate(events, n_cycles, ready=lambda t: True, buffer_records=16, imu_timeout=5,
             buffer_bytes=None):
    """``events[t]``: dict of inputs for clock t (``sample``, ``reverse``, ``mask``,
    ``long`` (list), ``qep``, ``imu`` (roll, pitch, yaw, counter), ``arm``, ``stop``);
    returns the records received and the builder's counters at the end, with ``busy``
    and ``valid`` per clock and every beat taken as (clock, data, last, end)."""
    record_bytes = record_layout(N).size
    if buffer_bytes is None:
        buffer_bytes = buffer_records * record_bytes + 4 * (record_bytes // 8)
    dut = RecordBuilder(N, buffer_bytes=buffer_bytes)
    out = bytearray()
    final = {"busy": [], "valid": [], "beats": []}

    async def tb(ctx):
        ctx.set(dut.imu_timeout, imu_timeout)
        for t in range(n_cycles):
            e = events.get(t, {})
            ctx.set(dut.arm, e.get("arm", 0))
            ctx.set(dut.stop, e.get("stop", 0))
            ctx.set(dut.sample, e.get("sample", 0))
            ctx.set(dut.reverse, e.get("reverse", 0))
            ctx.set(dut.mask, e.get("mask", 0))
            for i, v in enumerate(e.get("long", [0] * N)):
                ctx.set(dut.long_next[i], v)
            ctx.set(dut.qep_error, e.get("qep", 0))
            imu = e.get("imu")
            ctx.set(dut.imu.valid, imu is not None)
            if imu is not None:
                ctx.set(dut.imu.payload, {"roll": f32_bits(imu[0]), "pitch": f32_bits(imu[1]),
                                          "yaw": f32_bits(imu[2]), "counter": imu[3]})
            r = ready(t)
            ctx.set(dut.records.ready, r)
            valid = ctx.get(dut.records.valid)
            if r and valid:
                beat = ctx.get(dut.records.payload)
                final["beats"].append((t, beat.data, beat.last, beat.end))
                if not beat.end:
                    out.append(beat.data)
            final["busy"].append(ctx.get(dut.busy))
            final["valid"].append(valid)
            assert ctx.get(dut.imu.ready)
            await ctx.tick()
        for name in ("sample_count", "overflow_count", "records_written"):
            final[name] = ctx.get(getattr(dut, name))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    assert len(out) % dut.record_bytes == 0
    return np.frombuffer(bytes(out), record_layout(N).dtype), final


def sample(mask=1, long=(0, 0, 0), reverse=0, **kw):
    return {"sample": 1, "mask": mask, "long": list(long), "reverse": reverse, **kw}


def test_fields_are_those_of_the_sample_clock():
    events = {0: {"arm": 1}, 5: sample(0b001, (16, 12, 15)),
              25: sample(0b010, (3, -16, 9), 1), 45: sample(0b110, (20, 30, 40))}
    rec, final = simulate(events, 200)
    assert rec["sample_index"].tolist() == [0, 1, 2]
    assert rec["timestamp"].tolist() == [5, 25, 45]  # clocks since arm (arm = 0)
    assert rec["position"].tolist() == [1, 0, 1]
    assert rec["trigger_mask"].tolist() == [1, 2, 6]
    assert rec["long"].tolist() == [[16, 12, 15], [3, -16, 9], [20, 30, 40]]
    assert rec["status"].tolist() == [STALE, STALE | int(Status.REVERSE), STALE]
    assert rec["reserved"].tolist() == [0, 0, 0]
    counters = {k: final[k] for k in ("sample_count", "overflow_count", "records_written")}
    assert counters == {"sample_count": 3, "overflow_count": 0, "records_written": 3}


def test_arm_restarts_index_timestamp_and_position_and_ignores_its_own_sample():
    events = {0: {"arm": 1}, 3: sample(), 20: sample(), 40: {"arm": 1, **sample()},
              60: sample()}
    rec, final = simulate(events, 200)
    assert rec["sample_index"].tolist() == [0, 1, 0]
    assert rec["timestamp"].tolist() == [3, 20, 20]
    assert rec["position"].tolist() == [1, 2, 1]
    assert final["records_written"] == 1


def test_qep_error_is_flagged_in_its_clock_or_the_next_sample():
    events = {0: {"arm": 1}, 3: {"qep": 1}, 20: sample(), 40: sample(), 60: sample(qep=1),
              80: sample()}
    rec, _ = simulate(events, 250)
    qep = (rec["status"] & int(Status.QEP_ERROR)) != 0
    assert qep.tolist() == [True, False, True, False]


def test_imu_words_fresh_and_stale():
    timeout = 100
    events = {0: {"arm": 1}, 20: sample(imu=(10.5, -2.0, 170.25, 7)), 40: sample(),
              60: sample(), 120: sample(), 133: sample(),
              160: sample(imu=(11.0, -1.0, 171.0, 8)), 180: sample()}
    rec, _ = simulate(events, 600, imu_timeout=timeout)
    stale = ((rec["status"] & STALE) != 0).tolist()
    # the packet of clock 20 is visible from clock 21, age 1 there: ages 20, 40, 100, 113,
    # 140 at the samples of clocks 40, 60, 120, 133, 160 (stale above 100); the sample in
    # the clock of a new packet sees the old one
    assert stale == [True, False, False, False, True, True, False]
    assert rec["imu_fresh"].tolist() == [0, 1, 0, 0, 0, 0, 1]
    assert rec["imu_roll"].tolist() == [0.0, 10.5, 10.5, 10.5, 10.5, 10.5, 11.0]
    assert rec["imu_yaw"][1] == np.float32(170.25) and rec["imu_pitch"][6] == -1.0
    assert rec["imu_counter"].tolist() == [0, 7, 7, 7, 7, 7, 8]


def test_a_burst_beyond_the_holding_register_is_dropped_and_flagged():
    # a sample moves out word by word (record_size / 4 clocks); meanwhile one more is
    # held, a third in that time is dropped
    events = {0: {"arm": 1}, 10: sample(), 11: sample(), 12: sample(), 100: sample()}
    rec, final = simulate(events, 400)
    assert rec["sample_index"].tolist() == [0, 1, 3]
    assert ((rec["status"] & int(Status.OVERFLOW)) != 0).tolist() == [False, False, True]
    assert final["overflow_count"] == 1 and final["records_written"] == 3


@pytest.mark.parametrize("depth", [1, 2, 4])
def test_back_pressure_counts_and_flags_every_dropped_sample(depth):
    # 20 samples while ready is low, then ready, then 3 more samples once drained
    stalled, late = 20, [1500, 1600, 1700]
    events = {0: {"arm": 1}}
    clocks = [3 + 20 * k for k in range(stalled)] + late
    for k, t in enumerate(clocks):
        events[t] = sample(long=(k, 2 * k, -k))
    rec, final = simulate(events, 2000, ready=lambda t: t > 20 * stalled + 10,
                          buffer_records=depth)
    idx = rec["sample_index"].astype(int)
    n_samples = len(clocks)
    # whole records only: the buffer's records plus the held one got through
    assert len(rec) - len(late) == depth + 1
    assert idx[-len(late):].tolist() == list(range(stalled, n_samples))
    assert final["sample_count"] == n_samples
    assert final["records_written"] == len(rec)
    assert final["overflow_count"] == n_samples - len(rec)
    assert np.all(rec["long"][:, 0] == idx)
    assert np.all(rec["timestamp"] == np.array(clocks)[idx])
    gap = np.diff(np.concatenate([[-1], idx])) > 1
    assert gap.tolist() == [False] * (len(rec) - len(late)) + [True, False, False]
    assert (((rec["status"] & int(Status.OVERFLOW)) != 0) == gap).all()


def test_slow_reader_without_overflow_loses_nothing():
    events = {0: {"arm": 1}}
    for k in range(12):
        events[2 + 150 * k] = sample(long=(k, k, k))
    r = np.random.default_rng(5).random(4000) < 0.5
    rec, final = simulate(events, 4000, ready=lambda t: bool(r[t]), buffer_records=1)
    assert rec["sample_index"].tolist() == list(range(12))
    assert final["overflow_count"] == 0
    assert not np.any(rec["status"] & int(Status.OVERFLOW))


def test_parameters_are_checked(refused):
    for bad in (44, 50, 65540, 48.0, "1024", True):
        refused(lambda bad=bad: RecordBuilder(3, buffer_bytes=bad),
                f"buffer_bytes must be a multiple of 4 in 48..65536 (at least one record), "
                f"not {bad!r}")
    for bad in (0, 17, 3.0):
        refused(lambda bad=bad: RecordBuilder(bad),
                f"n_odometers must be an integer in 1..16, not {bad!r}")
    refused(lambda: RecordBuilder(3, timeout_width=0),
            "timeout_width must be an integer in 1..32, not 0")
    refused(lambda: RecordBuilder(3, timeout_width=33),
            "timeout_width must be an integer in 1..32, not 33")


def test_a_dropped_sample_passes_its_qep_error_and_imu_packet_on():
    # 10 held, 11 held (10 moving), 12 dropped with a QEP error in its clock, an IMU
    # packet at 11 first seen by the dropped sample; 13 QEP error, 14 dropped again
    events = {0: {"arm": 1}, 10: sample(), 11: sample(imu=(1.0, 2.0, 3.0, 5)),
              12: sample(qep=1), 100: sample()}
    rec, final = simulate(events, 400)
    assert rec["sample_index"].tolist() == [0, 1, 3]
    status = rec["status"]
    assert ((status & int(Status.OVERFLOW)) != 0).tolist() == [False, False, True]
    assert ((status & int(Status.QEP_ERROR)) != 0).tolist() == [False, False, True]
    assert rec["imu_fresh"].tolist() == [0, 0, 1] and rec["imu_counter"][2] == 5
    assert final["overflow_count"] == 1


def test_arm_forgets_the_previous_sessions_imu_packet():
    packet = (4.0, 5.0, 6.0, 9)
    events = {0: {"arm": 1}, 5: {"imu": packet}, 20: sample(), 100: {"arm": 1},
              120: sample(), 200: {"arm": 1, "imu": packet}, 220: sample()}
    rec, _ = simulate(events, 500, imu_timeout=1000)
    assert rec["imu_counter"].tolist() == [9, 0, 9]
    assert rec["imu_fresh"].tolist() == [1, 0, 1]
    assert ((rec["status"] & STALE) != 0).tolist() == [False, True, False]


def test_busy_while_a_record_is_on_its_way_out():
    _, final = simulate({0: {"arm": 1}, 10: sample()}, 200, ready=lambda t: t >= 50)
    busy = final["busy"]
    last_byte = max(t for t, v in enumerate(final["valid"]) if v)
    assert not any(busy[:11]) and all(busy[11 : last_byte + 1])
    assert not any(busy[last_byte + 1 :])
    assert last_byte == 50 + record_layout(N).size - 1


def framing(beats, record_bytes):
    """Check the record stream's framing: ``last`` on the final byte of each record only,
    at most one end beat, the very last, with ``data`` and ``last`` 0. Returns the clock
    of the end beat (None without one)."""
    data = [b for b in beats if not b[3]]
    assert [b[2] for b in data] == [int(k % record_bytes == record_bytes - 1)
                                    for k in range(len(data))]
    ends = [k for k, b in enumerate(beats) if b[3]]
    assert len(ends) <= 1
    if not ends:
        return None
    assert ends[0] == len(beats) - 1 and beats[-1][1:3] == (0, 0)
    return beats[-1][0]


def test_last_marks_each_records_final_byte_and_the_end_beat_follows_stop():
    r = np.random.default_rng(3)
    events = {0: {"arm": 1}}
    for k in range(8):
        events[5 + 30 * k] = sample(long=(k, k, k))
    events[5 + 30 * 7] = {"stop": 1, **sample(long=(7, 7, 7))}  # a sample in the stop clock
    stall = r.random(2000) < 0.6
    rec, final = simulate(events, 2000, ready=lambda t: not stall[t])
    assert rec["sample_index"].tolist() == list(range(8))
    end = framing(final["beats"], record_layout(N).size)
    last_data = final["beats"][-2][0]
    assert end is not None and end > last_data
    busy = final["busy"]
    assert all(busy[6 : end + 1]) and not any(busy[end + 1 :])
    assert not any(final["valid"][end + 1 :])


def test_the_end_beat_waits_for_every_buffered_record():
    # the reader stalls until clock 600: the end beat comes only after the last record
    events = {0: {"arm": 1}, 10: sample(), 11: sample(), 40: sample(), 41: {"stop": 1}}
    rec, final = simulate(events, 1000, ready=lambda t: t >= 600)
    assert len(rec) == 3
    end = framing(final["beats"], record_layout(N).size)
    assert end == 600 + 3 * record_layout(N).size
    assert final["busy"][end] and not final["busy"][end + 1]


def test_a_session_without_records_still_ends_with_its_end_beat():
    events = {0: {"arm": 1}, 20: {"stop": 1}}
    rec, final = simulate(events, 100, ready=lambda t: t >= 50)
    assert len(rec) == 0
    assert final["beats"] == [(50, 0, 0, 1)]
    assert not any(final["busy"][:21]) and all(final["busy"][21:51])
    assert not any(final["busy"][51:])


def expected_kept(sample_cycles, qep_cycles, kept):
    """Indices, OVERFLOW and QEP_ERROR of the kept records, derived from ``kept``."""
    idx = np.flatnonzero(kept)
    prev = np.concatenate([[-1], idx[:-1]])
    overflow = (idx - prev) > 1
    t = np.asarray(sample_cycles)
    since = np.concatenate([[0], t[idx[:-1]]])
    qep = np.array([any(a < c <= b for c in qep_cycles) for a, b in zip(since, t[idx],
                                                                      strict=True)])
    return idx, overflow, qep


@pytest.mark.parametrize("seed", range(8))
def test_the_golden_buffer_model_keeps_exactly_what_the_builder_keeps(seed):
    # dense samples, random back-pressure, small buffers: the clock-by-clock model of the
    # holding register, mover, FIFO and serialiser must keep the same samples
    r = np.random.default_rng(100 + seed)
    record_bytes = record_layout(N).size
    buffer_bytes = int(r.choice([record_bytes, 2 * record_bytes + 8, 4 * record_bytes]))
    n_cycles = 3000
    # sparse stretches and bursts of one sample per clock, where every move of the held
    # record meets a sample
    gaps = np.concatenate([r.choice([1, 2, 3, 5, 13, 30, 47, 48, 49, 60], 20), np.ones(150, int),
                           r.choice([2, 5, 47, 48, 49], 20), np.ones(100, int)])
    cycles = np.cumsum(gaps) + 2
    cycles = cycles[cycles < n_cycles - 1500]
    qep_cycles = sorted(int(c) for c in r.choice(np.arange(1, cycles[-1]), 25, replace=False))
    p_stall = (0.0, 0.3, 0.6, 0.8)[seed % 4]
    ready = r.random(n_cycles) >= p_stall
    ready[cycles[-1] + 1 :] = True
    events = {0: {"arm": 1}}
    for k, t in enumerate(cycles.tolist()):
        events[t] = sample(long=(k, -k, 2 * k))
    for t in qep_cycles:
        events.setdefault(t, {})["qep"] = 1
    rec, final = simulate(events, n_cycles, ready=lambda t: bool(ready[t]),
                          buffer_bytes=buffer_bytes)
    kept, held_full = golden.RecordBuffer(record_bytes, buffer_bytes).run(cycles, ready)
    idx, overflow, qep = expected_kept(cycles, qep_cycles, kept)
    assert rec["sample_index"].tolist() == idx.tolist()
    assert (((rec["status"] & int(Status.OVERFLOW)) != 0) == overflow).all()
    assert (((rec["status"] & int(Status.QEP_ERROR)) != 0) == qep).all()
    assert final["overflow_count"] == np.count_nonzero(~kept)
    # the stimulus reaches the interesting cases: drops, and samples taken in the clock
    # in which the held record moves on
    assert np.any(~kept) and np.any(kept & held_full)
    assert np.any(kept & ~held_full)
