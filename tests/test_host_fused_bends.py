"""The fused bend list on synthetic traces: field bends, opposite and rolled elbows, slip
that is not a bend, the clock convention, and the ILI list's CSV/JSON."""

# Ref: docs/analysis.md ("Bends"), docs/imu.md (MTi-30 noise 0.2 / 0.5 / 1.0 deg, ZYX
#      Euler angles, pitch positive nose down).

import csv
import json
import math

import numpy as np
import pytest

from odoscope.host.bends import match_bends
from odoscope.host.fused_bends import (
    BEND_REPORT_COLUMNS,
    FusedBendParams,
    bend_report,
    bend_type,
    clock_position,
    detect_fused_bends,
    gravity_referenced_elbows,
    heading_vectors,
    nominal_diameter_m,
)
from odoscope.host.truth import Feature, Truth

DS = 0.01
K_ELBOW = 1 / 0.381
R_ODO = 0.1365


def trace(segments, *, roll_deg=30.0, seed=1, k_noise=0.01, imu_noise=(0.2, 0.5, 1.0),
          k_scale=1.0):
    """Per-sample inputs of a level line made of ``segments`` [(length m, K 1/m,
    direction deg gravity referenced)], one sample per ``DS``: the tool heading is
    integrated (dt/ds = K n, n the inside direction about the axis), the odometer K
    and tool-frame phi (direction - roll) get white vector noise of ``k_noise`` and
    are scaled by ``k_scale`` (slip's under-reading), the IMU the MTi-30's noise."""
    rng = np.random.default_rng(seed)
    ks, dirs, s_edges = [], [], [0.0]
    for length, k, d in segments:
        n = round(length / DS)
        ks += [k] * n
        dirs += [d] * n
        s_edges.append(s_edges[-1] + n * DS)
    ks, dirs = np.array(ks), np.radians(dirs)
    m = len(ks)
    t = np.array([1.0, 0.0, 0.0])
    heading = np.empty((m, 3))
    for i in range(m):
        g1 = np.cross([0.0, 0.0, 1.0], t)
        g1 /= np.linalg.norm(g1)
        g2 = np.cross(t, g1)
        nrm = math.cos(dirs[i]) * g1 + math.sin(dirs[i]) * g2
        a = ks[i] * DS  # rotate t by angle a towards nrm (exact for a circular step)
        t = math.cos(a) * t + math.sin(a) * nrm
        t /= np.linalg.norm(t)
        heading[i] = t
    yaw = np.degrees(np.arctan2(heading[:, 1], heading[:, 0]))
    pitch = -np.degrees(np.arcsin(np.clip(heading[:, 2], -1, 1)))
    kx = ks * k_scale * np.cos(dirs) + rng.normal(0, k_noise, m)
    ky = ks * k_scale * np.sin(dirs) + rng.normal(0, k_noise, m)
    k = np.hypot(kx, ky)
    phi = (np.degrees(np.arctan2(ky, kx)) - roll_deg) % 360.0
    noise = rng.standard_normal((3, m)) * np.asarray(imu_noise)[:, None]
    return {
        "s_m": (np.arange(m) + 1) * DS, "k": k, "phi_deg": phi,
        "roll_deg": roll_deg + noise[0], "yaw_deg": yaw + noise[2],
        "pitch_deg": pitch + noise[1], "odometer_radius_m": R_ODO,
    }, np.array(s_edges)


def test_a_field_bend_is_found_with_its_angle_radius_direction_and_edges():
    k = 0.15  # R 6.7 m: 26 D on a 10 in line
    tr, edges = trace([(5.0, 0.0, 0.0), (3.0, k, 180.0), (5.0, 0.0, 0.0)])
    bends = detect_fused_bends(**tr)
    assert len(bends) == 1
    b = bends[0]
    assert b.angle_deg == pytest.approx(math.degrees(3.0 * k), abs=1.0)
    assert b.radius_m == pytest.approx(1 / k, rel=0.05)
    assert abs((b.direction_deg - 180.0 + 180.0) % 360.0 - 180.0) < 5.0
    assert b.start_m == pytest.approx(edges[1], abs=0.05)
    assert b.end_m == pytest.approx(edges[2], abs=0.05)
    assert b.source == "imu+odometers"


def test_the_angle_is_the_imus_when_the_odometers_under_read():
    k = 0.15
    tr, _ = trace([(5.0, 0.0, 0.0), (3.0, k, 180.0), (5.0, 0.0, 0.0)], k_scale=0.85)
    (b,) = detect_fused_bends(**tr)
    assert b.angle_deg == pytest.approx(math.degrees(3.0 * k), abs=1.0)
    assert b.odometer_angle_deg < 0.9 * math.degrees(3.0 * k)


def test_a_five_degree_bend_at_40_d_is_found():
    r = 40 * 0.254
    arc = math.radians(5.0) * r
    tr, _ = trace([(5.0, 0.0, 0.0), (arc, 1 / r, 90.0), (5.0, 0.0, 0.0)], seed=3)
    bends = detect_fused_bends(**tr)
    assert len(bends) == 1
    assert bends[0].angle_deg == pytest.approx(5.0, abs=1.0)
    assert bend_type(bends[0].direction_deg) == "sag"


@pytest.mark.parametrize(("d1", "d2"), [(0.0, 180.0), (90.0, 270.0), (0.0, 90.0)])
def test_two_elbows_without_a_spool_are_two_bends_each_with_its_own_turn(d1, d2):
    arc = math.radians(45.0) / K_ELBOW
    tr, edges = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, d1), (arc, K_ELBOW, d2),
                       (2.0, 0.0, 0.0)], seed=5)
    bends = detect_fused_bends(**tr)
    assert len(bends) == 2
    for b, d, lo, hi in zip(bends, (d1, d2), edges[1:3], edges[2:4], strict=True):
        assert b.angle_deg == pytest.approx(45.0, abs=2.0)
        assert abs((b.direction_deg - d + 180.0) % 360.0 - 180.0) < 5.0
        assert b.start_m == pytest.approx(lo, abs=0.05)
        assert b.end_m == pytest.approx(hi, abs=0.05)


def test_slip_is_not_a_bend():
    """A burst of a stopped wheel, a partial slip of one wheel over 0.3 m: the odometers
    see curvature, the IMU sees a straight."""
    tr, _ = trace([(6.0, 0.0, 0.0)], seed=7)
    k, phi = tr["k"].copy(), tr["phi_deg"].copy()
    k[100:108] = 2.0 / R_ODO  # stopped wheel: K r = 2
    k[300:330] = 1.5  # partial slip, steady
    phi[300:330] = 120.0
    bends = detect_fused_bends(**{**tr, "k": k, "phi_deg": phi})
    assert bends == []
    # the same trace without IMU is believed: the odometers alone cannot tell
    no_imu = {key: v for key, v in tr.items() if key not in ("yaw_deg", "pitch_deg")}
    alone = detect_fused_bends(**{**no_imu, "k": k, "phi_deg": phi})
    assert len(alone) == 1 and alone[0].source == "odometers"
    assert alone[0].start_m == pytest.approx(3.0, abs=0.05)


def test_bounces_at_the_welds_do_not_move_the_edges():
    """A wheel bounces where it crosses the weld at each end of an elbow: a few samples
    the curvature rejects (K r = 2) from the first sample of the elbow on, and from its
    last one on. The median alone leans the start inwards; the edges stay within 2 cm,
    and the radius (median plausible K) is the elbow's."""
    arc = math.radians(45.0) / K_ELBOW
    tr, edges = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, 0.0), (2.0, 0.0, 0.0)], seed=19)
    k = tr["k"].copy()
    first, last = round(edges[1] / DS), round(edges[2] / DS) - 1
    k[first + 1:first + 7] = 2.0 / R_ODO
    k[last + 1:last + 6] = 2.0 / R_ODO
    (b,) = detect_fused_bends(**{**tr, "k": k})
    assert b.start_m == pytest.approx(edges[1], abs=0.02)
    assert b.end_m == pytest.approx(edges[2], abs=0.02)
    assert b.radius_m == pytest.approx(1 / K_ELBOW, rel=0.02)
    assert b.angle_deg == pytest.approx(45.0, abs=2.0)


def test_an_elbow_whose_wheels_all_bounce_in_its_middle_stays_one_bend():
    """40 samples in the middle of a 90 deg elbow where the curvature is rejected: the
    running median has nothing there for 26 samples (more than ``merge_gap_m``), which
    does not make two bends of one."""
    arc = math.radians(90.0) / K_ELBOW
    tr, edges = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, 90.0), (2.0, 0.0, 0.0)], seed=23)
    k = tr["k"].copy()
    first = round(edges[1] / DS)
    k[first + 10:first + 50] = 2.0 / R_ODO
    (b,) = detect_fused_bends(**{**tr, "k": k})
    assert b.angle_deg == pytest.approx(90.0, abs=2.0)
    assert b.start_m == pytest.approx(edges[1], abs=0.02)
    assert b.end_m == pytest.approx(edges[2], abs=0.02)


def test_the_edge_of_the_run_gets_its_heading_from_the_bend_itself():
    arc = math.radians(45.0) / K_ELBOW
    tr, _ = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, 0.0)], seed=9)
    bends = detect_fused_bends(**tr)
    assert len(bends) == 1
    assert bends[0].angle_deg == pytest.approx(45.0, abs=3.0)


def test_directions_are_gravity_referenced_not_tool_frame():
    arc = math.radians(45.0) / K_ELBOW
    for roll in (0.0, 75.0, 200.0):
        tr, _ = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, 270.0), (2.0, 0.0, 0.0)],
                      roll_deg=roll, seed=11)
        (b,) = detect_fused_bends(**tr)
        assert abs((b.direction_deg - 270.0 + 180.0) % 360.0 - 180.0) < 3.0
        assert abs((b.odometer_direction_deg - 270.0 + 180.0) % 360.0 - 180.0) < 3.0
        assert abs((b.tool_direction_deg - (270.0 - roll) + 180.0) % 360.0 - 180.0) < 3.0
        assert clock_position(b.direction_deg) in ("5:54", "5:55", "5:56", "5:57", "5:58",
                                                   "5:59", "6:00", "6:01", "6:02", "6:03",
                                                   "6:04", "6:05", "6:06")
        assert bend_type(b.direction_deg) == "overbend"


def test_clock_positions_and_bend_types():
    assert [clock_position(d) for d in (90.0, 180.0, 270.0, 0.0, 135.0, 90.5, 89.5, 360.0)] \
        == ["12:00", "3:00", "6:00", "9:00", "1:30", "12:01", "11:59", "9:00"]
    assert clock_position(float("nan")) == ""
    assert [bend_type(d) for d in (0.0, 350.0, 180.0, 90.0, 270.0, 45.0)] == \
        ["horizontal left", "horizontal left", "horizontal right", "sag", "overbend",
         "combined"]


def test_heading_vectors_follow_the_mti_convention():
    u = heading_vectors(np.array([0.0, 90.0, 0.0]), np.array([0.0, 0.0, 30.0]))
    np.testing.assert_allclose(u, [[1, 0, 0], [0, 1, 0], [math.cos(math.radians(30)), 0,
                                                          -0.5]], atol=1e-12)


def test_nominal_diameter_from_the_outer_diameter():
    assert nominal_diameter_m(0.27305) == pytest.approx(0.254)
    assert nominal_diameter_m(0.1143) == pytest.approx(0.1016)
    assert nominal_diameter_m(0.3) == 0.3
    assert math.isnan(nominal_diameter_m(0.0))


def test_bend_report_csv_and_json_round_trip(tmp_path):
    arc = math.radians(45.0) / K_ELBOW
    tr, _ = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, 0.0), (1.0, 0.0, 0.0),
                   (arc, K_ELBOW, 180.0), (2.0, 0.0, 0.0)], seed=13)
    bends = detect_fused_bends(**tr)
    rep = bend_report(bends, 0.27305, {1: 7})
    assert rep.diameter_m == pytest.approx(0.254)
    p = rep.write_csv(tmp_path / "bends.csv")
    with open(p) as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == BEND_REPORT_COLUMNS
    assert len(rows) == 3
    back = [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]
    for r, b in zip(back, bends, strict=True):
        assert float(r["start_m"]) == pytest.approx(b.start_m, rel=1e-5)
        assert float(r["angle_deg"]) == pytest.approx(b.angle_deg, rel=1e-5)
        assert float(r["radius_d"]) == pytest.approx(b.radius_m / 0.254, rel=1e-5)
        strain = 100 * 0.27305 / 2 / b.radius_m
        assert float(r["strain_pct"]) == pytest.approx(strain, rel=1e-5)
        assert r["true_start_m"] == ""
    assert [r["elbow"] for r in back] == ["", "7"]
    assert [r["clock"] for r in back] == [clock_position(b.direction_deg) for b in bends]
    j = json.loads(rep.write_json(tmp_path / "bends.json").read_text())
    assert tuple(j["columns"]) == BEND_REPORT_COLUMNS
    assert [r["number"] for r in j["rows"]] == [1, 2]
    assert j["rows"][0]["true_start_m"] is None
    assert j["rows"][1]["elbow"] == 7
    assert j == json.loads(json.dumps(rep.to_dict()))
    unknown = bend_report(bends, None).to_dict()
    assert unknown["diameter_m"] is None
    assert all(r["radius_d"] is None and r["strain_pct"] is None for r in unknown["rows"])


def test_gravity_referenced_elbows_add_the_true_roll():
    s = np.linspace(0, 3, 301)
    k = np.where((s > 1) & (s < 2), 1.0, 0.0)
    truth = Truth(time_s=s, distance_m=s, curvature=k,
                  bend_direction_deg=np.where(k > 0, 40.0, np.nan),
                  roll_deg=np.full_like(s, 30.0), pitch_deg=np.zeros_like(s),
                  yaw_deg=np.zeros_like(s), wheel_distance_m=np.zeros((301, 3)),
                  counted_distance_m=np.zeros((301, 3)), lap=np.zeros(301, np.int64),
                  features=[Feature("flange", 0.5, 0.5),
                            Feature("elbow", 1.0, 2.0, angle_deg=57.3, radius_m=1.0,
                                    direction_deg=90.0)])
    out = gravity_referenced_elbows(truth)
    assert out[0] == truth.features[0]
    assert out[1].direction_deg == pytest.approx(70.0)
    assert out[1].angle_deg == 57.3


def test_match_bends_pairs_the_fused_list():
    arc = math.radians(45.0) / K_ELBOW
    tr, edges = trace([(2.0, 0.0, 0.0), (arc, K_ELBOW, 0.0), (arc, K_ELBOW, 180.0),
                       (2.0, 0.0, 0.0)], seed=17)
    bends = detect_fused_bends(**tr)
    feats = [Feature("elbow", float(edges[1]), float(edges[2]), angle_deg=45.0,
                     direction_deg=0.0),
             Feature("elbow", float(edges[2]), float(edges[3]), angle_deg=45.0,
                     direction_deg=180.0)]
    m = match_bends(bends, feats, tolerance_m=0.1)
    assert m.pairs == [(0, 0), (1, 1)]
    assert np.all(np.abs(m.direction_errors_deg) < 5.0)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"median_window": 4}, "median_window must be odd and positive, not 4"),
    ({"max_kr": 0.0}, "max_kr must be positive or None, not 0.0"),
    ({"noise_factor": 0.0}, "noise_factor and min_threshold must be positive"),
    ({"split_deg": 0.0}, r"split_deg must be in \(0, 180\], not 0.0"),
    ({"split_samples": 0}, "split_samples must be at least 1, not 0"),
    ({"heading_margin": -1}, "heading_margin must not be negative, not -1"),
    ({"merge_gap_m": -0.1}, "merge_gap_m and min_length_m must not be negative"),
    ({"min_turn_deg": 180.0}, r"min_turn_deg must be in \[0, 180\), not 180.0"),
    ({"turn_sigma": -1.0}, "turn_sigma and min_turn_ratio must not be negative"),
])
def test_bad_parameters_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        FusedBendParams(**kwargs)


def test_arrays_of_different_lengths_are_refused():
    tr, _ = trace([(1.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match=r"^yaw_deg has 99 samples, k has 100$"):
        detect_fused_bends(**{**tr, "yaw_deg": tr["yaw_deg"][:-1]})
    assert detect_fused_bends(np.zeros(0), np.zeros(0), np.zeros(0)) == []


@pytest.mark.parametrize("rows", [1, 5, 1 << 16])
def test_headings_and_their_noise_are_the_whole_array_formulas(monkeypatch, rows):
    """heading_vectors written column by column, and the heading noise from blocks of
    pairs, equal the whole-array expressions bit for bit."""
    from odoscope.host import fused_bends as fb

    monkeypatch.setattr(fb, "_NOISE_ROWS", rows)
    rng = np.random.default_rng(rows)
    for m in (2, 3, 50, 2001):
        yaw = rng.uniform(-180.0, 180.0, m).astype(np.float32)
        pitch = rng.uniform(-80.0, 80.0, m).astype(np.float32)
        y = np.radians(np.asarray(yaw, np.float64))
        p = np.radians(np.asarray(pitch, np.float64))
        ref = np.stack([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), -np.sin(p)], axis=1)
        u = fb.heading_vectors(yaw, pitch)
        assert np.array_equal(u, ref)
        valid = rng.random(m) > 0.2
        valid[:2] = True
        ok = valid[1:] & valid[:-1]
        dots = np.clip(np.sum(u[1:][ok] * u[:-1][ok], axis=1), -1.0, 1.0)
        want = float(np.median(np.degrees(np.arccos(dots)))
                     / (math.sqrt(2.0) * math.sqrt(2.0 * math.log(2.0))))
        assert fb._heading_noise_deg(u, valid) == want
