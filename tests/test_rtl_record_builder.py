"""RecordBuilder in amaranth.sim: what each record latches, and back-pressure.

Records are decoded with the host's own dtype (odoscope.host.format), so the byte order
and the layout are checked against the one declaration the host reads.
"""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.host.format import Status, record_layout
from odoscope.rtl.record_builder import RecordBuilder

N = 3
STALE = int(Status.IMU_STALE)


def f32_bits(x: float) -> int:
    return int(np.float32(x).view(np.uint32))


def simulate(events, n_cycles, ready=lambda t: True, buffer_records=16, imu_timeout=5):
    """``events[t]``: dict of inputs for clock t (``sample``, ``reverse``, ``mask``,
    ``long`` (list), ``qep``, ``imu`` (roll, pitch, yaw, counter), ``arm``); returns the
    records received and the builder's counters at the end, with ``busy`` and ``valid``
    per clock."""
    record_bytes = record_layout(N).size
    dut = RecordBuilder(N, buffer_bytes=buffer_records * record_bytes + 4 * (record_bytes // 8))
    out = bytearray()
    final = {"busy": [], "valid": []}

    async def tb(ctx):
        ctx.set(dut.imu_timeout, imu_timeout)
        for t in range(n_cycles):
            e = events.get(t, {})
            ctx.set(dut.arm, e.get("arm", 0))
            ctx.set(dut.sample, e.get("sample", 0))
            ctx.set(dut.reverse, e.get("reverse", 0))
            ctx.set(dut.mask, e.get("mask", 0))
            for i, v in enumerate(e.get("long", [0] * N)):
                ctx.set(dut.long_next[i], v)
            ctx.set(dut.qep_error, e.get("qep", 0))
            imu = e.get("imu")
            ctx.set(dut.imu_valid, imu is not None)
            if imu is not None:
                ctx.set(dut.imu_roll, f32_bits(imu[0]))
                ctx.set(dut.imu_pitch, f32_bits(imu[1]))
                ctx.set(dut.imu_yaw, f32_bits(imu[2]))
                ctx.set(dut.imu_counter, imu[3])
            r = ready(t)
            ctx.set(dut.records.ready, r)
            if r and ctx.get(dut.records.valid):
                out.append(ctx.get(dut.records.payload))
            final["busy"].append(ctx.get(dut.busy))
            final["valid"].append(ctx.get(dut.records.valid))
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
    message = "buffer_bytes must be a multiple of 4 that holds at least one record (48 bytes)"
    refused(lambda: RecordBuilder(3, buffer_bytes=44), message)
    refused(lambda: RecordBuilder(3, buffer_bytes=50), message)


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
