"""bench/accuracy.py: the accuracy harness on one short run, and its summaries by hand.

The run's figures are checked against the simulator's own records and truth (CntS from
the golden model's last ``position``, elbows from the pipeline), and the harness'
per-pair errors against the analysis' bend list, taken apart here independently; the
summaries and the elbow classes against values worked out by hand.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import accuracy  # noqa: E402
from accuracy import RunMetrics, RunSpec  # noqa: E402

from odoscope.host.analysis import analyze  # noqa: E402
from odoscope.host.distance import unique_records  # noqa: E402
from odoscope.host.fused_bends import gravity_referenced_elbows  # noqa: E402
from odoscope.host.image import write_image  # noqa: E402
from odoscope.host.reader import read_image  # noqa: E402
from odoscope.host.robust_distance import robust_distance  # noqa: E402
from odoscope.sim import golden  # noqa: E402
from odoscope.sim.pig import simulate_run  # noqa: E402
from odoscope.sim.pipeline import Pipeline, Section, load_pipeline  # noqa: E402

SPEC = RunSpec(laps=1, odometers=3, slip="paper", seed=3)


@pytest.fixture(scope="module")
def one_run() -> tuple[RunMetrics, object, object]:
    """The harness' metrics of one lap, and the same run simulated and analysed here."""
    metrics = accuracy.run_one(SPEC)
    run = simulate_run(SPEC.circuit, laps=SPEC.laps, n_odometers=SPEC.odometers,
                       slip=SPEC.slip, seed=SPEC.seed, sampling_mm=SPEC.sampling_mm)
    records = golden.run(run.header, run.counts, run.imu)
    return metrics, run, records


def test_run_distance_is_cnts_of_the_records(one_run):
    metrics, run, records = one_run
    cnts = int(records["position"][-1]) * run.header.sampling_distance_m
    true = float(run.truth.distance_m[-1] - run.truth.distance_m[0])
    assert metrics.truth_m == pytest.approx(true, rel=1e-12)
    assert metrics.cnts_error_pct == pytest.approx(100 * (cnts - true) / true, rel=1e-9)
    long_m = records["long"].reshape(len(records), -1)[-1] / np.asarray(
        run.header.counts_per_m)
    assert metrics.best_cntl_error_pct == pytest.approx(
        100 * (long_m.max() - true) / true, rel=1e-9)
    robust = robust_distance(run.header, unique_records(records)[0])
    assert metrics.robust_error_pct == pytest.approx(
        100 * (robust.total_m - true) / true, rel=1e-9)


def test_run_chainage_creep_and_centreline(one_run, tmp_path):
    """The chainage figures are report.json's, and the bend list's chainage columns are
    the chainage at the bends' records (what ``analyze`` reports)."""
    metrics, run, records = one_run
    write_image(tmp_path / "r.img", run.header, records)
    result = analyze(read_image(tmp_path / "r.img"), run.truth, None, plots=False)
    summary = result.summary()
    assert metrics.chainage_source == summary["chainage"]["source"] == "creep-corrected"
    assert metrics.chainage_error_pct == pytest.approx(summary["chainage"]["error_pct"],
                                                       rel=1e-12)
    # the creep-corrected distance differs from the bend-corrected one by the scale
    assert metrics.chainage_error_pct != pytest.approx(metrics.robust_error_pct, abs=1e-3)
    creep = summary["creep_scale"]
    assert not metrics.creep_flagged and creep["flag"] is None
    assert metrics.creep_scale == creep["global_scale"]
    assert metrics.creep_uncertainty == creep["uncertainty"]
    errors = summary["centreline"]["errors"]["stats"]
    assert summary["centreline"]["distance"] == "creep-corrected"
    assert metrics.centreline_3d_max_m == pytest.approx(errors["3d"]["max_m"], rel=1e-12)
    assert metrics.centreline_3d_end_m == pytest.approx(errors["3d"]["end_m"], rel=1e-12)
    assert math.isnan(metrics.centreline_closure_max_m)  # one lap: no closure
    # the chainage columns: the chainage before the first record and at the last
    chain = result.chainage_m
    elbows = [f for f in gravity_referenced_elbows(run.truth) if f.kind == "elbow"]
    for k, (i, j) in enumerate(result.match.pairs):
        b = result.bends[i]
        assert b.first > 0
        assert metrics.chainage_start_err_m[k] == chain[b.first - 1] - elbows[j].start_m
        assert metrics.chainage_end_err_m[k] == chain[b.last] - elbows[j].end_m


def test_run_elbows_and_pairs(one_run, tmp_path):
    metrics, run, records = one_run
    pipe = load_pipeline(SPEC.circuit)
    assert metrics.elbows == len(pipe.elbows) == 8
    assert metrics.elbow_angle_deg.tolist() == [s.angle_deg for _, s, _, _ in pipe.elbows]
    assert not metrics.elbow_field.any() and not metrics.elbow_opposite.any()
    # the analysis of the same records, taken apart here
    write_image(tmp_path / "r.img", run.header, records)
    result = analyze(read_image(tmp_path / "r.img"), run.truth, None, plots=False)
    elbows = [f for f in gravity_referenced_elbows(run.truth) if f.kind == "elbow"]
    # level circuit: the gravity-referenced directions are the pipeline frame's
    np.testing.assert_allclose([e.direction_deg % 360.0 for e in elbows],
                               [f.direction_deg % 360.0 for f in run.truth.features
                                if f.kind == "elbow"], atol=1e-6)
    used_b: set[int] = set()
    angle, imu, radius, chain_s, chain_e, edge_s, edge_e, direction = ([] for _ in range(8))
    found = np.zeros(len(elbows), bool)
    for i, j in result.match.pairs:
        b, e = result.bends[i], elbows[j]
        used_b.add(i)
        found[j] = True
        angle.append(b.angle_deg - e.angle_deg)
        imu.append(b.imu_turn_deg - e.angle_deg)
        radius.append(b.radius_m - e.radius_m)
        chain_s.append(b.start_m - e.start_m)
        chain_e.append(b.end_m - e.end_m)
        edge_s.append(b.true_start_m - e.start_m)
        edge_e.append(b.true_end_m - e.end_m)
        direction.append((b.direction_deg - e.direction_deg + 180) % 360 - 180)
    assert metrics.hits == len(result.match.pairs) > 0
    assert metrics.false_alarms == len(result.bends) - len(used_b)
    np.testing.assert_array_equal(metrics.angle_err_deg, angle)
    np.testing.assert_array_equal(metrics.radius_err_m, radius)
    np.testing.assert_array_equal(metrics.chainage_start_err_m, chain_s)
    np.testing.assert_array_equal(metrics.chainage_end_err_m, chain_e)
    np.testing.assert_array_equal(metrics.imu_angle_err_deg, imu)
    np.testing.assert_allclose(metrics.start_err_m, edge_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(metrics.end_err_m, edge_e, rtol=0, atol=1e-12)
    np.testing.assert_allclose(metrics.direction_err_deg, direction, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(metrics.elbow_found, found)
    assert len(metrics.direction_err_deg) == len(metrics.start_err_m) == metrics.hits
    # the baseline: the median detector on the same analysis
    base = accuracy.median_result(result, run.truth)
    assert base.bend_detector == "median" and result.bend_detector == "fused"
    assert metrics.baseline is not None and metrics.baseline.baseline is None
    assert metrics.baseline.hits == base.match.hits
    np.testing.assert_array_equal(metrics.baseline.angle_err_deg,
                                  [base.bends[i].angle_deg - base.match.elbows[j].angle_deg
                                   for i, j in base.match.pairs])
    assert [b.start_m for b in base.bends] != [b.start_m for b in result.bends]
    assert np.all(np.abs(metrics.direction_err_deg[np.isfinite(
        metrics.direction_err_deg)]) <= 180)


def _metrics(cnts: float, cntl: float, angle, direction, found, field=None, opposite=None,
             false_alarms: int = 0, source: str = "creep-corrected",
             flagged: bool = False) -> RunMetrics:
    found = np.asarray(found, bool)
    n = len(found)
    a = np.asarray(angle, float)
    return RunMetrics(
        spec=RunSpec(), truth_m=100.0, cnts_error_pct=cnts, best_cntl_error_pct=cntl,
        robust_error_pct=cnts / 10,
        elbow_angle_deg=np.full(n, 45.0), elbow_radius_m=np.full(n, 0.4), elbow_found=found,
        elbow_field=np.zeros(n, bool) if field is None else np.asarray(field, bool),
        elbow_opposite=np.zeros(n, bool) if opposite is None else np.asarray(opposite, bool),
        elbow_kind=np.array((["a", "b"] * n)[:n], dtype=object),
        angle_err_deg=a, imu_angle_err_deg=a / 2, radius_err_m=np.full(len(a), -0.04),
        radius_true_m=np.full(len(a), 0.4), direction_err_deg=np.asarray(direction, float),
        start_err_m=np.full(len(a), 0.01), end_err_m=np.full(len(a), -0.03),
        chainage_start_err_m=np.full(len(a), 0.5), chainage_end_err_m=np.full(len(a), -0.5),
        false_alarms=false_alarms, seconds=1.5, chainage_error_pct=cnts / 20,
        chainage_source=source, creep_scale=math.nan if flagged else 0.98,
        creep_uncertainty=math.nan if flagged else 0.002 * (1 + (cnts > 0)),
        creep_flagged=flagged, centreline_3d_max_m=abs(cntl) / 100,
        centreline_3d_end_m=abs(cntl) / 200)


def test_summarise_by_hand():
    runs = [_metrics(-1.0, -15.0, [-2.0, 4.0], [10.0, -40.0], [True, True, False],
                     field=[True, False, True], opposite=[False, True, True], false_alarms=1),
            _metrics(0.5, -16.0, [-6.0], [float("nan")], [True])]
    v = accuracy.summarise("x", runs).v
    assert (v["chainage_mean"], v["chainage_worst"]) == (pytest.approx(-0.0125), -0.05)
    assert (v["chainage_min"], v["chainage_max"]) == (-0.05, 0.025)
    assert v["creep_scale_mean"] == pytest.approx(0.98)
    assert v["creep_uncertainty_mean"] == pytest.approx(0.003)
    assert v["creep_flagged"] == 0
    assert v["centreline_3d_max_m"] == pytest.approx(0.16)
    assert v["centreline_3d_end_mean_m"] == pytest.approx(0.0775)
    assert math.isnan(v["centreline_closure_max_m"])
    assert v["chainage_within_5cm_pct"] == 0.0  # every chainage 0.5 m off
    assert v["cnts_mean"] == pytest.approx(-0.25)
    assert (v["cnts_min"], v["cnts_max"], v["cnts_worst"]) == (-1.0, 0.5, -1.0)
    assert v["cntl_worst"] == -16.0
    assert (v["robust_mean"], v["robust_worst"]) == (pytest.approx(-0.025), -0.1)
    assert v["angle_mean_abs"] == pytest.approx(4.0)
    assert v["angle_max_abs"] == 6.0
    assert v["angle_bias"] == pytest.approx(-4.0 / 3)
    assert v["imu_angle_mean_abs"] == pytest.approx(2.0)
    assert v["radius_mean_abs_pct"] == pytest.approx(10.0)
    assert v["radius_mean_abs_m"] == pytest.approx(0.04)
    assert v["direction_median_abs"] == pytest.approx(25.0)  # the NaN is left out
    assert v["direction_wrong"] == 2  # 40 deg off, and the one without a direction
    assert (v["elbows"], v["hits"], v["misses"], v["false_alarms"]) == (4, 3, 1, 1)
    assert (v["field"], v["field_found"], v["opposite"], v["opposite_found"]) == (2, 1, 2, 1)
    assert v["angle_within_2_pct"] == pytest.approx(100 / 3)  # -2 in, 4 and -6 out
    assert (v["radius_within_5_pct"], v["radius_within_10_pct"]) == (0.0, 100.0)  # -10 %
    assert v["direction_within_5_pct"] == 0.0  # 10, -40 and the unknown one
    assert v["edges_within_5cm_pct"] == 100.0
    assert v["start_mean_abs_m"] == pytest.approx(0.01)
    assert v["end_mean_abs_m"] == pytest.approx(0.03)
    assert v["chainage_end_mean_abs_m"] == pytest.approx(0.5)
    assert v["pairs"] == 3 and v["seconds"] == pytest.approx(3.0)
    assert accuracy.summarise("x", runs).kinds == {"a": (2, 3), "b": (1, 1)}
    assert accuracy.summarise("x", runs).sources == {"creep-corrected": 2}


def test_summarise_flagged_creep():
    runs = [_metrics(-1.0, -15.0, [], [], [False], source="bend-corrected", flagged=True),
            _metrics(1.0, -15.0, [], [], [False])]
    s = accuracy.summarise("x", runs)
    assert s.v["creep_flagged"] == 1 and s.v["creep_scale_mean"] == 0.98  # flagged left out
    assert s.v["creep_uncertainty_mean"] == pytest.approx(0.004)
    assert s.sources == {"bend-corrected": 1, "creep-corrected": 1}


def test_summarise_nothing_measured():
    v = accuracy.summarise("empty", [_metrics(1.0, 2.0, [], [], [False, False])]).v
    assert math.isnan(v["angle_mean_abs"]) and math.isnan(v["direction_median_abs"])
    assert (v["hits"], v["misses"], v["direction_wrong"]) == (0, 2, 0)


def test_elbow_classes_by_hand():
    od = 0.2
    secs = (Section("straight", length_m=5.0),
            Section("elbow", angle_deg=10.0, radius_m=30 * od, direction_deg=0.0),  # field
            Section("straight", length_m=2.0),
            Section("elbow", angle_deg=3.0, radius_m=25 * od, direction_deg=0.0),  # < 5 deg
            Section("straight", length_m=2.0),
            Section("elbow", angle_deg=45.0, radius_m=1.5 * od, direction_deg=90.0),
            Section("elbow", angle_deg=45.0, radius_m=1.5 * od, direction_deg=270.0),  # S
            Section("straight", length_m=1.0),
            Section("elbow", angle_deg=45.0, radius_m=1.5 * od, direction_deg=90.0),
            Section("straight", length_m=0.3),
            Section("elbow", angle_deg=45.0, radius_m=50 * od, direction_deg=270.0),
            Section("straight", length_m=1.0))
    fld, opp, kind = accuracy.elbow_classes(Pipeline("t", secs, outer_diameter_m=od))
    assert fld.tolist() == [True, False, False, False, False, False]
    assert opp.tolist() == [False, False, True, True, False, False]  # a spool of 0.3 m
    assert kind.tolist() == ["bend"] * 6


@pytest.mark.skipif(not accuracy.random_available(), reason="no odoscope.sim.random_pipeline")
def test_elbow_classes_of_a_random_pipeline():
    from odoscope.sim.random_pipeline import bend_table, random_pipeline

    pipe = random_pipeline(1, 100.0)
    table = bend_table(pipe)
    fld, opp, kind = accuracy.elbow_classes(pipe)
    assert kind.tolist() == [b.kind for b in table]
    assert fld.tolist() == [20 <= b.radius_d <= 40 and b.angle_deg >= 5 for b in table]
    # the generator's s-bends without a spool are the opposite pairs
    for i, b in enumerate(table):
        nxt = table[i + 1] if i + 1 < len(table) else None
        if b.kind == "s-bend" and nxt is not None and nxt.kind == "s-bend" \
                and nxt.spool_before_m == 0 and b.name.endswith(".1"):
            assert opp[i] and opp[i + 1]
    assert opp.sum() == 2  # seed 1 has one s-bend without a spool


def test_configurations_and_render():
    configs = accuracy.configurations(random=False)
    assert len(configs) == 8
    assert sum(len(r) for r in configs.values()) == 40
    assert all(s.laps == 10 and s.circuit == accuracy.PAPER_CIRCUIT
               for r in configs.values() for s in r)
    sds = sorted({s.sampling_mm for r in configs.values() for s in r})
    assert sds == [5.0, 10.0, 20.0]
    with_random = accuracy.configurations(random=True)
    rnd = [s for k, r in with_random.items() if k.startswith("random") for s in r]
    assert len(rnd) == 40 and {s.odometers for s in rnd} == {3, 8}
    assert sorted({s.circuit for s in rnd}) == sorted(f"random:{i}:150" for i in range(1, 21))
    name = "paper circuit, slip paper, 3 odometers, Sd 10 mm"
    s = accuracy.summarise(name, [_metrics(-1.0, -15.0, [-2.0], [3.0], [True])])
    text = accuracy.render([s], command="bench/accuracy.py", wall_s=1.0, workers=1,
                           date="2026-01-01", machine="m")
    assert "Command: `bench/accuracy.py`" in text and "Date: 2026-01-01" in text
    assert "| distance, 3 odometers | paper circuit, slip paper, 1 seed | CntS -1.00 %" in text
    assert ("| chainage -0.050 % (worst -0.050 %); CntS -1.00 % (worst -1.00 %); "
            "bend-corrected -0.10 %; best CntL -15.00 % | within 0.3 % | yes |") in text
    assert "mean 0.9800) with its own 1-sigma uncertainty of 0.20 % per run" in text
    assert "not measured" in text
    # the distance table: the chainage, the scale and its uncertainty, flagged runs
    assert (f"| {name} | 1 | -1.000 % | -1.00 .. -1.00 | -1.000 % | -0.100 % | -0.100 % | "
            "-0.050 % | -0.05 .. -0.05 | -0.050 % | 0.9800 (0.20 %) | 0 | -15.00 % | "
            "-15.00 % |") in text
    assert ("| centreline (3D, on the chainage) | paper circuit, slip paper, 3 odometers | - "
            "| 3D max 0.150 m, at the end 0.075 m (mean) |") in text
    assert "| analyze at scale |" in text and "bench/analyze_scale.py" in text
    assert "## Alignment to references" not in text  # no modules given
    assert f"| {name} | 1 | 1 | 0 | 0 | 0.010 | 0.030 | 0.50 | 0.50 |" in text
    # with the median detector's figures as the baseline: both columns, and its rows
    now = _metrics(-1.0, -15.0, [-0.5], [1.0], [True])
    now.baseline = _metrics(-1.0, -15.0, [-8.0], [20.0], [True, False], false_alarms=2)
    s = accuracy.summarise(name, [now])
    assert s.baseline is not None and s.baseline.v["misses"] == 1
    text = accuracy.render([s], command="bench/accuracy.py", wall_s=1.0, workers=1,
                           date="2026-01-01", machine="m")
    assert ("| bend angle | paper circuit, slip paper, 3 odometers | mean 8.00 deg, max 8.0, "
            "bias -8.00; 0 % within 2 deg | mean 0.50 deg, max 0.5, bias -0.50; 100 % within "
            "2 deg | within 2 deg | yes |") in text
    assert f"| {name} (median) | 2 | 1 | 1 | 2 | 0.010 | 0.030 | 0.50 | 0.50 |" in text
    assert "| false alarms | every configuration | 2 | 0 | none new | yes |" in text
    assert ("| bend position (start, end) | paper circuit, slip paper, 3 odometers | "
            "edges 0.010 / 0.030 m (100 % within 0.05 m); chainage 0.50 / 0.50 m | edges "
            "0.010 / 0.030 m (100 % within 0.05 m); chainage 0.50 / 0.50 m | within 0.05 m "
            "| no (0 % of the chainages within) |") in text


def test_main_refuses_bad_arguments(capsys):
    assert accuracy.main(["--workers", "0"]) == 2
    assert capsys.readouterr().err == (
        "accuracy: error: --workers, --seeds and --laps must be at least 1, --random at "
        "least 0\n")


def test_met_by_hand():
    assert accuracy._met_value(0.1, -0.2, 0.3) == "yes"
    assert accuracy._met_value(0.1, -0.5, 0.3) == "on average (not every run)"
    assert accuracy._met_value(0.4, 0.5, 0.3) == "no"
    assert accuracy._met_value(0.0, float("nan"), 0.3) == "-"
    assert accuracy._met_share(100.0) == "yes"
    assert accuracy._met_share(87.4) == "no (87 % within)"
    assert accuracy._met_share(99.75) == "no (99.7 % within)"  # not "100 %"
    assert accuracy._share(100.0) == "100" and accuracy._share(float("nan")) == "-"
    assert accuracy._met_count(3, 3) == "yes" and accuracy._met_count(1, 3) == \
        "no (2 of 3 missed)" and accuracy._met_count(0, 0) == "-"


def _align_row(run: str, refs: str, distance: str, at: float, pct: float, m: float):
    import alignment_accuracy

    return alignment_accuracy.Row(
        run=run, refs=refs, distance=distance, references=4, anchors=3,
        unmatched_references=1, unmatched_entries=2, entries=8, flagged_spans=0,
        at_ref_max_m=at, at_ref_rms_m=at / 2, between_max_pct=pct, between_max_m=m,
        beyond_max_m=0.1, unaligned_max_m=2.0, seconds=0.1)


def _feature_row(name: str) -> dict:
    row = {"name": name, "runs": 2, "km": 0.45, "branch_crossed": 4,
           "branch_crossed_found": 3, "clock_median_abs_deg": 10.0,
           "clock_max_abs_deg": 30.0, "joints": 10, "joint_contact_rate": 0.5,
           "background_contacts_per_m": 4.0, "false_on": {"branch": {"none": 2}},
           "seconds": 1.0}
    for k, (t, f, false) in {"valve": (4, 4, 0), "branch": (10, 6, 2), "flange": (8, 0, 0),
                             "weld": (6, 0, 0)}.items():
        row.update({f"{k}_truth": t, f"{k}_found": f, f"{k}_rate": f / t,
                    f"{k}_detections": f + false, f"{k}_false": false,
                    f"{k}_false_per_km": false / 0.45, f"{k}_found_recurring": None,
                    f"{k}_false_recurring": None})
    return row


def test_module_rows_and_sections():
    """The goals rows of the alignment (on the chainage) and the feature list, and the
    modules' sections under the document's headings, from fake rows."""
    run1 = "paper circuit, 10 laps, slip paper, 3 odometers, seed 1"
    run2 = "paper circuit, 10 laps, slip paper, 3 odometers, seed 2"
    rows = [_align_row(run1, "markers", "chainage", 0.004, 0.20, 0.05),
            _align_row(run2, "markers", "chainage", 0.006, 0.08, 0.02),
            _align_row(run1, "bends", "chainage", 0.07, float("nan"), 0.1),
            _align_row(run1, "markers", "CntS", 0.9, 9.0, 5.0)]  # not the chainage
    m = accuracy.ModuleResults(
        alignment=rows, features=[_feature_row("paper circuit, slip paper, 3 odometers"),
                                  _feature_row("paper circuit, slip none, 3 odometers")],
        commands={"alignment": "the alignment call"},
        seconds={"alignment": 12.0, "features": 3.0})
    got = accuracy._module_rows(m)
    assert [r[0] for r in got] == ["alignment: at references",
                                   "alignment: between references", "feature list"]
    at, between, feat = got
    assert at[1].startswith("2 runs (") and at[1].endswith("the chainage aligned")
    assert at[3] == "markers: max 0.006 m; bends: max 0.070 m"
    assert (at[4], at[5]) == ("within 0.05 m", "yes / no")
    assert between[3] == ("markers: max 0.200 % of the span (0.050 m); bends: max - % of "
                          "the span (0.100 m)")
    assert between[5] == "no / n/a"
    assert feat[1] == "paper circuit, slip paper, 3 odometers (2 runs, 0.45 km)"
    assert feat[3] == ("found: valves 4 of 4, branches 6 of 10, flanges 0 of 8, welds 0 of "
                       "6; false alarms: valve 0 (0.0 / km), branch 2 (4.4 / km), flange 0 "
                       "(0.0 / km)")
    assert all(len(r) == 7 for r in got)
    lines = accuracy.module_sections(m)
    text = "\n".join(lines)
    assert [x for x in lines if x.startswith("## ")] == ["## Alignment to references",
                                                         "## Feature list"]
    assert text.count("## Alignment to references") == 1  # the module's own heading dropped
    assert "## Measured detection" not in text
    assert "Command: `the alignment call`" in text
    assert "Measured by `bench/alignment_accuracy.py` within this `make accuracy` run (12 s" \
        in text
    assert "| paper circuit, 10 laps, slip paper, 3 odometers | markers | chainage | 2 |" \
        in text
    # in the document: the goals rows, the sections after the existing ones
    name = "paper circuit, slip paper, 3 odometers, Sd 10 mm"
    s = accuracy.summarise(name, [_metrics(-1.0, -15.0, [-2.0], [3.0], [True])])
    doc = accuracy.render([s], command="c", wall_s=1.0, workers=1, date="d", machine="m",
                          modules=m, commit="abc1234")
    assert "Commit measured: abc1234." in doc
    assert "| alignment: at references |" in doc and "| feature list |" in doc
    heads = [x for x in doc.splitlines() if x.startswith("## ")]
    assert heads[-3:] == ["## Wall time per configuration", "## Alignment to references",
                          "## Feature list"]
    assert "alignment to references 12 s, feature list 3 s." in doc


def test_strip_heading():
    assert accuracy._strip_heading("## A\n\nbody\n") == "body"
    assert accuracy._strip_heading("body\n## B\n") == "body\n## B"
