"""The golden model against a cycle-by-cycle reading of the sampling semantics."""

import numpy as np
import pytest

from odoscope.host.format import SessionHeader, Status
from odoscope.host.image import write_image
from odoscope.host.reader import read_image
from odoscope.sim import golden
from odoscope.sim.streams import CountStream, ImuStream


def header(n: int, sd: int, enable_mask: int | None = None) -> SessionHeader:
    return SessionHeader(n, sd, (80000.0,) * n, tuple(360.0 * i / n for i in range(n)),
                         0.1365, enable_mask=enable_mask)


def reference(h: SessionHeader, stream: CountStream) -> list[tuple]:
    """The module docstring's rules, one clock cycle at a time."""
    n, sd = h.n_odometers, h.sampling_distance
    per_cycle = np.zeros((stream.n_cycles + 1, n), np.int64)
    for i in range(n):
        cyc, step = stream.edges(i)
        per_cycle[cyc, i] = step
    long = [0] * n
    short = [0] * n
    pos = 0
    out = []
    for t in range(1, stream.n_cycles + 1):
        d = per_cycle[t]
        cand = [short[i] + int(d[i]) for i in range(n)]
        for i in range(n):
            long[i] += int(d[i])
        en = [h.enable_mask >> i & 1 for i in range(n)]
        fwd = any(en[i] and cand[i] >= sd for i in range(n))
        rev = any(en[i] and cand[i] <= -sd for i in range(n))
        if fwd or rev:
            mask = sum(1 << i for i in range(n) if en[i] and abs(cand[i]) >= sd)
            pos += 1 if fwd else -1
            out.append((t, mask, pos, 0 if fwd else int(Status.REVERSE), tuple(long)))
            short = [0] * n
        else:
            short = cand
    return out


def as_tuples(rec: np.ndarray) -> list[tuple]:
    return [(int(r["timestamp"]), int(r["trigger_mask"]), int(r["position"]),
             int(r["status"]) & int(Status.REVERSE), tuple(int(x) for x in r["long"]))
            for r in rec]


def check(h: SessionHeader, counts, period: int) -> np.ndarray:
    stream = CountStream(np.asarray(counts), period)
    rec = golden.run(h, stream)
    assert as_tuples(rec) == reference(h, stream)
    assert np.array_equal(rec["sample_index"], np.arange(len(rec)))
    return rec


def test_constant_speed_samples_every_sd_counts():
    rec = check(header(3, 8), np.full((20, 3), 3), 5)
    assert len(rec) == 60 // 8
    assert np.all(np.diff(rec["long"][:, 0]) == 8)


def test_stalled_odometer_does_not_stop_sampling():
    counts = np.zeros((30, 3), int)
    counts[:, 0] = 4
    counts[:, 2] = 1
    rec = check(header(3, 10), counts, 4)
    assert np.all(rec["trigger_mask"] == 1)


def test_all_stalled_gives_no_sample():
    rec = check(header(4, 5), np.zeros((10, 4), int), 3)
    assert len(rec) == 0


def test_simultaneous_arrivals_give_one_sample_with_both_in_mask():
    rec = check(header(2, 6), np.full((12, 2), 2), 2)
    assert np.all(rec["trigger_mask"] == 3)
    assert len(rec) == 4


def test_reverse_travel_samples_are_flagged_and_position_goes_down():
    counts = np.array([[5, 5]] * 4 + [[-5, -5]] * 8 + [[5, 4]] * 4)
    rec = check(header(2, 10), counts, 5)
    rev = (rec["status"] & Status.REVERSE) != 0
    assert rev.any() and (~rev).any()
    assert rec["position"][-1] == 2 - 4 + 2


def test_jitter_below_sd_produces_no_sample():
    counts = np.tile([[3], [-3]], (20, 1))
    rec = check(header(1, 4), counts, 3)
    assert len(rec) == 0


def test_disabled_odometer_counts_but_never_triggers():
    counts = np.zeros((10, 2), int)
    counts[:, 1] = 5
    rec = check(header(2, 5, enable_mask=0b01), counts, 5)
    assert len(rec) == 0
    counts[:, 0] = 1
    rec = check(header(2, 5, enable_mask=0b01), counts, 5)
    assert len(rec) == 2 and np.all(rec["long"][:, 1] == 5 * rec["long"][:, 0])


def test_count_in_trigger_cycle_is_latched_and_discarded():
    # odometer 0 reaches Sd = 4 at cycle 4; odometer 1 counts in that very cycle
    counts = np.array([[4, 1], [0, 0]])
    rec = check(header(2, 4), counts, 4)
    assert as_tuples(rec) == [(4, 1, 1, 0, (4, 1))]


@pytest.mark.parametrize("seed", range(12))
def test_random_streams_match_cycle_reference(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    period = int(rng.integers(1, 12))
    steps = int(rng.integers(20, 160))
    sd = int(rng.integers(1, 25))
    drift = rng.integers(-1, 3, n)
    counts = np.clip(rng.integers(-period, period + 1, (steps, n)) // 2 + drift, -period, period)
    mask = int(rng.integers(1, 1 << n))
    check(header(n, sd, mask), counts, period)


def test_long_counters_wrap_as_32_bit_twos_complement():
    h = header(1, 1 << 30)
    stream = CountStream(np.full((3, 1), 1 << 30), 1 << 30)
    rec = golden.run(h, stream)
    assert len(rec) == 3
    assert list(rec["long"][:, 0]) == [1 << 30, -(1 << 31), -(1 << 30)]


def test_imu_fields_are_latest_visible_packet_with_fresh_and_stale():
    h = header(1, 2)
    stream = CountStream(np.full((10, 1), 1), 10)  # samples at cycles 20, 40, ...
    imu = ImuStream(cycle=[5, 20, 25, 30], roll=[1, 2, 3, 4], pitch=[0] * 4, yaw=[0] * 4,
                    counter=[7, 8, 9, 10])
    rec = golden.run(h, stream, imu, imu_timeout_cycles=25)
    assert list(rec["timestamp"]) == [20, 40, 60, 80, 100]
    assert list(rec["imu_counter"]) == [7, 10, 10, 10, 10]
    assert list(rec["imu_fresh"]) == [1, 1, 0, 0, 0]
    stale = (rec["status"] & Status.IMU_STALE) != 0
    assert list(stale) == [False, False, True, True, True]
    none = golden.run(h, stream)
    assert np.all(none["status"] & Status.IMU_STALE) and np.all(none["imu_counter"] == 0)


def test_records_round_trip_through_pages(tmp_path):
    h = header(3, 7)
    rng = np.random.default_rng(3)
    rec = golden.run(h, CountStream(rng.integers(0, 6, (3000, 3)), 6))
    assert len(rec) > 2 * 42
    write_image(tmp_path / "run.img", h, rec)
    image = read_image(tmp_path / "run.img")
    assert np.array_equal(image.records, rec)
    assert len(golden.pages(h, rec)) == image.report.data_pages


def test_stream_with_wrong_odometer_count_is_refused():
    with pytest.raises(ValueError, match="the stream has 2 odometers, the session 3"):
        golden.run(header(3, 5), CountStream(np.zeros((4, 2)), 4))


def test_qep_errors_flag_the_next_record_once():
    h = header(1, 2)
    stream = CountStream(np.full((10, 1), 1), 10)  # samples at cycles 20, 40, ...
    rec = golden.run(h, stream, qep_error_cycles=np.array([5, 40, 41, 95]))
    flagged = (rec["status"] & Status.QEP_ERROR) != 0
    assert list(flagged) == [True, True, True, False, True]


def test_buffer_keeps_its_capacity_when_the_reader_never_reads():
    buffer = golden.RecordBuffer(48, 1024)
    assert buffer.capacity == 22
    cycles = 5 + 100 * np.arange(40)
    kept, held_full = buffer.run(cycles, np.zeros(10_000, bool))
    assert kept.tolist() == [True] * 22 + [False] * 18
    assert held_full.tolist() == [False] * 22 + [True] * 18


def test_a_sample_in_the_clock_the_held_record_moves_on_is_kept():
    # 10 is held; in 11 it moves on to the FIFO, so 11 is kept although the holding
    # register is occupied; 12 finds 11 held while the mover is busy: dropped
    kept, held_full = golden.RecordBuffer(48).run(np.array([10, 11, 12, 100]))
    assert kept.tolist() == [True, True, False, True]
    assert held_full.tolist() == [False, True, True, False]


def test_buffered_records_carry_overflow_qep_error_and_imu_freshness_of_the_dropped():
    h = header(1, 2)
    stream = CountStream(np.full((60, 1), 1), 4)  # a sample every 8 cycles, 8..240
    imu = ImuStream(cycle=[3, 60, 61], roll=[1, 2, 3], pitch=[0] * 3, yaw=[0] * 3,
                    counter=[7, 8, 9])
    errors = np.array([20, 62, 230])
    ready = np.ones(400, bool)
    ready[:170] = False  # the FIFO (2 records) and the holding register fill up
    s = golden.run_buffered(h, stream, imu, imu_timeout_cycles=1000, qep_error_cycles=errors,
                            ready=ready, buffer_bytes=2 * 40)
    assert s.samples["timestamp"].tolist() == list(range(8, 241, 8))
    # from 170 the reader drains the FIFO; the held record moves on once 10 words are
    # out (clock 207), so the sample of 208 is kept and the later ones find it held
    assert s.records["sample_index"].tolist() == [0, 1, 2, 25]
    assert s.dropped.tolist() == [*range(3, 25), *range(26, 30)] and s.overflow_count == 26
    status = s.records["status"]
    assert ((status & Status.OVERFLOW) != 0).tolist() == [False, False, False, True]
    # 20 is in record 2's own interval, 62 fell on a dropped sample, 230 after the last
    # kept record
    assert ((status & Status.QEP_ERROR) != 0).tolist() == [False, False, True, True]
    assert s.records["imu_fresh"].tolist() == [1, 0, 0, 1]
    assert s.records["imu_counter"].tolist() == [7, 7, 7, 9]
    # an error and a packet after the last kept record reach no record
    late = golden.run_buffered(h, stream, ImuStream(cycle=[3, 230], roll=[1, 2], pitch=[0, 0],
                                                    yaw=[0, 0], counter=[7, 8]),
                               imu_timeout_cycles=1000, qep_error_cycles=np.array([230]),
                               ready=ready, buffer_bytes=2 * 40)
    assert late.records["sample_index"].tolist() == [0, 1, 2, 25]
    assert late.records["imu_fresh"].tolist() == [1, 0, 0, 0]
    assert not np.any(late.records["status"] & Status.QEP_ERROR)
    assert np.array_equal(s.records[["timestamp", "position", "long"]],
                          s.samples[s.kept][["timestamp", "position", "long"]])


def test_a_reader_that_keeps_up_gets_every_record_of_run():
    h = header(3, 7)
    stream = CountStream(np.random.default_rng(4).integers(0, 4, (200, 3)), 60)
    ready = np.random.default_rng(5).random(stream.n_cycles) < 0.5
    for r in (None, ready):
        s = golden.run_buffered(h, stream, ready=r)
        assert s.kept.all() and np.array_equal(s.records, golden.run(h, stream))


def test_buffer_parameters_are_checked():
    with pytest.raises(ValueError, match="buffer_bytes must be a multiple of 4 that holds at "
                                         "least one record"):
        golden.RecordBuffer(48, 44)
    with pytest.raises(ValueError, match="sample cycles must be increasing"):
        golden.RecordBuffer(48).run(np.array([5, 5]))
