"""host/features.py: the feature list on synthetic per-wheel signals and one simulated run.

The synthetic signals are built here from the curvature model (docs/paper-models.md),
quantised as the encoders count, with a creep that differs per wheel and timestamps on
the simulator's 1 ms steps; the expected rows (wheel, clock position, position, length)
are worked out from how each signal was built, not by the detector.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from odoscope.host.features import (
    FEATURE_COLUMNS,
    FeatureParams,
    Features,
    clock_deg,
    clock_text,
    detect_features,
    find_features,
)

BENCH = Path(__file__).resolve().parent.parent / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

R = 0.1365  # odometer radius (m)
CPM = 80000.0
SD = 0.01


def signals(path_m: np.ndarray, n: int, *, speed_mps: float = 0.5, seed: int = 0,
            k: float = 0.0, phi_deg: float = 0.0, gaps: dict[int, float] | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(displacements (M, N), times (M,), angles (N,)) of a tool whose wheels roll
    ``path_m`` (M, N): the metres each wheel's contact point rolled in each sample
    (before creep and quantisation). ``gaps``: sample -> metres the tool moved with no
    wheel on the wall during that sample (the time goes on, no wheel counts)."""
    rng = np.random.default_rng(seed)
    m = len(path_m)
    angles = 360.0 * np.arange(n) / n
    creep = 0.018 * (1 + 0.2 * rng.uniform(-1, 1, n))
    rolled = np.cumsum(path_m * (1 - creep)[None, :], axis=0)
    counts = np.floor(rolled * CPM + rng.uniform(0, 1, n)[None, :])
    disp = np.diff(counts, axis=0, prepend=0.0) / CPM
    travel = np.full(m, SD)
    for j, extra in (gaps or {}).items():
        travel[j] += extra
    t = np.round(np.cumsum(travel / speed_mps), 3)  # 1 ms steps
    return disp, t, angles


def straight(m: int = 300, n: int = 3) -> np.ndarray:
    return np.full((m, n), SD)


def run(disp: np.ndarray, t: np.ndarray, angles: np.ndarray, **kw) -> Features:
    kw.setdefault("roll_deg", np.full(len(t), 30.0))
    return find_features(disp, t, angles, odometer_radius_m=R, counts_per_m=CPM, **kw)


# ----------------------------------------------------------------------- helpers


def test_clock_positions():
    assert clock_deg(90.0) == 0.0  # the top
    assert clock_deg(0.0) == 270.0  # the left side looking downstream: 9:00
    assert clock_deg(180.0) == 90.0
    assert clock_deg(270.0) == 180.0
    assert [clock_text(c) for c in (0.0, 90.0, 180.0, 270.0, 45.0, 359.9, 15.3)] == \
        ["12:00", "3:00", "6:00", "9:00", "1:30", "12:00", "12:31"]
    assert clock_text(None) is None and clock_text(float("nan")) is None


# ----------------------------------------------------------------------- no feature


@pytest.mark.parametrize("n", [3, 8])
def test_clean_straight_with_noise_has_no_feature(n):
    f = run(*signals(straight(600, n), n, seed=n))
    assert len(f) == 0 and f.contact_losses == 0 and f.samples == 600


def test_clean_bend_has_no_feature():
    """A 1.5 D elbow's curvature (K r = 0.36) on every wheel is the model, not a feature."""
    n, k, phi = 8, 2.6246, math.radians(70.0)
    theta = np.radians(360.0 * np.arange(n) / n)
    path = np.tile(SD * (1 - k * R * np.cos(theta - phi)), (400, 1))
    f = run(*signals(path, n, seed=4))
    assert len(f) == 0 and f.contact_losses == 0


def test_smooth_slow_down_is_not_a_gap():
    disp, t, angles = signals(straight(400), 3)
    dt = np.diff(t, prepend=0.0)
    dt[150:250] *= np.linspace(1.0, 2.5, 100)  # the tool slows to 40 % over a metre
    assert len(run(disp, np.cumsum(dt), angles)) == 0


# ----------------------------------------------------------------------- one wheel


def test_one_wheel_loses_3_cm_is_a_branch_at_its_clock_position():
    path = straight(300)
    path[120:124, 1] *= 0.25  # wheel 1 (120 deg) keeps a quarter: 4 x 7.5 mm = 3 cm lost
    disp, t, angles = signals(path, 3, seed=1)
    dist = np.arange(1, 301) * SD
    f = run(disp, t, angles, distance_m=dist, sample_index=np.arange(300) + 1000)
    assert f.counts() == {"flange": 0, "branch": 1, "valve": 0}
    b = f.rows[0]
    assert (b.kind, b.wheels, b.first, b.last) == ("branch", (1,), 120, 123)
    assert (b.first_sample, b.last_sample) == (1120, 1123)
    assert b.position_m == pytest.approx(1.20) and b.length_m == pytest.approx(0.04)
    # wheel at 120 deg in the tool, roll 30 deg: 150 deg from the left side = 2:00
    assert b.clock_deg == pytest.approx(60.0) and b.clock == "2:00"
    assert b.lost_m == pytest.approx(0.03 * (1 - 0.018), rel=0.05)
    assert b.confidence == pytest.approx(1.0, abs=0.05)


def test_clock_follows_the_roll_and_needs_valid_imu():
    path = straight(200)
    path[80:83, 0] *= 0.3
    disp, t, angles = signals(path, 3, seed=2)
    f = run(disp, t, angles, roll_deg=np.full(200, 180.0))
    assert f.rows[0].clock == "3:00"  # wheel 0 at the right side
    valid = np.ones(200, bool)
    valid[70:90] = False
    f = run(disp, t, angles, roll_deg=np.full(200, 180.0), roll_valid=valid)
    assert f.rows[0].clock_deg is None and f.rows[0].kind == "branch"


def test_lifted_wheel_is_a_contact_loss_not_a_branch():
    path = straight(200)
    path[50:54, 2] = 0.0  # no contact at all: a bounce
    f = run(*signals(path, 3, seed=3))
    assert len(f) == 0 and f.contact_losses == 1 and f.contact_ranges == ((50, 53),)


def test_wheels_on_opposite_sides_are_not_a_branch():
    path = straight(200)
    path[60:63, 0] *= 0.3
    path[60:63, 1] *= 0.3  # 120 deg apart: wider than any opening
    f = run(*signals(path, 3, seed=5))
    assert len(f) == 0 and f.contact_losses == 1


def test_two_neighbour_wheels_of_eight_are_one_branch_between_them():
    path = straight(300, 8)
    path[100:103, 2] *= 0.3  # 90 deg
    path[100:103, 3] *= 0.3  # 135 deg
    f = run(*signals(path, 8, seed=6), roll_deg=np.zeros(300))
    assert len(f) == 1 and f.rows[0].wheels == (2, 3)
    # equal losses: the mean of 90 and 135 deg, 112.5 deg from the left side = 0:45
    assert f.rows[0].clock_deg == pytest.approx(22.5, abs=1.0)


def test_bounce_lifting_the_far_side_of_eight_is_not_a_branch():
    path = straight(300, 8)
    path[100:104, [3, 4, 5, 6, 7]] = 0.0
    f = run(*signals(path, 8, seed=7))
    assert len(f) == 0 and f.contact_losses == 1


def test_branch_near_a_bend_is_dropped():
    path = straight(300)
    path[150:153, 1] *= 0.3
    disp, t, angles = signals(path, 3, seed=8)
    dist = np.arange(1, 301) * SD
    f = run(disp, t, angles, distance_m=dist, bend_ranges=[(160, 190)])
    assert len(f) == 0 and f.excluded_in_bends == 1  # 7 samples (7 cm) before the bend
    far = FeatureParams(bend_margin_m=0.05)
    f = run(disp, t, angles, distance_m=dist, bend_ranges=[(160, 190)], params=far)
    assert len(f) == 1 and f.excluded_in_bends == 0


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.integers(1, 4),
                          st.floats(0.15, 0.7)), min_size=1, max_size=6),
       st.integers(0, 2**16))
def test_every_partial_one_wheel_loss_is_found_and_nothing_else(events, seed):
    """One-wheel partial losses dropped at random places on a noisy straight: each is
    one branch row on its wheel and samples, no other row."""
    m = 40 + 40 * len(events)
    path = straight(m)
    spots = []
    for e, (wheel, length, keep) in enumerate(events):
        a = 30 + 40 * e
        path[a:a + length, wheel] *= keep
        spots.append((wheel, a, a + length - 1))
    f = run(*signals(path, 3, seed=seed))
    assert [(r.wheels, r.first, r.last) for r in f.rows] == \
        [((w,), a, b) for w, a, b in spots]


def test_recurrence_over_laps():
    """Three laps of 200 samples, the second read 10 % long by the odometry: a branch at
    the same place and side on laps 0 and 1 recurs twice, a one-lap skid once, and an
    event 2 cm from the branch's place on lap 2 but on the other side of the pipe (wheel
    0, 120 deg away) does not count with them unless the clock tolerance allows it."""
    m = 600
    path = straight(m)
    for lap in range(2):
        path[lap * 200 + 150:lap * 200 + 153, 1] *= 0.3
    path[158:160, 1] *= 0.3  # lap 0 again, 8 cm on: still the same laps
    path[320:323, 2] *= 0.3  # lap 1 only
    path[552:555, 0] *= 0.3
    disp, t, angles = signals(path, 3, seed=12)
    scale = np.where(np.arange(m) // 200 == 1, 1.10, 1.0)
    dist = np.cumsum(SD * scale)
    lap = np.arange(m) // 200
    f = run(disp, t, angles, distance_m=dist, lap=lap, roll_deg=np.zeros(m))
    assert [(r.first, r.wheels, r.recurrence) for r in f.rows] == \
        [(150, (1,), 2), (158, (1,), 2), (320, (2,), 1), (350, (1,), 2),
         (552, (0,), 1)]
    wide = FeatureParams(recurrence_clock_deg=180.0)
    g = run(disp, t, angles, distance_m=dist, lap=lap, roll_deg=np.zeros(m), params=wide)
    assert [r.recurrence for r in g.rows] == [3, 3, 1, 3, 3]
    one = run(disp[:200], t[:200], angles, lap=np.zeros(200, int))
    assert [r.recurrence for r in one.rows] == [None, None]


# ----------------------------------------------------------------------- all wheels


def test_all_wheels_off_together_is_a_gap_valve_or_flange():
    disp, t, angles = signals(straight(300), 3, seed=9, gaps={100: 0.04, 200: 0.01})
    f = run(disp, t, angles, distance_m=np.arange(1, 301) * SD)
    assert [(r.kind, r.first, r.wheels, r.clock_deg) for r in f.rows] == \
        [("valve", 100, (0, 1, 2), None), ("flange", 200, (0, 1, 2), None)]
    # the missing travel within the 1 ms time step (0.5 mm) and the encoder quantisation
    assert f.rows[0].length_m == pytest.approx(0.04, abs=1.5e-3)
    assert f.rows[1].length_m == pytest.approx(0.01, abs=1.5e-3)
    assert f.rows[0].position_m == pytest.approx(1.00)


def test_all_wheels_in_sequence_is_not_a_gap():
    """Each wheel low in turn (the pattern a joint cannot make: every wheel sits at one
    axial station and meets a girth joint at the same time) is slip, not a feature."""
    path = straight(200)
    for i in range(3):
        path[100 + 2 * i:102 + 2 * i, i] = 0.0
    f = run(*signals(path, 3, seed=10))
    assert len(f) == 0 and f.contact_losses == 1


def test_gap_in_a_bend_is_kept_and_flagged():
    disp, t, angles = signals(straight(300), 3, seed=11, gaps={100: 0.04})
    plain = run(disp, t, angles).rows[0]
    flagged = run(disp, t, angles, bend_ranges=[(95, 110)]).rows[0]
    assert not plain.in_bend and flagged.in_bend
    assert flagged.confidence == pytest.approx(plain.confidence / 2)


# ----------------------------------------------------------------------- outputs


def test_csv_and_json(tmp_path):
    path = straight(300)
    path[120:124, 1] *= 0.25
    disp, t, angles = signals(path, 3, seed=1, gaps={200: 0.04})
    f = run(disp, t, angles, distance_m=np.arange(1, 301) * SD)
    lines = f.write_csv(tmp_path / "features.csv").read_text().splitlines()
    assert lines[0] == ("number,kind,position_m,length_m,clock,clock_deg,wheels,confidence,"
                        "lost_m,in_bend,recurrence,first,last,first_sample,last_sample")
    assert tuple(lines[0].split(",")) == FEATURE_COLUMNS
    b = lines[1].split(",")
    assert b[:3] == ["1", "branch", "1.2"] and b[4:7] == ["2:00", "60", "B"]
    assert b[9:] == ["0", "", "120", "123", "120", "123"]
    v = lines[2].split(",")
    assert v[1] == "valve" and v[4:7] == ["", "", "A B C"]
    d = json.loads(f.write_json(tmp_path / "features.json").read_text())
    assert d == json.loads(json.dumps(f.to_dict()))
    assert d["count"] == 2 and d["per_kind"] == {"flange": 0, "branch": 1, "valve": 1}
    assert d["features"][0]["wheels"] == [1] and d["features"][1]["clock"] is None
    assert d["params"]["deficit_ratio"] == 0.25


# ----------------------------------------------------------------------- bad input


@pytest.mark.parametrize("kw, msg", [
    ({"deficit_ratio": 0}, "FeatureParams.deficit_ratio must be in (0, 1), not 0"),
    ({"deficit_ratio": float("nan")},
     "FeatureParams.deficit_ratio must be a finite number, not nan"),
    ({"lifted_ratio": 0.8}, "FeatureParams.lifted_ratio must be in [0, 0.75), not 0.8"),
    ({"max_opening_deg": 180}, "FeatureParams.max_opening_deg must be in [0, 180), not 180"),
    ({"gap_speed_ratio": 1.0}, "FeatureParams.gap_speed_ratio must be in (0, 1), not 1.0"),
    ({"min_gap_m": 0.0}, "FeatureParams.min_gap_m must be in (0, inf], not 0.0"),
    ({"valve_min_m": 0.001}, "FeatureParams.valve_min_m must be in [0.005, inf], not 0.001"),
    ({"window": 4}, "FeatureParams.window must be odd, not 4"),
    ({"window": 1}, "FeatureParams.window must be an integer >= 3, not 1"),
    ({"merge_samples": -1}, "FeatureParams.merge_samples must be an integer >= 0, not -1"),
    ({"tolerance_counts": True},
     "FeatureParams.tolerance_counts must be a finite number, not True"),
])
def test_bad_params(kw, msg):
    with pytest.raises(ValueError) as e:
        FeatureParams(**kw)
    assert str(e.value) == msg


def test_bad_inputs():
    disp, t, angles = signals(straight(20), 3)
    with pytest.raises(ValueError, match=r"^displacement_m must have shape \(M, N\) with "
                                         r"N >= 3, got shape \(20, 2\)$"):
        run(disp[:, :2], t, angles[:2])
    with pytest.raises(ValueError, match=r"^time_s must hold 20 finite times, got shape "
                                         r"\(19,\)$"):
        run(disp, t[:-1], angles)
    with pytest.raises(ValueError, match=r"^ds_m, k and phi_rad must be given together$"):
        run(disp, t, angles, ds_m=np.full(20, SD))
    with pytest.raises(ValueError, match=r"^distance_m must have shape \(20,\), got \(3,\)$"):
        run(disp, t, angles, distance_m=np.zeros(3))


def test_detect_features_needs_the_robust_distance():
    class NoRobust:
        robust = None

    with pytest.raises(ValueError) as e:
        detect_features(NoRobust())  # type: ignore[arg-type]
    assert str(e.value) == ("the feature list needs the robust distance (at least 3 "
                            "enabled odometers and one sample)")


# ----------------------------------------------------------------------- a simulated run


@pytest.fixture(scope="module")
def paper_lap():
    import feature_accuracy
    from accuracy import RunSpec

    spec = RunSpec("paper-test-circuit", 1, 8, "paper", 2)
    pipeline, sim, result = feature_accuracy.analysed(spec)
    return spec, pipeline, sim, result, detect_features(result)


def test_simulated_lap_valves_and_branches(paper_lap):
    """On one lap with the paper slip and 8 odometers: every valve's gate slot (every
    wheel off the wall at once) is a valve row at the valve; every branch row lies at a
    branch some wheel crossed, on the truth's distance."""
    from odoscope.sim.slip import CAUSES

    _, _, sim, result, f = paper_lap
    tm = result.distance.truth_m
    valves = [x for x in sim.truth.features if x.kind == "valve"]
    rows = f.of_kind("valve")
    assert len(rows) == len(valves) == 2
    for r, v in zip(rows, valves, strict=True):
        assert v.start_m <= tm[r.last] and tm[r.first - 1] <= v.end_m
        assert r.length_m == pytest.approx(0.04, abs=0.005)  # the preset's 40 mm slot
    crossed = sim.events.start_m[sim.events.cause == CAUSES.index("branch")]
    assert len(f.of_kind("branch")) >= 1
    for r in f.of_kind("branch"):
        assert np.any((crossed >= tm[r.first - 1] - 0.05) & (crossed <= tm[r.last] + 0.05))
    assert f.of_kind("flange") == []
    # positions on the robust distance by default, or on the caller's
    assert f.rows[0].position_m == pytest.approx(result.robust.distance_m[f.rows[0].first - 1])
    g = detect_features(result, result.distance.cnts_m)
    assert g.rows[0].position_m == pytest.approx(result.distance.cnts_m[g.rows[0].first - 1])


def test_bench_measures_the_lap(paper_lap):
    import feature_accuracy

    spec, pipeline, sim, result, f = paper_lap
    m = feature_accuracy.measure_run(result, f, sim.truth, pipeline=pipeline,
                                     events=sim.events, spec=spec)
    truth = {k: sum(1 for x in sim.truth.features if x.kind == k)
             for k in feature_accuracy.KINDS}
    assert m.truth == truth
    assert m.found["valve"] == 2 and m.found["weld"] == 0 and m.found["flange"] == 0
    assert m.detections == {"flange": 0, "branch": len(f.of_kind("branch")), "valve": 2,
                            "weld": 0}
    assert m.crossed_found == m.found["branch"] <= m.crossed
    assert len(m.clock_err_deg) == m.found["branch"]
    assert all(abs(e) <= 45.0 for e in m.clock_err_deg)  # within a 6 in opening's half-angle
    row = feature_accuracy.summarise("lap", [m])
    text = feature_accuracy.section([row])
    assert "`.venv/bin/python bench/feature_accuracy.py`" in text
    assert "| lap (1 runs) |" in text and "2 / 2 (100 %)" in text
    # a looser tolerance never finds fewer
    loose = feature_accuracy.measure_run(result, f, sim.truth, pipeline=pipeline,
                                         events=sim.events, tolerance_m=0.5)
    assert all(loose.found[k] >= m.found[k] for k in feature_accuracy.KINDS)


def test_true_clock_on_a_horizontal_line_is_the_azimuth():
    import feature_accuracy

    from odoscope.sim.pipeline import load_pipeline

    pipe = load_pipeline("paper-test-circuit")
    for az in (0.0, 90.0, 180.0, 270.0):
        assert feature_accuracy.true_clock_deg(pipe, 1.0, az) == pytest.approx(clock_deg(az))


def test_true_clock_on_a_twisted_line_agrees_with_the_simulated_imu_roll():
    """After an out-of-plane bend and a bend in the tilted plane the pipeline frame is no
    longer level. A wheel at tool angle 0 with the tool rolled to the side at azimuth
    ``az`` sits on that side; the detector turns the simulator's IMU roll of that tool
    into the clock position, which must be the bench's true clock position."""
    import feature_accuracy

    from odoscope.sim.pig import _euler_deg
    from odoscope.sim.pipeline import Pipeline, Section

    pipe = Pipeline("twisted", (Section("straight", length_m=1.0),
                                Section("elbow", angle_deg=30.0, radius_m=1.0,
                                        direction_deg=90.0),
                                Section("elbow", angle_deg=60.0, radius_m=1.0,
                                        direction_deg=0.0),
                                Section("straight", length_m=2.0)))
    s = pipe.length_m - 1.0
    _, t, e1, e2 = pipe.frame(np.array([s]))
    assert abs(float(e1[0, 2])) > 0.1  # the frame has twisted away from level
    for az in (0.0, 45.0, 90.0, 200.0, 270.0):
        roll, _, _ = _euler_deg(t, e1, e2, np.radians([az]))
        assert feature_accuracy.true_clock_deg(pipe, s, az) == \
            pytest.approx(clock_deg(float(roll[0])), abs=1e-6)


def test_bench_matching_by_hand():
    """measure_run on a hand-made list: 1 cm samples on a 10 m truth, two laps."""
    from types import SimpleNamespace as Ns

    import feature_accuracy

    from odoscope.host.features import DetectedFeature
    from odoscope.host.truth import Feature

    tm = np.arange(1, 1001) * 0.01  # record j ends at (j + 1) cm
    result = Ns(distance=Ns(truth_m=tm), lap=np.arange(1000) // 500)
    truth = Ns(features=[Feature("branch", 1.00, 1.10), Feature("branch", 6.00, 6.10, lap=1),
                         Feature("valve", 3.00, 3.33), Feature("weld", 8.00, 8.00, lap=1)],
               meta={"lap_length_m": 5.0}, total_distance_m=10.0)

    def row(kind, first, last, rec, clock=None):
        return DetectedFeature(0, kind, 0.0, 0.0, clock, (0,), 1.0, 0.0, False, first, last,
                               first, last, rec)

    rows = (row("branch", 108, 110, 2, 60.0),  # 1.08-1.11 m: on branch 0
            row("branch", 120, 121, 1, 60.0),  # 1.20-1.22 m: within 0.15 m of it too
            row("branch", 400, 402, 2, 0.0),   # 4.00 m: nothing there
            row("valve", 800, 800, 1),         # 8.00-8.01 m: on the weld
            row("valve", 316, 316, 1))         # the valve's middle
    feats = Features(rows=rows, contact_losses=1, excluded_in_bends=0, samples=1000,
                     contact_ranges=((799, 801),))
    m = feature_accuracy.measure_run(result, feats, truth)
    assert m.truth == {"flange": 0, "branch": 2, "valve": 1, "weld": 1}
    assert m.found == {"flange": 0, "branch": 1, "valve": 1, "weld": 0}
    assert m.detections == {"flange": 0, "branch": 3, "valve": 2, "weld": 0}
    assert m.false == {"flange": 0, "branch": 1, "valve": 1, "weld": 0}
    assert m.false_on == {"flange": {}, "branch": {"none": 1}, "valve": {"weld": 1},
                          "weld": {}}
    assert m.found_recurring == {"flange": 0, "branch": 1, "valve": 0, "weld": 0}
    assert m.false_recurring == {"flange": 0, "branch": 1, "valve": 0, "weld": 0}
    assert (m.joints, m.joint_contact, m.background_contacts) == (1, 1, 0)
    # the branch's true clock position without a pipeline: azimuth 0 (left) is 9:00
    assert m.clock_err_deg == [pytest.approx(60.0 - 270.0 + 360.0)]
    narrow = feature_accuracy.measure_run(result, feats, truth, tolerance_m=0.0)
    assert narrow.found["branch"] == 1 and narrow.false["branch"] == 2
    with pytest.raises(ValueError, match=r"^tolerance_m must not be negative, not -1$"):
        feature_accuracy.measure_run(result, feats, truth, tolerance_m=-1)


@pytest.mark.parametrize("rows", [7, 1000])
def test_blocks_of_rows_give_the_list_of_the_whole_array(paper_lap, monkeypatch, rows):
    """The list read in blocks (runs of step 1 across block edges, the blocks' overlap)
    is the list of one block holding every row."""
    from odoscope.host import features as features_module

    result, f = paper_lap[3], paper_lap[4]
    assert f.contact_losses > 10  # runs enough to cross block edges
    monkeypatch.setattr(features_module, "ROWS", rows)
    assert detect_features(result).to_dict() == f.to_dict()
    monkeypatch.setattr(features_module, "ROWS", 1 << 40)
    used = np.flatnonzero(result.robust.used)
    whole = find_features(
        result.distance.displacement_m[:, used], result.distance.time_s,
        np.asarray(result.header.angle_deg)[used],
        odometer_radius_m=result.header.odometer_radius_m,
        counts_per_m=result.distance.counts_per_m[used], distance_m=result.robust.distance_m,
        ds_m=result.robust.ds_m, k=result.robust.k, phi_rad=result.robust.phi,
        roll_deg=np.asarray(result.records["imu_roll"], np.float64),
        roll_valid=~result.distance.imu_stale,
        bend_ranges=[(b.first, b.last) for b in result.bends],
        sample_index=result.distance.sample_index, wheel_ids=used.tolist(), lap=result.lap)
    assert whole.to_dict() == f.to_dict()
    assert whole.contact_ranges == f.contact_ranges


def test_bend_zone_by_bisection_is_every_bend_against_every_sample():
    from odoscope.host.features import _bend_zone

    def brute(ranges, before, pos, margin):
        m = len(pos)
        zone = np.zeros(m, bool)
        for a, b in ranges:
            lo = (before[a] if 0 <= a < m else -np.inf) - margin
            hi = (pos[b] if 0 <= b < m else np.inf) + margin
            zone |= (pos >= lo) & (before <= hi)
        return zone

    rng = np.random.default_rng(4)
    for trial in range(40):
        m = int(rng.integers(1, 300))
        step = np.round(rng.exponential(0.01, m), 3)  # repeats (zero steps) included
        if trial % 4 == 3:
            step[rng.integers(0, m)] = -0.05  # backwards: the brute force path
        pos = np.cumsum(step)
        before = np.concatenate([[0.0], pos[:-1]])
        ranges = [tuple(sorted(rng.integers(-2, m + 2, 2).tolist())) for _ in range(5)]
        for margin in (0.0, 0.02):
            assert np.array_equal(_bend_zone(ranges, before, pos, margin),
                                  brute(ranges, before, pos, margin)), (trial, margin)


@pytest.mark.parametrize("rows", [2, 3, 7])
def test_blocks_of_rows_on_synthetic_events(monkeypatch, rows):
    """Branches whose runs bridge gaps across block edges, valves and flanges, on
    displacements quantised to counts (the leading wheel's step varies): the list read
    in small blocks is the list of one block."""
    from odoscope.host import features as features_module

    path = straight(400)
    for a, b in ((20, 23), (25, 27), (61, 62), (65, 68), (140, 141)):
        path[a:b, 1] *= 0.25
    path[300:306, 2] *= 0.1
    disp, t, angles = signals(path, 3, seed=3, gaps={100: 0.05, 200: 0.02, 250: 0.012})
    params = FeatureParams(merge_samples=3)
    monkeypatch.setattr(features_module, "ROWS", 1 << 40)
    whole = run(disp, t, angles, params=params)
    assert len(whole.of_kind("branch")) >= 3 and len(whole.of_kind("valve")) >= 1
    monkeypatch.setattr(features_module, "ROWS", rows)
    assert run(disp, t, angles, params=params).to_dict() == whole.to_dict()
