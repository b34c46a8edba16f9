"""The 3D centreline: exact integration on attitudes with closed-form paths (circle,
helix, incline, a loop through the vertical, an elbow in an oblique plane), stale
samples, reverse travel, anchors, errors against the truth, lap closure, the files."""

# Ref: docs/centreline.md (conventions, rules, anchors, errors, lap closure).

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from odoscope.host.centreline import (
    analysis_centreline,
    centreline,
    centreline_errors,
    lap_closure,
    tool_axis,
)
from odoscope.host.truth import Truth
from odoscope.sim.pipeline import Pipeline, Section

EXACT = 1e-9


def wrap(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def euler_of(t):
    """ZYX yaw and pitch (deg) of tool axes t (M, 3), as sim/pig.py makes them."""
    return (np.degrees(np.arctan2(t[:, 1], t[:, 0])),
            np.degrees(-np.arcsin(np.clip(t[:, 2], -1.0, 1.0))))


def truth_of(s, pos, time_s=None):
    """A Truth with positions ``pos`` along distances ``s`` (other fields filler)."""
    n = len(s)
    z = np.zeros(n)
    return Truth(time_s=np.arange(n, dtype=float) if time_s is None else time_s,
                 distance_m=s, curvature=z, bend_direction_deg=z, roll_deg=z, pitch_deg=z,
                 yaw_deg=z, wheel_distance_m=np.zeros((n, 3)),
                 counted_distance_m=np.zeros((n, 3)), lap=np.zeros(n, np.int64),
                 position_m=pos)


# ----------------------------------------------------------------------- exact paths


@pytest.mark.parametrize("rule", ["euler", "arc"])
def test_a_horizontal_circle_is_exact(rule):
    r = 1.7
    s = np.linspace(0.0, 3 * 2 * np.pi * r, 1501)  # three turns, wrapped yaw
    c = centreline(s, wrap(np.degrees(s / r)), np.zeros_like(s), rule=rule)
    assert np.max(np.abs(c.x_m - r * np.sin(s / r))) < EXACT
    assert np.max(np.abs(c.y_m - r * (1 - np.cos(s / r)))) < EXACT
    assert np.max(np.abs(c.z_m)) < EXACT


def test_a_helix_is_exact_with_the_euler_rule_and_close_with_the_arc_rule():
    p_deg, w = 12.0, 0.8  # pitch 12 deg nose down (descending), yaw rate 0.8 rad/m
    s = np.linspace(0.0, 20.0, 2001)
    yaw, pitch = wrap(np.degrees(w * s)), np.full_like(s, p_deg)
    cp, sp = math.cos(math.radians(p_deg)), math.sin(math.radians(p_deg))
    want = np.stack([cp / w * np.sin(w * s), cp / w * (1 - np.cos(w * s)), -s * sp], axis=1)
    c = centreline(s, yaw, pitch)
    assert np.max(np.abs(c.position_m - want)) < EXACT
    # the arc rule turns along great circles: off by O(h^2) per metre on a helix
    a = centreline(s, yaw, pitch, rule="arc")
    h = s[1] - s[0]
    bound = s[-1] * (w * h) ** 2
    err = np.max(np.abs(a.position_m - want))
    assert EXACT < err < bound


@pytest.mark.parametrize("pitch_deg", [-20.0, 7.5])
def test_a_straight_incline_goes_up_for_a_negative_pitch(pitch_deg):
    rng = np.random.default_rng(3)
    s = np.cumsum(rng.uniform(0.001, 0.02, 400))  # uneven steps, none dropped
    yaw = 35.0
    c = centreline(s, np.full_like(s, yaw), np.full_like(s, pitch_deg))
    p, y = math.radians(pitch_deg), math.radians(yaw)
    assert np.allclose(c.x_m, s * math.cos(p) * math.cos(y), atol=EXACT, rtol=0)
    assert np.allclose(c.y_m, s * math.cos(p) * math.sin(y), atol=EXACT, rtol=0)
    assert np.allclose(c.z_m, -s * math.sin(p), atol=EXACT, rtol=0)
    assert np.sign(c.z_m[-1]) == -np.sign(pitch_deg)


def test_the_first_sample_is_reached_from_the_origin_on_its_own_heading():
    c = centreline([0.5, 1.0], [90.0, 90.0], [0.0, 0.0], origin_m=(1.0, 2.0, 3.0))
    assert np.allclose(c.position_m, [[1.0, 2.5, 3.0], [1.0, 3.0, 3.0]], atol=EXACT)


@pytest.mark.parametrize("rule", ["euler", "arc"])
def test_a_loop_through_the_vertical_is_exact(rule):
    r = 0.9
    s = np.linspace(0.0, 2 * np.pi * r, 777)
    th = s / r
    t = np.stack([np.cos(th) * math.cos(0.4), np.cos(th) * math.sin(0.4), np.sin(th)], 1)
    yaw, pitch = euler_of(t)
    c = centreline(s, yaw, pitch, rule=rule)
    want = (r * np.sin(th))[:, None] * [math.cos(0.4), math.sin(0.4), 0.0]
    want[:, 2] = r * (1 - np.cos(th))
    assert np.max(np.abs(c.position_m - want)) < EXACT
    if rule == "euler":
        assert 1 <= c.arc_steps <= 4  # the steps over the top and the bottom of the loop


def test_an_elbow_in_an_oblique_plane_is_exact_with_the_arc_rule():
    pipe = Pipeline("oblique", (Section("straight", length_m=1.0),
                                Section("elbow", angle_deg=90, radius_m=0.6,
                                        direction_deg=37.0),
                                Section("straight", length_m=1.0),
                                Section("elbow", angle_deg=60, radius_m=0.4,
                                        direction_deg=250.0)))
    s = np.concatenate([[0.0], pipe.section_starts_m[1:],
                        np.linspace(0, pipe.length_m, 900)])
    s = np.unique(s)  # every section boundary is a sample: each step is one plane arc
    pos, t, _, _ = pipe.frame(s)
    yaw, pitch = euler_of(t)
    c = centreline(s, yaw, pitch, rule="arc")
    assert np.max(np.abs(c.position_m - pos)) < 1e-8
    e = centreline(s, yaw, pitch)  # euler: second order, close on 2 mm steps
    assert np.max(np.abs(e.position_m - pos)) < 1e-4


@settings(max_examples=60, deadline=None)
@given(heading=st.floats(-180, 180), elevation=st.floats(-60, 60),
       direction=st.floats(0, 360), angle=st.floats(1, 180), radius=st.floats(0.2, 30),
       n=st.integers(2, 300))
def test_any_planar_arc_is_exact_with_the_arc_rule(heading, elevation, direction, angle,
                                                    radius, n):
    pipe = Pipeline("arc", (Section("elbow", angle_deg=angle, radius_m=radius,
                                    direction_deg=direction),),
                    start_heading_deg=heading, start_elevation_deg=elevation)
    s = np.linspace(0.0, pipe.length_m, n)
    pos, t, _, _ = pipe.frame(s)
    yaw, pitch = euler_of(t)
    c = centreline(s, yaw, pitch, rule="arc")
    assert np.max(np.abs(c.position_m - pos)) < 1e-9 * max(1.0, radius)


def test_tool_axis_is_the_simulators_convention():
    pipe = Pipeline("climb", (Section("straight", length_m=1.0),
                              Section("elbow", angle_deg=80, radius_m=0.5,
                                      direction_deg=90.0)))  # up
    _, t, _, _ = pipe.frame(np.linspace(0, pipe.length_m, 50))
    yaw, pitch = euler_of(t)
    assert np.allclose(tool_axis(yaw, pitch), t, atol=1e-12)
    assert pitch[-1] < -70  # climbing: nose up is negative pitch


# ----------------------------------------------------------------------- samples


def test_reverse_travel_retraces_the_line():
    s = np.concatenate([np.linspace(0, 2, 201), np.linspace(1.99, 1.0, 100)])
    yaw = wrap(np.degrees(s / 1.5))  # the tool turns back with its position
    c = centreline(s, yaw, np.zeros_like(s))
    fwd = centreline(s[:201], yaw[:201], np.zeros(201))
    i = np.searchsorted(s[:201], 1.0)
    assert np.allclose(c.position_m[-1], fwd.position_m[i], atol=EXACT)
    assert c.path_length_m == pytest.approx(3.0)


def test_stale_samples_are_interpolated_from_their_neighbours_and_flagged():
    r = 2.0
    s = np.linspace(0.0, 6.0, 601)
    yaw = wrap(np.degrees(s / r))
    good = centreline(s, yaw, np.zeros_like(s))
    valid = np.ones_like(s, bool)
    valid[[0, 1, 50, 51, 52, 300, 599, 600]] = False
    bad_yaw, bad_pitch = yaw.copy(), np.zeros_like(s)
    bad_yaw[~valid], bad_pitch[~valid] = 123.0, -80.0  # what a stale record might hold
    bad_yaw[400] = np.nan  # NaN counts as invalid too
    c = centreline(s, bad_yaw, bad_pitch, valid)
    assert np.count_nonzero(c.interpolated) == 9
    assert c.interpolated[400] and not c.interpolated[399]
    # yaw is linear along the path: the interpolation restores it except where it is
    # held at the ends
    inner = np.ones_like(s, bool)
    inner[[0, 1, 599, 600]] = False
    assert np.allclose(c.yaw_deg[inner], good.yaw_deg[inner], atol=1e-9)
    assert c.yaw_deg[0] == pytest.approx(yaw[2]) and c.yaw_deg[600] == pytest.approx(yaw[598])
    assert np.max(np.abs(c.position_m[2:599] - good.position_m[2:599])) < 1e-4


def test_a_dropped_increment_moves_every_later_point():
    s = np.linspace(0.0, 3.0, 301)
    c = centreline(s, np.zeros_like(s), np.zeros_like(s))
    assert np.allclose(c.x_m, s, atol=EXACT)  # each increment counted once


# ----------------------------------------------------------------------- anchors


def _drifting_line():
    """A straight line east whose yaw reads 3 deg off: the integration drifts north."""
    s = np.linspace(0.0, 30.0, 3001)
    return s, np.full_like(s, 3.0), np.zeros_like(s)


def test_anchors_hold_the_drift_and_the_line_passes_through_them():
    s, yaw, pitch = _drifting_line()
    anchors = [(0.0, 0.0, 0.0, 0.0), (10.0, 10.0, 0.0, 0.0), (30.0, 30.0, 0.0, 0.0)]
    c = centreline(s, yaw, pitch, anchors=anchors)
    for a in anchors:
        i = int(np.flatnonzero(np.isclose(s, a[0]))[0])
        assert np.allclose(c.position_m[i], a[1:], atol=1e-9)
    raw = centreline(s, yaw, pitch)
    drift = math.sin(math.radians(3.0))
    assert np.allclose(c.anchor_corrections_m[:, 1], [0.0, -10 * drift, -30 * drift])
    # between anchors, the correction is linear in distance: the lateral error of a
    # straight drift vanishes and the along-track scale 1 - cos(3 deg) is spread too
    assert np.max(np.abs(c.y_m)) < 1e-9
    assert np.max(np.abs(c.x_m - s)) < 1e-9
    assert np.max(np.abs(raw.y_m)) == pytest.approx(30 * drift)


def test_one_anchor_translates_and_the_correction_is_held_beyond_the_last():
    s, yaw, pitch = _drifting_line()
    raw = centreline(s, yaw, pitch)
    c = centreline(s, yaw, pitch, anchors=[(12.34, 5.0, 6.0, 7.0)])
    shift = c.position_m - raw.position_m
    assert np.allclose(shift, shift[0], atol=1e-12)
    here = [np.interp(12.34, s, c.position_m[:, j]) for j in range(3)]
    assert np.allclose(here, [5.0, 6.0, 7.0], atol=1e-9)
    two = centreline(s, yaw, pitch, anchors=[(5.0, 5.0, 0.0, 0.0), (10.0, 10.0, 0.0, 0.0)])
    after = two.position_m[s >= 10.0] - raw.position_m[s >= 10.0]
    assert np.allclose(after, after[0], atol=1e-12)


def test_an_anchor_is_placed_where_the_run_first_reaches_its_distance():
    s = np.concatenate([np.linspace(0, 2, 201), np.linspace(1.99, 0.5, 150),
                        np.linspace(0.51, 3.0, 250)])
    yaw = np.where(np.arange(len(s)) < 201, 0.0, 90.0)  # later passes are "elsewhere"
    c = centreline(s, yaw, np.zeros_like(s), anchors=[(1.0, 1.0, 0.0, 0.0)])
    assert np.allclose(c.anchor_corrections_m, 0.0, atol=1e-12)


@pytest.mark.parametrize(("anchors", "message"), [
    ([(1.0, 2.0, 3.0)], r"^anchors must be rows of \(distance_m, x_m, y_m, z_m\)$"),
    ("abc", r"^anchors must be rows of \(distance_m, x_m, y_m, z_m\)$"),
    ([(1.0, 0, 0, math.nan)], r"^anchors must be finite$"),
    ([(2.0, 0, 0, 0), (1.0, 0, 0, 0)], r"^anchor distances must be strictly increasing$"),
    ([(1.0, 0, 0, 0), (9.0, 0, 0, 0)],
     r"^anchor 1 at 9 m lies outside the run's distance \(0 to 3 m\)$"),
])
def test_bad_anchors_are_refused(anchors, message):
    s = np.linspace(0.0, 3.0, 31)
    with pytest.raises(ValueError, match=message):
        centreline(s, np.zeros_like(s), np.zeros_like(s), anchors=anchors)


@pytest.mark.parametrize(("args", "kwargs", "message"), [
    (([0.0, 1.0], [0.0], [0.0, 0.0]), {},
     r"^distance_m, yaw_deg, pitch_deg and valid must be 1-D arrays of one length, not "
     r"shapes \(2,\), \(1,\), \(2,\), \(2,\)$"),
    (([], [], []), {}, r"^no sample: the centreline needs at least one$"),
    (([0.0, math.inf], [0.0, 0.0], [0.0, 0.0]), {}, r"^distance_m must be finite$"),
    (([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [False, False]), {},
     r"^no valid attitude sample: the centreline needs at least one$"),
    (([0.0, 1.0], [math.nan, 0.0], [0.0, math.nan]), {},
     r"^no valid attitude sample: the centreline needs at least one$"),
    (([0.0], [0.0], [0.0]), {"rule": "simpson"},
     r"^unknown rule 'simpson' \(one of euler, arc\)$"),
    (([0.0], [0.0], [0.0]), {"origin_m": (0.0, 1.0)}, r"^origin_m must be 3 finite numbers$"),
    (([0.0], [0.0], [0.0]), {"start_distance_m": math.nan},
     r"^start_distance_m must be finite$"),
])
def test_bad_inputs_are_refused(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        centreline(*args, **kwargs)


# ----------------------------------------------------------------------- errors


def test_errors_against_a_truth_known_in_closed_form():
    r = 3.0
    s = np.linspace(0.0, 2 * np.pi * r, 2001)
    pos = np.stack([r * np.sin(s / r), r * (1 - np.cos(s / r)), 0.2 * s], axis=1)
    pos += np.array([5.0, 6.0, 7.0])
    truth = truth_of(s, pos, time_s=s / 0.5)
    # the tool reads 1 % short and its pitch 0.5 deg high: errors known in closed form
    slope = -math.degrees(math.atan(0.2))
    ts = s[::4]
    c = centreline(0.99 * ts, wrap(np.degrees(ts / r)), np.full_like(ts, slope + 0.5),
                   origin_m=(1.0, 1.0, 1.0))
    e = centreline_errors(c, truth, ts / 0.5)
    assert e.shifted
    assert np.allclose(e.truth_m, pos[::4] - pos[0] + 1.0, atol=1e-12)
    assert np.allclose(e.error_m, c.position_m - e.truth_m, atol=1e-15)
    want = centreline(0.99 * ts, wrap(np.degrees(ts / r)), np.full_like(ts, slope + 0.5),
                      origin_m=(1.0, 1.0, 1.0)).position_m - (pos[::4] - pos[0] + 1.0)
    assert np.allclose(e.error_m, want, atol=1e-12)
    assert e.travelled_m == pytest.approx(s[-1])
    st = e.stats
    assert st["3d"]["end_m"] == pytest.approx(np.linalg.norm(want[-1]))
    assert st["horizontal"]["max_m"] == pytest.approx(np.max(np.hypot(want[:, 0], want[:, 1])))
    assert st["vertical"]["rms_m"] == pytest.approx(np.sqrt(np.mean(want[:, 2] ** 2)))
    assert st["3d"]["end_pct"] == pytest.approx(100 * st["3d"]["end_m"] / s[-1])
    json.dumps(e.to_dict(), allow_nan=False)


def test_anchored_lines_are_compared_in_the_truths_own_coordinates():
    s = np.linspace(0.0, 10.0, 101)
    pos = np.stack([s, np.zeros_like(s), np.zeros_like(s)], 1) + np.array([100.0, 200.0, 5.0])
    truth = truth_of(s, pos)
    c = centreline(s, np.zeros_like(s), np.zeros_like(s),
                   anchors=[(0.0, 100.0, 200.0, 5.0)])
    e = centreline_errors(c, truth, np.arange(len(s), dtype=float))
    assert not e.shifted and e.stats["3d"]["max_m"] < 1e-9
    moved = centreline_errors(c, truth, np.arange(len(s), dtype=float), shift=True)
    assert moved.stats["3d"]["max_m"] == pytest.approx(math.sqrt(100**2 + 200**2 + 5**2))


def test_errors_need_truth_positions_and_one_time_per_sample():
    s = np.linspace(0.0, 1.0, 11)
    c = centreline(s, np.zeros_like(s), np.zeros_like(s))
    old = truth_of(s, None)
    with pytest.raises(ValueError, match=r"^the truth has no centreline positions \(a "
                       r"version 1 truth file\); simulate the run again$"):
        centreline_errors(c, old, s)
    with pytest.raises(ValueError, match=r"^time_s must have one time per sample \(11\), "
                       r"not shape \(10,\)$"):
        centreline_errors(c, truth_of(s, np.zeros((11, 3))), s[:10])


# ----------------------------------------------------------------------- laps


def test_laps_of_a_loop_close_and_a_turn_rate_error_opens_them_as_known():
    r, laps = 1.0, 3
    s = np.linspace(0.0, laps * 2 * np.pi * r, laps * 1000 + 1)
    lap = np.minimum((s // (2 * np.pi * r)).astype(int), laps - 1)
    closed = lap_closure(centreline(s, wrap(np.degrees(s / r)), np.zeros_like(s)), lap)
    assert list(closed.lap) == [0, 1, 2] and list(closed.start_sample) == [0, 1000, 2000]
    assert np.max(closed.closure_m) < 1e-9
    # a turn rate 2 % high: the tool draws a circle of curvature kappa = 1.02 / r, so
    # after each lap's 2 pi r it has gone past its start; closure in closed form
    kappa = 1.02 / r
    c = centreline(s, wrap(np.degrees(kappa * s)), np.full_like(s, 1.0))
    d = lap_closure(c, lap)
    a = s[[0, 1000, 2000]]
    b = s[[1000, 2000, 3000]]

    def p(x):
        return np.stack([np.sin(kappa * x), 1 - np.cos(kappa * x)], 1) / kappa

    vec = (p(b) - p(a)) * math.cos(math.radians(1.0))
    head = np.stack([np.cos(kappa * a), np.sin(kappa * a)], 1)
    assert np.allclose(d.along_m, np.sum(vec * head, 1), atol=1e-9)
    assert np.allclose(d.cross_m, head[:, 0] * vec[:, 1] - head[:, 1] * vec[:, 0], atol=1e-9)
    assert np.allclose(d.vertical_m, -(b - a) * math.sin(math.radians(1.0)), atol=1e-9)
    assert np.allclose(d.closure_m, np.sqrt(d.along_m**2 + d.cross_m**2 + d.vertical_m**2))
    assert np.all(d.cross_m > 0.005)  # past the start it is turning left
    with pytest.raises(ValueError, match=r"^lap must have one entry per sample \(3001\), "
                       r"not shape \(2,\)$"):
        lap_closure(c, [0, 1])


# ----------------------------------------------------------------------- files


def test_csv_json_and_plot(tmp_path):
    s = np.linspace(0.0, 5.0, 51)
    yaw = np.degrees(s / 2)
    valid = np.ones_like(s, bool)
    valid[3] = False
    c = centreline(s, yaw, np.full_like(s, -5.0), valid, anchors=[(1.0, 1.0, 0.0, 0.0)])
    truth = truth_of(s, c.position_m + np.array([0.0, 0.01, 0.0]))
    e = centreline_errors(c, truth, np.arange(len(s), dtype=float))
    lines = c.write_csv(tmp_path / "c.csv", e).read_text().splitlines()
    assert lines[0] == ("distance_m,x_m,y_m,z_m,yaw_deg,pitch_deg,interpolated,true_x_m,"
                        "true_y_m,true_z_m,error_horizontal_m,error_vertical_m,error_3d_m")
    table = np.array([[float(v) for v in row.split(",")] for row in lines[1:]])
    assert np.allclose(table[:, 1:4], c.position_m, atol=1e-6)
    assert np.allclose(table[:, 10], 0.01, atol=1e-6)
    assert table[3, 6] == 1 and table[:, 6].sum() == 1
    plain = c.write_csv(tmp_path / "p.csv").read_text().splitlines()
    assert plain[0].split(",")[-1] == "interpolated"
    doc = json.loads(c.write_json(tmp_path / "c.json", e).read_text())
    assert doc["summary"]["anchors"] == 1 and doc["summary"]["interpolated_samples"] == 1
    assert doc["summary"]["end_m"] == pytest.approx(list(c.position_m[-1]))
    assert doc["errors"]["stats"]["horizontal"]["max_m"] == pytest.approx(0.01)
    assert doc["samples"]["x_m"] == pytest.approx(list(c.x_m))
    png = c.plot(tmp_path / "c.png", e)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert c.plot(tmp_path / "n.png").stat().st_size > 1000
    other = centreline(s[:10], yaw[:10], np.zeros(10))
    with pytest.raises(ValueError, match=r"^the errors have 51 samples, the centreline 10$"):
        other.write_csv(tmp_path / "x.csv", e)


def _whole_csv(c, errors) -> str:
    """Reference: the CSV formatted a value at a time over the whole table."""
    cols = [("distance_m", c.distance_m, "%.6f"), ("x_m", c.x_m, "%.6f"),
            ("y_m", c.y_m, "%.6f"), ("z_m", c.z_m, "%.6f"), ("yaw_deg", c.yaw_deg, "%.4f"),
            ("pitch_deg", c.pitch_deg, "%.4f"),
            ("interpolated", c.interpolated.astype(np.float64), "%d")]
    if errors is not None:
        cols += [("true_x_m", errors.truth_m[:, 0], "%.6f"),
                 ("true_y_m", errors.truth_m[:, 1], "%.6f"),
                 ("true_z_m", errors.truth_m[:, 2], "%.6f"),
                 ("error_horizontal_m", errors.horizontal_m, "%.6f"),
                 ("error_vertical_m", errors.vertical_m, "%.6f"),
                 ("error_3d_m", errors.error_3d_m, "%.6f")]
    lines = [",".join(x[0] for x in cols)]
    for i in range(c.n_samples):
        lines.append(",".join("" if not math.isfinite(float(v[i])) else f % float(v[i])
                              for _, v, f in cols))
    return "\n".join(lines) + "\n"


def _whole_json(c, errors) -> str:
    """Reference: json.dumps of the whole document."""
    def num(x):
        return float(x) if math.isfinite(float(x)) else None

    samples = {"distance_m": c.distance_m, "x_m": c.x_m, "y_m": c.y_m, "z_m": c.z_m,
               "yaw_deg": c.yaw_deg, "pitch_deg": c.pitch_deg}
    out = {"summary": c.to_dict(), "errors": None,
           "samples": {k: [num(x) for x in v] for k, v in samples.items()}}
    out["samples"]["interpolated"] = [bool(x) for x in c.interpolated]
    if errors is not None:
        out["errors"] = errors.to_dict()
        for k, v in (("true_x_m", errors.truth_m[:, 0]), ("true_y_m", errors.truth_m[:, 1]),
                     ("true_z_m", errors.truth_m[:, 2]),
                     ("error_horizontal_m", errors.horizontal_m),
                     ("error_vertical_m", errors.vertical_m), ("error_3d_m", errors.error_3d_m)):
            out["samples"][k] = [num(x) for x in v]
    return json.dumps(out, allow_nan=False) + "\n"


@pytest.mark.parametrize("rows", [1, 3, 1 << 16])
def test_files_in_blocks_are_the_bytes_of_the_whole_table(tmp_path, monkeypatch, rows):
    from odoscope.host import centreline as centreline_module

    monkeypatch.setattr(centreline_module, "WRITE_ROWS", rows)
    s = np.linspace(0.0, 3.0, 31)
    valid = np.ones_like(s, bool)
    valid[[3, 17]] = False
    c = centreline(s, np.degrees(s / 2) - 170.0, np.full_like(s, -5.0), valid)
    pos = c.position_m + 0.01
    pos[[0, 5, 6, 30], 1] = math.nan  # truth unknown there: empty cells, nulls
    e = centreline_errors(c, truth_of(s, pos), np.arange(len(s), dtype=float))
    for errors in (e, None):
        assert c.write_csv(tmp_path / "c.csv", errors).read_text() == _whole_csv(c, errors)
        assert c.write_json(tmp_path / "c.json", errors).read_text() == \
            _whole_json(c, errors)
    empty = centreline(s[:1], [0.0], [0.0])
    assert empty.write_json(tmp_path / "e.json").read_text() == _whole_json(empty, None)


def test_nan_is_an_empty_csv_cell(tmp_path):
    c = centreline([0.0, 1.0], [0.0, 0.0], [0.0, 0.0])
    truth = truth_of(np.array([0.0, 1.0]), np.array([[0, 0, 0], [math.nan, 0, 0]]))
    e = centreline_errors(c, truth, [0.0, 1.0])
    row = c.write_csv(tmp_path / "c.csv", e).read_text().splitlines()[2].split(",")
    assert row[7] == "" and row[8] != ""


# ----------------------------------------------------------------------- analysis


def test_the_centreline_of_an_analysis_follows_the_simulated_circuit(tmp_path):
    from odoscope.host.analysis import analyze
    from odoscope.host.image import write_image
    from odoscope.host.reader import read_image
    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run

    run = simulate_run("paper-test-circuit", laps=2, seed=4, slip="paper")
    records = golden.run(run.header, run.counts, run.imu)
    write_image(tmp_path / "run.img", run.header, records)
    result = analyze(read_image(tmp_path / "run.img"), run.truth, plots=False)
    rep = analysis_centreline(result, run.truth)
    assert rep.source == "robust"
    c = rep.centreline
    assert np.array_equal(c.distance_m, result.robust.distance_m)
    assert rep.errors is not None and rep.closure is not None
    assert list(rep.closure.lap) == [0, 1]
    # the truth's positions at the sample times, from the pipeline itself
    true = run.pipeline.position(np.interp(result.distance.time_s, run.truth.time_s,
                                           run.truth.distance_m))
    assert np.allclose(rep.errors.truth_m, true, atol=1e-4)
    files = rep.write(tmp_path)
    assert sorted(p.name for p in files) == ["centreline.csv", "centreline.json",
                                             "centreline.png"]
    d = rep.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["distance"] == "robust" and d["samples"] == c.n_samples
    assert analysis_centreline(result, None).errors is None
    own = analysis_centreline(result, run.truth, distance_m=result.distance.truth_m,
                              distance_source="true")
    assert own.source == "true"
    assert own.errors.stats["3d"]["max_m"] < rep.errors.stats["3d"]["max_m"]


@pytest.mark.parametrize("rows", [1, 2, 7])
@pytest.mark.parametrize("rule", ["euler", "arc"])
def test_steps_in_blocks_are_the_steps_of_the_whole_run(monkeypatch, rows, rule):
    """Positions, tangents and the arc count integrated in blocks of rows (yaw jumps
    past the euler rule's limit, invalid samples, reverse travel) equal one block's."""
    from odoscope.host import centreline as centreline_module

    rng = np.random.default_rng(rows)
    m = 60
    d = np.cumsum(rng.uniform(-0.002, 0.01, m))
    yaw = np.cumsum(rng.normal(0.0, 5.0, m))
    yaw[[10, 33]] += 150.0  # past the vertical: arc steps
    pitch = np.clip(np.cumsum(rng.normal(0.0, 3.0, m)), -89.0, 89.0)
    valid = rng.random(m) > 0.1
    kw = {"anchors": [(float(d[20]), 1.0, 2.0, 0.5)], "origin_m": (3.0, -1.0, 0.25),
          "start_distance_m": -0.01, "rule": rule}
    monkeypatch.setattr(centreline_module, "STEP_ROWS", 1 << 40)
    whole = centreline(d, yaw, pitch, valid, **kw)
    assert rule == "arc" or 0 < whole.arc_steps < m
    monkeypatch.setattr(centreline_module, "STEP_ROWS", rows)
    part = centreline(d, yaw, pitch, valid, **kw)
    for name in ("x_m", "y_m", "z_m", "tangent", "anchor_corrections_m", "yaw_deg"):
        assert np.array_equal(getattr(part, name), getattr(whole, name)), name
    assert part.arc_steps == whole.arc_steps


def test_report_writes_the_samples_as_npz_on_request(tmp_path):
    from odoscope.host.centreline import CentrelineReport

    s = np.linspace(0.0, 3.0, 31)
    valid = np.ones_like(s, bool)
    valid[4] = False
    c = centreline(s, np.degrees(s / 2), np.full_like(s, -5.0), valid)
    pos = c.position_m + 0.01
    pos[7, 0] = math.nan
    e = centreline_errors(c, truth_of(s, pos), np.arange(len(s), dtype=float))
    rep = CentrelineReport(centreline=c, source="robust", errors=e, closure=None)
    files = rep.write(tmp_path / "n", plot=False, table="npz")
    assert [p.name for p in files] == ["centreline.npz", "centreline.json"]
    data = np.load(files[0])
    text = rep.write(tmp_path / "t", plot=False)
    doc = json.loads(text[1].read_text())
    assert data.files == list(doc["samples"])
    for name in data.files:
        want = np.array([np.nan if v is None else v for v in doc["samples"][name]])
        assert np.array_equal(data[name].astype(np.float64), want.astype(np.float64),
                              equal_nan=True), name
    assert data["interpolated"].dtype == bool and data["x_m"].dtype == np.float64
    short = json.loads(files[1].read_text())
    assert short["samples"] is None
    assert short["summary"] == doc["summary"] and short["errors"] == doc["errors"]
    with pytest.raises(ValueError) as err:
        rep.write(tmp_path / "x", table="parquet")
    assert str(err.value) == "table must be 'csv' or 'npz', not 'parquet'"
