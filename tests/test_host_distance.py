"""CntL and CntS distances from records, dropped and reverse samples, errors against truth.

Also home of :func:`synthetic_run`, the known-path record generator the other host
analysis tests use.
"""

# Ref: paper sec. 2.3.1 (CntL, CntS = samples x Sd), sec. 3 (errors 15.67 % and 1.38 %).

import numpy as np
import pytest

from odoscope.host.distance import distances, truth_step_at, unique_records
from odoscope.host.format import SessionHeader, Status
from odoscope.host.truth import Feature, Truth

R_ODO = 0.1365
K_ELBOW = 1 / 0.381
ELBOW_45 = np.pi / 4 * 0.381


def synthetic_run(segments, *, n=3, sd=800, cpm=80000.0, r=R_ODO, angles_deg=None,
                  direction_deg=0.0, roll_deg=0.0, od=0.27305, grid_m=1e-4, speed=0.5,
                  clock=50_000_000, enable_mask=None):
    """Records of a slip-free run along ``segments`` [(length m, curvature 1/m)], and
    its truth.

    Each odometer's wheel distance follows d_i = ds (1 - K r cos(theta_i - phi)) on a
    fine centreline grid (phi = direction - roll, the tool-frame direction); a sample is
    taken where the first enabled odometer has advanced ``sd`` counts since the last
    one (the overshoot of the others is discarded). The IMU yaw is the heading of a
    path whose bends all lie in one plane: the integral of K ds. Returns (header,
    records, truth).
    """
    angles = np.arange(n) * 360.0 / n if angles_deg is None else np.asarray(angles_deg, float)
    lengths = np.array([seg[0] for seg in segments])
    ks = np.array([seg[1] for seg in segments])
    edges = np.concatenate([[0.0], np.cumsum(lengths)])
    g = round(edges[-1] / grid_m)
    s = np.arange(g + 1) * grid_m
    kg = ks[np.searchsorted(edges, s[:-1] + grid_m / 2, side="right") - 1]
    phi = np.radians(direction_deg - roll_deg)
    rate = 1 - kg[:, None] * r * np.cos(np.radians(angles)[None, :] - phi)
    w = np.vstack([np.zeros(n), np.cumsum(rate * grid_m, axis=0)])
    counts = np.floor(w * cpm + 1e-9).astype(np.int64)
    h = SessionHeader(n, sd, (cpm,) * n, tuple(angles), r, pipe_outer_diameter_m=od,
                      enable_mask=enable_mask, clock_hz=clock)
    en = [i for i in range(n) if h.enable_mask >> i & 1]
    last = np.zeros(n, np.int64)
    rows = []
    while True:
        j = min(int(np.searchsorted(counts[:, i], last[i] + sd)) for i in en)
        if j > g:
            break
        rows.append(j)
        last = counts[j]
    rows = np.array(rows)
    rec = np.zeros(len(rows), h.record.dtype)
    rec["sample_index"] = np.arange(len(rows))
    rec["position"] = np.arange(1, len(rows) + 1)
    rec["long"] = counts[rows]
    rec["timestamp"] = np.round(s[rows] / speed * clock).astype(np.uint64)
    rec["imu_roll"] = roll_deg
    heading = np.degrees(np.concatenate([[0.0], np.cumsum(kg * grid_m)]))
    rec["imu_yaw"] = (heading[rows] + 180.0) % 360.0 - 180.0
    kstep = np.concatenate([kg, kg[-1:]])
    feats = [Feature("elbow", float(a), float(b), 0, float(np.degrees(k * (b - a))), 1 / k,
                     direction_deg)
             for a, b, k in zip(edges[:-1], edges[1:], ks, strict=True) if k > 0]
    truth = Truth(
        time_s=s / speed, distance_m=s, curvature=kstep,
        bend_direction_deg=np.where(kstep > 0, (direction_deg - roll_deg) % 360, np.nan),
        roll_deg=np.full_like(s, roll_deg), pitch_deg=np.zeros_like(s),
        yaw_deg=(heading + 180.0) % 360.0 - 180.0, wheel_distance_m=w, counted_distance_m=w,
        lap=np.zeros(len(s), np.int64), features=feats)
    return h, rec, truth


def hand_records(h: SessionHeader, positions, longs, sample_index=None, status=None):
    m = len(positions)
    rec = np.zeros(m, h.record.dtype)
    rec["sample_index"] = np.arange(m) if sample_index is None else sample_index
    rec["position"] = positions
    rec["long"] = np.asarray(longs).reshape(m, h.n_odometers)
    rec["timestamp"] = (np.arange(m) + 1) * 1000
    if status is not None:
        rec["status"] = status
    return rec


def test_distance_conversions_are_exact():
    h = SessionHeader(3, 800, (80000.0, 79000.0, 81000.0), (0.0, 120.0, 240.0), R_ODO)
    longs = np.array([[800, 790, 805], [1600, 1585, 1607], [2401, 2370, 2400]])
    rec = hand_records(h, [1, 2, 3], longs)
    d = distances(h, rec)
    assert d.sd_m == 800 / 80000.0
    np.testing.assert_array_equal(d.cntl_m, longs / np.array([80000.0, 79000.0, 81000.0]))
    np.testing.assert_array_equal(d.cnts_m, np.array([1, 2, 3]) * 0.01)
    np.testing.assert_array_equal(d.displacement_m[0], longs[0] / np.array(h.counts_per_m))
    np.testing.assert_allclose(d.displacement_m[1:], np.diff(longs, axis=0)
                               / np.array(h.counts_per_m))
    assert d.cnts_total_m == 0.03
    assert d.best_odometer == 0
    assert d.n_dropped == 0


def test_sampling_distance_uses_enabled_odometers_only():
    h = SessionHeader(3, 800, (80000.0, 80000.0, 40000.0), (0.0, 120.0, 240.0), R_ODO,
                      enable_mask=0b011)
    d = distances(h, hand_records(h, [1], [[800, 800, 0]]))
    assert d.sd_m == 0.01
    np.testing.assert_array_equal(d.enabled, [True, True, False])


def test_disabled_odometer_is_never_the_best():
    h = SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), R_ODO, enable_mask=0b110)
    d = distances(h, hand_records(h, [1, 2], [[5000, 800, 700], [9000, 1600, 1500]]))
    assert d.best_odometer == 1
    assert d.cntl_total_m[0] == 9000 / 80000.0


def test_reverse_samples_count_down():
    h = SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), R_ODO)
    rev = int(Status.REVERSE)
    longs = np.array([[800] * 3, [1600] * 3, [2400] * 3, [1600] * 3, [800] * 3])
    rec = hand_records(h, [1, 2, 3, 2, 1], longs, status=[0, 0, 0, rev, rev])
    d = distances(h, rec)
    np.testing.assert_array_equal(d.reverse, [False, False, False, True, True])
    np.testing.assert_array_equal(d.dpos, [1, 1, 1, -1, -1])
    np.testing.assert_allclose(d.cnts_m, [0.01, 0.02, 0.03, 0.02, 0.01])
    np.testing.assert_allclose(d.displacement_m[3], [-0.01] * 3)
    assert d.cnts_total_m == pytest.approx(0.01)
    assert d.to_dict()["reverse_samples"] == 2


def test_dropped_samples_keep_distances_exact():
    h, rec, _ = synthetic_run([(1.0, 0.0)])
    full = distances(h, rec)
    keep = np.ones(len(rec), bool)
    keep[[0, 1, 40, 41, 42]] = False
    part = rec[keep].copy()
    part["status"][[0, 38]] = int(Status.OVERFLOW)
    d = distances(h, part)
    assert d.n_dropped == 5
    np.testing.assert_array_equal(d.gap[[0, 38]], [2, 3])
    assert np.count_nonzero(d.gap) == 2
    assert d.overflow.sum() == 2
    np.testing.assert_array_equal(d.cntl_m, full.cntl_m[keep])
    np.testing.assert_array_equal(d.cnts_m, full.cnts_m[keep])
    np.testing.assert_allclose(d.displacement_m[38], full.cntl_m[43] - full.cntl_m[39])
    assert d.dpos[38] == 4
    assert d.ds_m[38] == pytest.approx(0.04)


def test_long_counter_wrap_is_unwrapped():
    h = SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), R_ODO)
    start = 2**31 - 1000
    true = np.array([start, start + 800, start + 1600], np.int64)
    wrapped = ((true + 2**31) % 2**32 - 2**31).astype(np.int32)
    longs = np.repeat(wrapped[:, None], 3, axis=1)
    d = distances(h, hand_records(h, [1, 2, 3], longs))
    np.testing.assert_array_equal(d.counts[:, 0], true)
    np.testing.assert_allclose(d.displacement_m[1:, 0], [0.01, 0.01])


def test_errors_against_truth_at_samples_and_in_total():
    h, rec, truth = synthetic_run([(1.0, 0.0), (ELBOW_45, K_ELBOW), (1.0, 0.0)])
    d = distances(h, rec, truth)
    e = d.errors
    assert e is not None
    np.testing.assert_allclose(d.truth_m, rec["timestamp"] / h.clock_hz * 0.5, atol=1e-9)
    np.testing.assert_allclose(e.cnts_error_m, d.cnts_m - d.truth_m)
    total = truth.total_distance_m
    assert e.truth_total_m == pytest.approx(total)
    assert e.cnts_error_pct == pytest.approx(100 * (d.cnts_total_m - total) / total)
    np.testing.assert_allclose(e.cntl_error_pct, 100 * (d.cntl_total_m - total) / total)
    assert e.best_odometer == int(np.argmax(d.cntl_total_m))
    # on the straight before the elbow, CntS equals the centreline to one count
    straight = d.truth_m < 0.99
    assert np.max(np.abs(e.cnts_error_m[straight])) < 2e-4
    # in the elbow the outer odometer triggers: CntS runs ahead of the centreline
    assert e.cnts_error_m[-1] > 0.05
    summary = e.to_dict()
    assert set(summary) >= {"truth_total_m", "cnts_error_pct", "cntl_error_pct",
                            "best_cntl_error_pct", "cnts_worst_error_m"}


def test_paper_error_convention_is_signed_measured_minus_true():
    h = SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), R_ODO)
    n = 22150
    rec = hand_records(h, np.arange(1, n + 1), np.repeat(np.arange(1, n + 1)[:, None] * 684,
                                                         3, axis=1))
    t = np.array([0.0, 1.0])
    truth = Truth(time_s=t, distance_m=np.array([0.0, 224.6]), curvature=np.zeros(2),
                  bend_direction_deg=np.full(2, np.nan), roll_deg=np.zeros(2),
                  pitch_deg=np.zeros(2), yaw_deg=np.zeros(2),
                  wheel_distance_m=np.zeros((2, 3)), counted_distance_m=np.zeros((2, 3)),
                  lap=np.zeros(2, int))
    e = distances(h, rec, truth).errors
    assert e.cnts_error_pct == pytest.approx(-1.38, abs=0.005)  # paper: 221.5 m vs 224.6 m


def test_unique_records_drops_repeated_indices():
    h = SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), R_ODO)
    rec = hand_records(h, [1, 2, 2, 3], [[800] * 3, [1600] * 3, [1600] * 3, [2400] * 3],
                       sample_index=[0, 1, 1, 2])
    out, n = unique_records(rec)
    assert n == 1
    np.testing.assert_array_equal(out["sample_index"], [0, 1, 2])


def test_truth_step_at_takes_the_step_in_force():
    truth_t = np.array([0.0, 1.0, 2.0])
    tr = Truth(time_s=truth_t, distance_m=truth_t, curvature=np.zeros(3),
               bend_direction_deg=np.zeros(3), roll_deg=np.zeros(3), pitch_deg=np.zeros(3),
               yaw_deg=np.zeros(3), wheel_distance_m=np.zeros((3, 1)),
               counted_distance_m=np.zeros((3, 1)), lap=np.array([0, 0, 1]))
    np.testing.assert_array_equal(truth_step_at(tr, np.array([-1.0, 0.5, 1.0, 1.9, 5.0])),
                                  [0, 0, 1, 1, 2])


def test_single_odometer_records_convert():
    h = SessionHeader(1, 800, (80000.0,), (0.0,), R_ODO)
    d = distances(h, hand_records(h, [1, 2], [800, 1600]))
    np.testing.assert_allclose(d.cntl_m[:, 0], [0.01, 0.02])


def test_empty_records_give_zero_totals():
    h = SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), R_ODO)
    d = distances(h, np.zeros(0, h.record.dtype))
    assert d.n_samples == 0
    assert d.cnts_total_m == 0.0
    np.testing.assert_array_equal(d.cntl_total_m, [0.0, 0.0, 0.0])


def test_steps_of_all_columns_at_once_are_the_steps_of_each_column():
    """Rows and columns of the (M, N) steps read in one pass equal each column's own
    steps, across counter wraps (int32 differences modulo 2**32)."""
    from odoscope.host import format as fmt

    n, m = 5, 3000
    h = fmt.SessionHeader(n, 800, (80000.0,) * n, tuple(72.0 * i for i in range(n)), 0.1365)
    rng = np.random.default_rng(5)
    rec = np.zeros(m, h.record.dtype)
    rec["sample_index"] = np.arange(m)
    wide = np.cumsum(rng.integers(-2000, 4_000_000, (m, n)), axis=0) + 2**31 - 10**7
    rec["long"] = ((wide + 2**31) % 2**32 - 2**31).astype(np.int32)  # wraps many times
    d = distances(h, rec)
    for rows in (slice(None), slice(0, 1), slice(1, 2), slice(17, 2500), slice(m - 1, m),
                 slice(3, 3)):
        for cols in (None, np.array([0, 3]), np.array([True, False, True, True, False])):
            got = d.steps(rows, cols)
            idx = np.arange(n)[cols] if cols is not None else np.arange(n)
            want = np.zeros((len(range(*rows.indices(m))), len(idx)), np.int64)
            for j, i in enumerate(idx):
                want[:, j] = d._steps_column(int(i), rows)
            assert got.dtype == np.int64 and np.array_equal(got, want), (rows, cols)
    assert np.array_equal(d.displacement_m, np.diff(wide, axis=0, prepend=0) / 80000.0)
