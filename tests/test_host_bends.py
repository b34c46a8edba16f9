"""Bend detection on synthetic known paths, robustness to slip spikes, truth matching."""

# Ref: paper sec. 3, Figs. 24-25 (elbows ~0.3 m of K 2.62 1/m, slip spikes of 14.65 1/m),
#      Table 4 (45 deg elbows, R 0.381 m).

import warnings

import numpy as np
import pytest
from test_host_distance import ELBOW_45, K_ELBOW, R_ODO, synthetic_run

from odoscope.host import bends as bends_module
from odoscope.host.analysis import curvature_profile
from odoscope.host.bends import (
    Bend,
    BendParams,
    circular_mean_deg,
    detect_bends,
    match_bends,
    running_median,
)
from odoscope.host.distance import distances
from odoscope.host.truth import Feature


def bends_of(h, rec, truth=None, params=None, imu=True):
    d = distances(h, rec, truth)
    p = curvature_profile(h, d, rec["imu_roll"], bend_params=params)
    attitude = {"yaw_deg": rec["imu_yaw"], "pitch_deg": rec["imu_pitch"]} if imu else {}
    return detect_bends(d.cnts_m, p.k, phi_deg=p.phi_deg, direction_deg=p.direction_deg,
                        sample_index=d.sample_index, true_m=d.truth_m,
                        odometer_angles_deg=h.angle_deg, odometer_radius_m=h.odometer_radius_m,
                        params=params, **attitude), p


def with_slip(rec, odometer, first, n, rolled=0.0):
    """Odometer ``odometer`` rolls only ``rolled`` of its path during records
    first..first+n-1."""
    out = rec.copy()
    longs = out["long"].astype(np.int64)
    step = np.diff(longs[:, odometer], prepend=0)
    step[first : first + n] = np.round(step[first : first + n] * rolled)
    out["long"][:, odometer] = np.cumsum(step)
    return out


@pytest.mark.parametrize(("direction", "roll"), [(0.0, 0.0), (100.0, 30.0), (350.0, 30.0),
                                                 (10.0, 300.0), (200.0, 200.0)])
def test_slip_free_elbow_is_found_with_its_geometry(direction, roll):
    h, rec, truth = synthetic_run([(1.0, 0.0), (ELBOW_45, K_ELBOW), (1.5, 0.0)],
                                  direction_deg=direction, roll_deg=roll)
    bends, _ = bends_of(h, rec, truth)
    assert len(bends) == 1
    b = bends[0]
    assert b.angle_deg == pytest.approx(45.0, abs=5.0)
    assert b.radius_m == pytest.approx(0.381, rel=0.05)
    assert b.mean_curvature == pytest.approx(K_ELBOW, rel=0.05)
    assert b.arc_length_m == pytest.approx(ELBOW_45, abs=0.03)
    # CntS runs ahead of the centreline in the bend: the outer odometer triggers
    assert ELBOW_45 < b.length_m < ELBOW_45 * (1 + K_ELBOW * R_ODO) + 0.03
    assert b.start_m == pytest.approx(1.0, abs=0.03)
    assert b.true_start_m == pytest.approx(1.0, abs=0.03)
    assert b.true_end_m == pytest.approx(1.0 + ELBOW_45, abs=0.03)
    err = (b.direction_deg - direction + 180.0) % 360.0 - 180.0
    assert abs(err) < 2.0
    assert 0.0 <= b.direction_deg < 360.0
    assert b.peak_curvature == pytest.approx(K_ELBOW, rel=0.02)
    assert b.imu_turn_deg == pytest.approx(45.0, abs=0.5)


def test_bends_of_four_odometers_and_a_larger_radius():
    k = 1 / 0.762
    arc = np.pi / 2 * 0.762
    h, rec, truth = synthetic_run([(0.8, 0.0), (arc, k), (0.8, 0.0)], n=4,
                                  direction_deg=45.0)
    bends, _ = bends_of(h, rec, truth)
    assert len(bends) == 1
    assert bends[0].angle_deg == pytest.approx(90.0, abs=5.0)
    assert bends[0].radius_m == pytest.approx(0.762, rel=0.05)


def test_slip_spikes_on_a_straight_give_no_bend():
    h, rec, _ = synthetic_run([(3.0, 0.0)])
    spiky = rec
    for odo, first in ((1, 50), (0, 120), (2, 200), (1, 260)):
        spiky = with_slip(spiky, odo, first, 3)
    spiky = with_slip(with_slip(spiky, 0, 150, 3), 1, 150, 3)  # the paper's worst case
    bends, p = bends_of(h, spiky)
    assert p.k[51] == pytest.approx(1 / R_ODO, rel=1e-3)  # one wheel stopped: 1/r
    assert p.k[151] == pytest.approx(2 / R_ODO, rel=1e-3)  # two stopped: 2/r = 14.65
    assert bends == []


def test_impossible_curvature_is_left_out_of_the_median():
    h, rec, _ = synthetic_run([(2.0, 0.0)])
    spiky = rec
    for first in range(20, 180, 16):  # 8 of every 16 samples: too many for the median alone
        spiky = with_slip(spiky, 1, first, 8)
    kept, p = bends_of(h, spiky, params=BendParams(max_kr=None), imu=False)
    assert kept
    bends, p = bends_of(h, spiky, imu=False)
    assert bends == []
    assert np.nanmax(p.k_median) < 0.1


def test_sustained_partial_slip_is_rejected_by_the_imu():
    h, rec, _ = synthetic_run([(2.0, 0.0)])
    skid = with_slip(rec, 0, 80, 25, rolled=0.55)  # K ~ 3 1/m over 0.25 m: looks like a bend
    fooled, _ = bends_of(h, skid, imu=False)
    assert len(fooled) == 1
    assert np.isnan(fooled[0].imu_turn_deg)
    bends, _ = bends_of(h, skid)
    assert bends == []
    unchecked, _ = bends_of(h, skid, params=BendParams(min_turn_deg=0))
    assert len(unchecked) == 1
    assert unchecked[0].imu_turn_deg < 1.0


def test_stale_imu_leaves_a_bend_unchecked():
    h, rec, _ = synthetic_run([(2.0, 0.0)])
    skid = with_slip(rec, 0, 80, 25, rolled=0.55)
    d = distances(h, skid)
    p = curvature_profile(h, d, skid["imu_roll"])
    bends = detect_bends(d.cnts_m, p.k, yaw_deg=skid["imu_yaw"], pitch_deg=skid["imu_pitch"],
                         imu_valid=np.zeros(len(skid), bool),
                         odometer_radius_m=h.odometer_radius_m)
    assert len(bends) == 1


def test_worst_case_spike_reaches_the_papers_peak():
    h, rec, _ = synthetic_run([(1.0, 0.0)])
    rec = with_slip(with_slip(rec, 1, 40, 1), 2, 40, 1)
    _, p = bends_of(h, rec)
    assert p.k[40] == pytest.approx(2 / R_ODO, rel=1e-3)  # 14.65 1/m


def test_slip_inside_an_elbow_keeps_one_bend_and_its_angle():
    h, rec, truth = synthetic_run([(1.0, 0.0), (ELBOW_45, K_ELBOW), (1.0, 0.0)],
                                  direction_deg=60.0)
    first = int(np.searchsorted(rec["position"] * 0.01, 1.1))
    bends, _ = bends_of(h, with_slip(rec, 2, first, 3), truth)
    assert len(bends) == 1
    assert bends[0].peak_curvature > 5.0
    assert bends[0].angle_deg == pytest.approx(45.0, abs=5.0)
    assert bends[0].direction_deg == pytest.approx(60.0, abs=3.0)


def test_close_segments_merge_and_short_ones_are_dropped():
    s = np.arange(1, 301) * 0.01
    k = np.zeros(300)
    k[50:80] = 2.5
    k[85:115] = 2.5  # 5 samples (0.05 m) from the first: merged
    k[200:205] = 2.5  # 0.05 m long: shorter than min_length_m, dropped by the median too
    params = BendParams(median_window=1, min_length_m=0.1, merge_gap_m=0.1)
    bends = detect_bends(s, k, params=params)
    assert len(bends) == 1
    assert (bends[0].first, bends[0].last) == (50, 114)
    assert bends[0].start_m == pytest.approx(0.50)
    assert bends[0].end_m == pytest.approx(1.15)
    apart = detect_bends(s, k, params=BendParams(median_window=1, merge_gap_m=0.02))
    assert len(apart) == 2


def test_running_median_removes_short_bursts_and_keeps_edges():
    x = np.zeros(60)
    x[10:13] = 14.65
    x[30:] = 2.6
    y = running_median(x, 15)
    assert np.all(y[:29] == 0.0)
    assert np.all(y[30:] == 2.6)
    assert running_median(np.array([1.0, np.nan, 3.0]), 3)[1] == 2.0


def test_running_median_rejects_an_even_window():
    with pytest.raises(ValueError, match="window must be odd and positive, not 4"):
        running_median(np.zeros(3), 4)


def _nanmedian_windows(x: np.ndarray, window: int) -> np.ndarray:
    """Reference: numpy.nanmedian of every centred window, the ends padded with NaN."""
    h = window // 2
    padded = np.concatenate([np.full(h, np.nan), x, np.full(h, np.nan)])
    view = np.lib.stride_tricks.sliding_window_view(padded, window)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(view, axis=1)


@pytest.mark.parametrize("window", [1, 3, 5, 15, 31, 33, 51])
def test_running_median_is_numpys_median_of_every_window(window):
    # ties, zeros of both signs, infinities, NaNs alone and in runs, lengths across the
    # network's chunk
    rng = np.random.default_rng(window)
    for m in (1, 2, window, 1000, bends_module._NETWORK_CHUNK + 2 * window + 3):
        x = np.round(rng.normal(0.0, 2.0, m), 1)
        x[rng.random(m) < 0.1] = -0.0
        x[rng.random(m) < 0.01] = np.inf
        x[rng.random(m) < 0.01] = -np.inf
        x[rng.random(m) < 0.03] = np.nan
        if m > 100:
            x[40:40 + 2 * window] = np.nan
        got = running_median(x, window)
        assert np.array_equal(got, _nanmedian_windows(x, window), equal_nan=True), m


@pytest.mark.parametrize("n", [3, 5, 7, 9, 11, 13, 15])
def test_median_network_picks_the_middle_of_every_zero_one_input(n):
    # 0/1 principle: a comparator network that selects the median of every 0/1 input
    # selects it for every input
    bits = (np.arange(1 << n)[:, None] >> np.arange(n)[None, :]) & 1
    padded = np.concatenate(bits.astype(np.float64))  # rows laid end to end
    got = bends_module._network_median(padded, 0, len(padded) - n + 1, n)[::n]
    assert np.array_equal(got, np.median(bits, axis=1))


def test_bend_params_reject_bad_values():
    with pytest.raises(ValueError, match="median_window must be odd and positive, not 0"):
        BendParams(median_window=0)
    with pytest.raises(ValueError, match="threshold must be positive, not 0"):
        BendParams(threshold=0)
    with pytest.raises(ValueError, match="max_kr must be positive or None, not 0"):
        BendParams(max_kr=0)
    with pytest.raises(ValueError, match=r"min_turn_deg must be in \[0, 180\), not -1"):
        BendParams(min_turn_deg=-1)
    assert BendParams().margin == 15
    assert BendParams(turn_margin=3).margin == 3


def test_circular_mean_wraps_through_zero():
    assert circular_mean_deg(np.array([350.0, 10.0])) == pytest.approx(0.0, abs=1e-9)
    assert circular_mean_deg(np.array([350.0, 20.0])) == pytest.approx(5.0)
    assert np.isnan(circular_mean_deg(np.array([np.nan])))


def bend(number, start, end, lap=0, true=True):
    return Bend(number=number, lap=lap, start_m=start, end_m=end, length_m=end - start,
                arc_length_m=end - start, mean_curvature=2.6, angle_deg=44.0, radius_m=0.38,
                direction_deg=0.0, tool_direction_deg=0.0, peak_curvature=3.0, first=0,
                last=1, first_sample=0, last_sample=1,
                true_start_m=start if true else None, true_end_m=end if true else None)


def test_match_counts_hits_misses_and_false_positives():
    elbows = [Feature("elbow", 2.0, 2.3, 0, 45.0, 0.381), Feature("elbow", 5.0, 5.3, 0, 45.0,
                                                                  0.381),
              Feature("elbow", 9.0, 9.3, 1, 45.0, 0.381)]
    feats = [*elbows, Feature("branch", 7.0, 7.1, 0)]
    bends = [bend(1, 2.02, 2.31), bend(2, 6.98, 7.12), bend(3, 9.05, 9.33, lap=1)]
    m = match_bends(bends, feats, tolerance_m=0.5)
    assert m.hits == 2
    assert m.n_misses == 1
    assert m.n_false_positives == 1
    assert m.pairs == [(0, 0), (2, 2)]
    assert m.misses == [1]
    assert m.false_positive_at == ["branch"]
    np.testing.assert_allclose(m.centre_errors_m, [0.015, 0.04])
    np.testing.assert_allclose(m.start_errors_m, [0.02, 0.05])
    np.testing.assert_allclose(m.angle_errors_deg, [-1.0, -1.0])
    np.testing.assert_allclose(m.direction_errors_deg, [0.0, 0.0])
    assert m.per_lap() == {0: {"elbows": 2, "hits": 1, "misses": 1, "false_positives": 1},
                           1: {"elbows": 1, "hits": 1, "misses": 0, "false_positives": 0}}
    d = m.to_dict()
    assert (d["hits"], d["misses"], d["false_positives"]) == (2, 1, 1)


def test_match_is_one_to_one_and_uses_cnts_without_truth():
    elbows = [Feature("elbow", 2.0, 2.3)]
    m = match_bends([bend(1, 1.95, 2.1, true=False), bend(2, 2.15, 2.35, true=False)], elbows)
    assert m.hits == 1
    assert m.n_false_positives == 1
    assert not m.on_truth_positions


def test_match_with_nothing_detected_misses_every_elbow():
    m = match_bends([], [Feature("elbow", 2.0, 2.3), Feature("flange", 3.0, 3.01)])
    assert (m.hits, m.n_misses, m.n_false_positives) == (0, 1, 0)
