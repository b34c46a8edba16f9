"""Bend-corrected, slip-robust distance: exact on the paper's elbow geometry, slipping
wheels rejected, contact loss at N = 3 detected, simulated runs within quantisation."""

# Ref: paper sec. 2.1 (eqs. 1-13, elbow geometry), docs/paper-models.md (curvature model).
# Ref: docs/analysis.md ("Bend-corrected, slip-robust distance").

import math

import numpy as np
import pytest
from test_host_distance import hand_records

from odoscope.host.distance import distances
from odoscope.host.format import SessionHeader
from odoscope.host.robust_distance import fit_samples, robust_distance
from odoscope.sim import elbow_displacements, golden
from odoscope.sim.pig import simulate_run

SD = 0.01
R_ODO = 0.1365
CPM = 80000.0


def course(n, rotations_deg, *, angle_deg=90.0, radius=0.381, straight=40):
    """Displacements (M, N) of the paper's elbow geometry (eqs. 1-13): a straight, then
    one elbow per rotation, each followed by a straight; with the true centreline step,
    curvature and tool-frame phi of every row (chords, as the geometry gives them)."""
    rows, s0, k, phi = [np.full((straight, n), SD)], [np.full(straight, SD)], \
        [np.zeros(straight)], [np.zeros(straight)]
    for rot in rotations_deg:
        e = elbow_displacements(n, SD, math.radians(angle_deg), radius, R_ODO,
                                math.radians(rot))
        m = len(e)
        rows += [e, np.full((straight, n), SD)]
        s0 += [np.full(m, 2 * radius * math.sin(math.radians(angle_deg) / (2 * m))),
               np.full(straight, SD)]
        k += [np.full(m, 1 / radius), np.zeros(straight)]
        phi += [np.full(m, math.radians(-rot) % (2 * math.pi)), np.zeros(straight)]
    return (np.vstack(rows), np.concatenate(s0), np.concatenate(k), np.concatenate(phi))


def angles(n):
    return 2 * np.pi * np.arange(n) / n


@pytest.mark.parametrize("n", [3, 4, 8])
def test_exact_arcs_give_the_centreline_step(n):
    rng = np.random.default_rng(n)
    rots = [*rng.uniform(0, 360, 4), 0.0, 90.0, 180.0, 270.0]
    d, s0, k, phi = course(n, rots)
    fit = fit_samples(d, angles(n), CPM)
    np.testing.assert_allclose(fit.s0, s0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(fit.kr / R_ODO, k, rtol=1e-9, atol=1e-9)
    bend = k > 0
    dphi = np.angle(np.exp(1j * (fit.phi[bend] - phi[bend])))
    np.testing.assert_allclose(dphi, 0, atol=1e-9)
    assert not fit.rejected.any() and not fit.carried.any() and not fit.limit_hit.any()
    np.testing.assert_allclose(fit.confidence, 1.0, rtol=1e-9)


@pytest.mark.parametrize("n", [3, 4, 8])
def test_reverse_travel_is_the_mirror(n):
    d, _, _, _ = course(n, [30.0])
    fwd = fit_samples(d, angles(n), CPM)
    rev = fit_samples(-d, angles(n), CPM)
    np.testing.assert_allclose(rev.s0, -fwd.s0, rtol=1e-12)
    np.testing.assert_allclose(rev.kr, fwd.kr, rtol=1e-9, atol=1e-12)


def test_one_slipping_wheel_of_eight_is_rejected_and_s0_unbiased():
    n = 8
    d, s0, _, _ = course(n, [17.0, 200.0])
    rng = np.random.default_rng(5)
    slip = np.zeros(d.shape, bool)
    rows = rng.choice(len(d), 120, replace=False)
    slip[rows, rng.integers(0, n, len(rows))] = True
    d_slip = np.where(slip, d * rng.uniform(0.0, 0.9, d.shape), d)
    fit = fit_samples(d_slip, angles(n), CPM)
    np.testing.assert_array_equal(fit.rejected, slip)
    np.testing.assert_allclose(fit.s0, s0, rtol=1e-12)
    assert np.all(fit.confidence[rows] < 1) and np.all(fit.confidence[rows] > 0.5)


def test_a_wheel_reading_high_is_not_what_gets_rejected():
    # one-sided: a high reading is never the wheel dropped
    n = 8
    d, _, _, _ = course(n, [0.0], straight=30)
    d[10, 3] *= 1.3
    fit = fit_samples(d, angles(n), CPM)
    assert not fit.rejected[10, 3]


@pytest.mark.parametrize("lost", [0, 1, 2])
def test_three_wheels_contact_loss_in_a_straight_is_detected(lost):
    d, s0, _, _ = course(3, [45.0])
    rows = np.arange(5, 9)  # in the first straight
    d[rows, lost] = 0.0
    d[20, lost] *= 0.5  # a partial skid: K r = 0.4, within the physical limit
    fit = fit_samples(d, angles(3), CPM)
    expect = np.zeros(d.shape, bool)
    expect[rows, lost] = expect[20, lost] = True
    np.testing.assert_array_equal(fit.rejected, expect)
    np.testing.assert_array_equal(fit.carried, expect.any(axis=1))
    np.testing.assert_array_equal(fit.limit_hit[rows], True)
    assert not fit.limit_hit[20]
    np.testing.assert_allclose(fit.s0, s0, rtol=1e-12)
    np.testing.assert_allclose(fit.kr[rows], 0.0, atol=1e-12)
    assert np.all(fit.confidence[expect.any(axis=1)] <= 0.5)


def test_three_wheels_two_lifted_in_an_elbow_use_the_carried_curvature():
    d, s0, k, _ = course(3, [60.0])
    inside = np.flatnonzero(k > 0)
    rows = inside[20:23]
    d[rows, 1:] = 0.0  # a bounce: only wheel 0 rolls
    fit = fit_samples(d, angles(3), CPM)
    assert fit.rejected[rows, 1:].all() and not fit.rejected[rows, 0].any()
    np.testing.assert_allclose(fit.s0, s0, rtol=1e-9)
    np.testing.assert_allclose(fit.kr[rows] / R_ODO, k[rows], rtol=1e-9)


def test_settings_are_checked():
    d = np.full((4, 3), SD)
    a = angles(3)
    cases = [
        (dict(max_kr=0), "max_kr must be positive, not 0"),
        (dict(max_kr=float("nan")), "max_kr must be a finite number, not nan"),
        (dict(tolerance_counts=-1), "tolerance_counts must be non-negative, not -1"),
        (dict(tolerance_counts=0, tolerance_rel=0),
         "tolerance_counts and tolerance_rel must not both be zero"),
        (dict(kr_tolerance=True), "kr_tolerance must be a finite number, not True"),
        (dict(window=4), "window must be an odd positive integer, not 4"),
    ]
    for kw, msg in cases:
        with pytest.raises(ValueError, match=f"^{msg}$"):
            fit_samples(d, a, CPM, **kw)
    with pytest.raises(ValueError, match=r"^displacements must have shape \(M, N\) with "
                       r"N >= 3, got shape \(4, 2\)$"):
        fit_samples(d[:, :2], a[:2], CPM)
    with pytest.raises(ValueError, match=r"^angles_rad must hold at least 3 distinct "
                       r"directions$"):
        fit_samples(d, np.zeros(3), CPM)
    bad = d.copy()
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match=r"^displacements must be finite$"):
        fit_samples(bad, a, CPM)


def test_fewer_than_three_enabled_odometers_is_refused():
    h = SessionHeader(4, 800, (CPM,) * 4, (0.0, 90.0, 180.0, 270.0), R_ODO,
                      enable_mask=0b0111)
    rec = hand_records(h, [1, 2], [[800] * 4, [1600] * 4])
    rd = robust_distance(h, rec)
    assert rd.used.tolist() == [True, True, True, False]
    assert not rd.rejected[:, 3].any()
    np.testing.assert_allclose(rd.distance_m, [0.01, 0.02])
    h2 = SessionHeader(4, 800, (CPM,) * 4, (0.0, 90.0, 180.0, 270.0), R_ODO,
                       enable_mask=0b0011)
    with pytest.raises(ValueError, match=r"^the robust distance needs at least 3 enabled "
                       r"odometers, got 2$"):
        robust_distance(h2, rec)
    with pytest.raises(ValueError, match=r"^bridge_speed_ratio must be below 1, not 1\.5$"):
        robust_distance(h, rec, bridge_speed_ratio=1.5)


@pytest.mark.parametrize("n", [3, 8])
def test_simulated_lap_without_slip_is_within_quantisation(n):
    run = simulate_run("paper-test-circuit", laps=1, slip="none", seed=3, n_odometers=n)
    rec = golden.run(run.header, run.counts, run.imu)
    rd = robust_distance(run.header, rec)
    err = rd.errors(run.truth)
    # every wheel kept in every sample: the steps telescope to the fit of the long
    # counters, so the error stays within a few counts, far below 2 counts a sample
    assert not rd.rejected.any() and not rd.carried.any()
    quantum = 1 / run.header.counts_per_m[0]  # one count, metres
    bound = 2 * quantum * np.arange(1, rd.n_samples + 1)
    assert np.all(np.abs(err.error_m) < bound)
    assert abs(err.error_m[-1]) < 4 * quantum
    # the start from rest is slow, yet nothing is bridged without slip
    assert not robust_distance(run.header, rec, bridge_speed_ratio=0.5).bridged.any()
    # against the CntS the same run gives (the bend bias of the fastest wheel)
    ref = distances(run.header, rec, run.truth).errors
    assert err.cnts_error_pct == ref.cnts_error_pct
    assert np.array_equal(err.cnts_error_m, ref.cnts_error_m)
    assert err.to_dict()["truth_total_m"] == ref.truth_total_m


def test_simulated_lap_with_paper_slip_rejects_wheels():
    run = simulate_run("paper-test-circuit", laps=1, slip="paper", seed=3, n_odometers=3)
    rec = golden.run(run.header, run.counts, run.imu)
    rd = robust_distance(run.header, rec)
    ev = run.events
    # every odometer that lost contact somewhere is rejected somewhere
    assert set(np.flatnonzero(rd.rejected_counts)) == set(np.unique(ev.odometer))
    # slip only loses distance: the robust distance does not exceed the wheels' paths
    wheel = run.truth.wheel_distance_m[-1].mean()
    assert rd.total_m <= wheel
    summary = rd.to_dict()
    assert summary["rejected_samples"] == rd.rejected_counts.tolist()
    assert 0 < summary["mean_confidence"] < 1


def test_bridging_restores_a_sample_where_every_wheel_slipped():
    n = 3
    h = SessionHeader(n, 800, (CPM,) * n, (0.0, 120.0, 240.0), R_ODO)
    m = 40
    per = 800 * np.ones((m, n), np.int64)
    true_ds = np.full(m, SD)
    # sample 20: the tool moved 5 cm in a gate slot while the wheels rolled 1 cm
    dt = np.full(m, SD / 0.5)
    dt[20] = 0.05 / 0.5
    true_ds[20] = 0.05
    t = np.cumsum(dt)
    rec = hand_records(h, np.arange(1, m + 1), np.cumsum(per, axis=0))
    rec["timestamp"] = np.round(t * h.clock_hz).astype(np.uint64)
    off = robust_distance(h, rec)
    np.testing.assert_allclose(off.total_m, m * SD)
    assert not off.bridged.any()
    on = robust_distance(h, rec, bridge_speed_ratio=0.5)
    np.testing.assert_array_equal(on.bridged, np.arange(m) == 20)
    np.testing.assert_allclose(on.ds_m, true_ds, rtol=1e-9)
    assert on.confidence[20] < 0.5 and on.confidence[19] == 1.0
    # capped: a stop is not bridged
    capped = robust_distance(h, rec, bridge_speed_ratio=0.5, max_bridge_m=0.03)
    assert not capped.bridged.any()


def test_a_fit_beyond_the_physical_limit_is_never_trusted():
    # four wheels consistent with K r = 0.8 (no pipe bend is that tight): the fit is
    # exact, yet the sample must be marked and carried, never fitted with confidence 1
    n = 4
    d, _, _, _ = course(n, [0.0], straight=30)
    d[12] = SD * (1 - 0.8 * np.cos(angles(n)))
    fit = fit_samples(d, angles(n), CPM)
    assert fit.limit_hit[12] and fit.carried[12]
    assert fit.confidence[12] <= 0.5
    assert not fit.limit_hit[np.arange(len(d)) != 12].any()


def test_bouncing_just_after_an_elbow_takes_the_straight_side_reference():
    # eight wheels; for seven samples after the elbow only three neighbours roll: the
    # centred reference still holds the elbow, the one after the samples the straight
    n = 8
    d, s0, k, _ = course(n, [0.0])
    end = int(np.flatnonzero(k > 0)[-1]) + 1
    rows = np.arange(end, end + 7)
    d[rows] = 0.0
    d[rows, 3:6] = SD  # wheels at 135, 180, 225 degrees roll
    fit = fit_samples(d, angles(n), CPM)
    np.testing.assert_allclose(fit.s0, s0, rtol=1e-12)
    assert fit.rejected[rows].sum(axis=1).tolist() == [5] * 7
    np.testing.assert_allclose(fit.kr[rows], 0.0, atol=1e-12)


def test_most_wheels_partly_lifted_do_not_fit_a_false_curvature():
    # two neighbours roll, six read 30 %: four of them (two opposite pairs) fit a
    # curvature exactly; eight such samples in a row must not become the reference
    n = 8
    d, s0, _, _ = course(n, [], straight=60)
    rows = np.arange(20, 28)
    d[rows] = 0.3 * SD
    d[rows, :2] = SD
    fit = fit_samples(d, angles(n), CPM)
    np.testing.assert_allclose(fit.s0, s0, rtol=1e-12)
    assert fit.rejected[rows, 2:].all() and not fit.rejected[rows, :2].any()
    assert fit.carried[rows].all()
