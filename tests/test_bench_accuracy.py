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
             false_alarms: int = 0) -> RunMetrics:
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
        false_alarms=false_alarms, seconds=1.5)


def test_summarise_by_hand():
    runs = [_metrics(-1.0, -15.0, [-2.0, 4.0], [10.0, -40.0], [True, True, False],
                     field=[True, False, True], opposite=[False, True, True], false_alarms=1),
            _metrics(0.5, -16.0, [-6.0], [float("nan")], [True])]
    v = accuracy.summarise("x", runs).v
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
    assert "| within 0.3 % |" in text and "not measured" in text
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
            "2 deg | within 2 deg |") in text
    assert f"| {name} (median) | 2 | 1 | 1 | 2 | 0.010 | 0.030 | 0.50 | 0.50 |" in text
    assert "| false alarms | every configuration | 2 | 0 | none new |" in text


def test_main_refuses_bad_arguments(capsys):
    assert accuracy.main(["--workers", "0"]) == 2
    assert capsys.readouterr().err == (
        "accuracy: error: --workers, --seeds and --laps must be at least 1, --random at "
        "least 0\n")
