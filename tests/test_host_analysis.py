"""analyze(): the curvature profile, laps, tables, report.json, and the paper's circuit."""

# Ref: paper sec. 2.2 eqs. 14-17, sec. 3 Figs. 21-25, Table 4.

import csv
import dataclasses
import json

import numpy as np
import pytest
from test_host_distance import ELBOW_45, K_ELBOW, R_ODO, synthetic_run

from odoscope.host.analysis import analyze, moving_average
from odoscope.host.distance import unique_records
from odoscope.host.format import FormatError, Status
from odoscope.host.reader import DecodeReport, Image
from odoscope.host.robust_distance import robust_distance

SEGMENTS = [(1.0, 0.0), (ELBOW_45, K_ELBOW), (1.5, 0.0), (ELBOW_45, K_ELBOW), (1.0, 0.0)]


def image_of(h, rec):
    return Image(h, rec, DecodeReport(records=len(rec)))


@pytest.fixture(scope="module")
def elbows():
    return synthetic_run(SEGMENTS, direction_deg=120.0, roll_deg=45.0)


def test_analyze_writes_every_file(tmp_path, elbows):
    h, rec, truth = elbows
    result = analyze(image_of(h, rec), truth, tmp_path)
    names = {p.name for p in result.files}
    assert names == {"report.json", "bends.csv", "bends.json", "samples.csv",
                     "long_counters.png",
                     "curvature_laps.png", "attitude.png", "bends.png",
                     "distance_errors.png", "creep_bends.csv", "features.csv",
                     "features.json", "centreline.csv", "centreline.json",
                     "centreline.png"}
    for p in result.files:
        assert p.parent == tmp_path
        assert p.stat().st_size > 0
    assert result.file("report.json") == tmp_path / "report.json"


def test_report_json_has_the_expected_keys_and_values(tmp_path, elbows):
    h, rec, truth = elbows
    result = analyze(image_of(h, rec), truth, tmp_path)
    rep = json.loads((tmp_path / "report.json").read_text())
    assert set(rep) == {"header", "decode", "flags", "distance", "curvature", "lap_source",
                        "laps", "bends", "match", "params", "files", "robust_distance",
                        "creep_scale", "chainage", "alignment", "features", "centreline"}
    assert rep["header"]["n_odometers"] == 3
    assert rep["decode"]["records"] == len(rec)
    assert rep["flags"] == {"reverse": 0, "qep_error": 0, "imu_stale": 0, "overflow": 0,
                            "dropped_samples": 0, "duplicate_records": 0}
    assert rep["distance"]["samples"] == len(rec)
    assert rep["distance"]["cnts_total_m"] == pytest.approx(len(rec) * 0.01)
    assert rep["distance"]["errors"]["truth_total_m"] == pytest.approx(truth.total_distance_m)
    assert rep["lap_source"] == "truth"
    assert rep["bends"]["count"] == 2
    lap0 = rep["bends"]["per_lap"]["0"]
    assert [b["number"] for b in lap0] == [1, 2]
    assert all(abs(b["angle_deg"] - 45.0) < 5.0 for b in lap0)
    assert rep["match"]["hits"] == 2
    assert rep["match"]["misses"] == 0
    assert rep["match"]["false_positives"] == 0
    assert rep["laps"][0]["bends_found"] == 2
    assert rep["laps"][0]["bends_expected"] == 2
    assert rep["laps"][0]["false_bends"] == 0
    assert rep["curvature"]["max_median_1_m"] == pytest.approx(K_ELBOW, rel=0.02)
    assert rep["params"]["bend"]["median_window"] == 15
    assert "report.json" in rep["files"]
    assert result.summary() == rep


def test_samples_csv_holds_one_row_per_record(tmp_path, elbows):
    h, rec, truth = elbows
    result = analyze(image_of(h, rec), truth, tmp_path, plots=False)
    with open(tmp_path / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(rec)
    assert list(rows[0]) == ["record", "sample_index", "position", "status", "lap", "time_s",
                             "cnts_m", "cntl_A_m", "cntl_B_m", "cntl_C_m", "k", "k_smooth",
                             "k_median", "phi_deg", "direction_deg", "strain", "roll_deg",
                             "pitch_deg", "yaw_deg", "robust_m", "robust_confidence",
                             "chainage_m", "truth_m"]
    np.testing.assert_allclose([float(r["cnts_m"]) for r in rows], result.distance.cnts_m)
    np.testing.assert_allclose([float(r["robust_m"]) for r in rows],
                               result.robust.distance_m, atol=1e-6)
    np.testing.assert_allclose([float(r["k"]) for r in rows], result.curvature.k, rtol=1e-5)
    with open(tmp_path / "bends.csv") as f:
        brows = list(csv.DictReader(f))
    assert len(brows) == 2
    assert [r["elbow"] for r in brows] == ["0", "1"]
    assert float(brows[0]["radius_m"]) == pytest.approx(0.381, rel=0.05)


def test_robust_distance_in_the_report(tmp_path, elbows):
    h, rec, truth = elbows
    result = analyze(image_of(h, rec), truth, tmp_path, plots=False)
    direct = robust_distance(h, unique_records(rec)[0])
    np.testing.assert_array_equal(result.robust.distance_m, direct.distance_m)
    rep = json.loads((tmp_path / "report.json").read_text())["robust_distance"]
    assert rep["distance_m"] == pytest.approx(direct.total_m)
    assert rep["errors"]["error_pct"] == pytest.approx(direct.errors(truth).error_pct)
    # No slip in the synthetic run: the bend-corrected distance is the centreline's to
    # the quantisation (Sd steps, one count each), while CntS follows the fastest wheel.
    assert abs(rep["errors"]["error_pct"]) < abs(rep["errors"]["cnts_error_pct"])


def test_demo_table_shows_the_bend_corrected_distance(elbows):
    from odoscope.host.cli import demo_table

    h, rec, truth = elbows
    result = analyze(image_of(h, rec), truth)
    v, true_m = result.robust.total_m, truth.total_distance_m
    row = f"{'bend-corrected':<16}{v:10.2f}{100 * (v - true_m) / true_m:10.2f}"
    assert row in [line.rstrip() for line in demo_table(result, truth).splitlines()]


def test_no_robust_distance_below_three_odometers(elbows):
    h, rec, truth = elbows
    two = dataclasses.replace(h, enable_mask=0b011)
    result = analyze(image_of(two, rec), truth)
    assert result.robust is None and result.summary()["robust_distance"] is None


def test_strain_is_curvature_times_half_the_outer_diameter(elbows):
    h, rec, truth = elbows
    result = analyze(image_of(h, rec), truth)
    p = result.curvature
    inside = np.flatnonzero(p.k_median > 2.0)
    np.testing.assert_allclose(p.strain[inside], p.k[inside] * 0.27305 / 2)
    assert result.files == []
    other = analyze(image_of(h, rec), truth, outer_diameter_m=0.5).curvature
    np.testing.assert_allclose(other.strain[inside], other.k[inside] * 0.25)


def test_strain_without_an_outer_diameter_is_unknown():
    h, rec, _ = synthetic_run(SEGMENTS, od=0.0)
    result = analyze(image_of(h, rec))
    assert np.all(np.isnan(result.curvature.strain))
    assert result.summary()["curvature"]["max_strain"] is None


def test_absolute_direction_is_phi_plus_roll_wrapped(elbows):
    h, rec, truth = elbows
    p = analyze(image_of(h, rec), truth).curvature
    inside = np.flatnonzero(p.k_median > 2.0)
    np.testing.assert_allclose(p.phi_deg[inside], 75.0, atol=1.0)
    np.testing.assert_allclose(p.direction_deg[inside], 120.0, atol=1.0)
    h2, rec2, _ = synthetic_run(SEGMENTS, direction_deg=350.0, roll_deg=40.0)
    p2 = analyze(image_of(h2, rec2)).curvature
    ok = np.isfinite(p2.direction_deg)
    assert np.all((p2.direction_deg[ok] >= 0.0) & (p2.direction_deg[ok] < 360.0))
    inside = np.flatnonzero(p2.k_median > 2.0)
    err = (p2.direction_deg[inside] - 350.0 + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(err)) < 1.0


def test_stale_imu_leaves_the_direction_unknown(elbows):
    h, rec, _ = elbows
    stale = rec.copy()
    stale["status"] = int(Status.IMU_STALE)
    result = analyze(image_of(h, stale))
    assert np.all(np.isnan(result.curvature.direction_deg))
    assert np.isnan(result.bends[0].direction_deg)
    assert result.bends[0].tool_direction_deg == pytest.approx(75.0, abs=2.0)
    assert result.flags["imu_stale"] == len(rec)


def test_moving_average_is_the_papers_20_sample_window():
    x = np.zeros(100)
    x[50:] = 1.0
    y = moving_average(x, 20)
    assert y[39] == 0.0
    assert y[50] == pytest.approx(0.5)
    assert y[60] == 1.0
    assert moving_average(np.array([1.0, np.nan, 3.0]), 3)[1] == 2.0


def test_disabled_odometer_is_left_out_of_the_curvature():
    h, rec, truth = synthetic_run(SEGMENTS, n=4, enable_mask=0b1011, direction_deg=30.0)
    rec = rec.copy()
    rec["long"][:, 2] = 0  # a disabled odometer's counter carries no information here
    result = analyze(image_of(h, rec), truth)
    np.testing.assert_array_equal(result.curvature.used, [True, True, False, True])
    assert len(result.bends) == 2
    assert all(abs(b.angle_deg - 45.0) < 5.0 for b in result.bends)


def test_fewer_than_three_enabled_odometers_give_no_curvature():
    h, rec, _ = synthetic_run(SEGMENTS, enable_mask=0b011)
    result = analyze(image_of(h, rec))
    assert np.all(np.isnan(result.curvature.k))
    assert result.bends == []
    assert result.summary()["curvature"]["odometers_used"] == []


def test_laps_come_from_truth_then_lap_length_then_one_segment(elbows):
    h, rec, truth = elbows
    truth2 = type(truth)(**{**truth.__dict__})
    truth2.lap = (truth.distance_m >= 2.0).astype(np.int64)
    r = analyze(image_of(h, rec), truth2)
    assert r.lap_source == "truth"
    assert [row["lap"] for row in r.laps] == [0, 1]
    assert [b.lap for b in r.bends] == [0, 1]
    r = analyze(image_of(h, rec), lap_length_m=1.5)
    assert r.lap_source == "lap_length"
    assert [row["lap"] for row in r.laps] == [0, 1, 2]
    assert r.laps[1]["start_m"] == pytest.approx(1.5)
    assert r.laps[0]["bends_expected"] is None
    assert analyze(image_of(h, rec)).lap_source == "none"
    with pytest.raises(ValueError, match="lap_length_m must be positive, not 0"):
        analyze(image_of(h, rec), lap_length_m=0)


def test_progress_is_monotonic_and_ends_done(tmp_path, elbows):
    h, rec, truth = elbows
    seen = []
    analyze(image_of(h, rec), truth, tmp_path, progress=lambda s, f: seen.append((s, f)))
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions)
    assert seen[0] == ("distance", 0.0)
    assert seen[-1] == ("done", 1.0)
    assert {"curvature", "bends", "tables"} <= {s for s, _ in seen}


def test_missing_header_needs_one_given():
    h, rec, _ = synthetic_run([(0.5, 0.0)])
    with pytest.raises(FormatError, match="no intact session header"):
        analyze(Image(None, rec, DecodeReport()))
    assert analyze(Image(None, rec, DecodeReport()), header=h).distance.n_samples == len(rec)


def test_unsorted_and_repeated_records_are_put_in_order(elbows):
    h, rec, truth = elbows
    shuffled = np.concatenate([rec[200:], rec[:200], rec[10:12]])
    r = analyze(image_of(h, shuffled), truth)
    assert r.duplicates == 2
    assert r.flags["duplicate_records"] == 2
    np.testing.assert_array_equal(r.distance.sample_index, np.arange(len(rec)))
    assert len(r.bends) == 2


def test_dropped_and_reverse_samples_are_counted_and_bends_survive(elbows):
    h, rec, truth = elbows
    keep = np.ones(len(rec), bool)
    keep[[20, 21, 22, 150]] = False
    part = rec[keep].copy()
    part["status"][[20, 147]] = int(Status.OVERFLOW)
    r = analyze(image_of(h, part), truth)
    assert r.flags["dropped_samples"] == 4
    assert r.flags["overflow"] == 2
    assert len(r.bends) == 2
    assert all(abs(b.angle_deg - 45.0) < 5.0 for b in r.bends)
    back = np.concatenate([rec[:50], rec[48::-1][:5]]).copy()
    back["sample_index"] = np.arange(len(back))
    back["position"][50:] = np.arange(49, 44, -1)
    back["status"][50:] = int(Status.REVERSE)
    back["timestamp"][50:] = rec["timestamp"][50:55]
    r = analyze(image_of(h, back))
    assert r.flags["reverse"] == 5
    assert r.distance.cnts_total_m == pytest.approx(0.45)
    assert np.nanmax(r.curvature.k[50:]) < 0.1  # reverse travel on a straight: K ~ 0


def test_empty_image_gives_an_empty_analysis(tmp_path, elbows):
    h, rec, _ = elbows
    r = analyze(image_of(h, rec[:0]), out_dir=tmp_path)
    assert r.bends == []
    assert r.distance.n_samples == 0
    assert json.loads((tmp_path / "report.json").read_text())["distance"]["samples"] == 0


def test_paper_circuit_finds_every_elbow_and_nothing_on_the_straights():
    pig = pytest.importorskip("odoscope.sim.pig")
    pipeline = pytest.importorskip("odoscope.sim.pipeline")
    golden = pytest.importorskip("odoscope.sim.golden")
    laps = 10
    run = pig.simulate_run(pipeline.load_pipeline("paper-test-circuit"), laps=laps,
                           n_odometers=3, sampling_mm=10.0, slip="paper", seed=1)
    records = golden.run(run.header, run.counts, run.imu)
    r = analyze(image_of(run.header, records), run.truth)
    assert r.match is not None
    per_lap = r.match.per_lap()
    for lap in range(laps):
        assert per_lap[lap]["elbows"] == 8
        assert per_lap[lap]["hits"] == 8, per_lap
        assert per_lap[lap]["false_positives"] == 0, per_lap
    assert np.max(np.abs(r.match.centre_errors_m)) < 0.1
    turns = np.array([r.bends[i].imu_turn_deg for i, _ in r.match.pairs])
    assert np.all(np.abs(turns - 45.0) < 5.0)
    assert np.nanmax(r.curvature.k) == pytest.approx(2 / R_ODO, rel=1e-3)  # slip peaks


# ---------------------------------------------------------------- the chainage of record


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """Two laps of the test circuit with the paper's slip, recorded and decoded: 16
    elbows, enough for the creep scale."""
    from odoscope.host.image import write_image
    from odoscope.host.reader import read_image
    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run

    run = simulate_run("paper-test-circuit", laps=2, n_odometers=3, slip="paper", seed=3)
    path = tmp_path_factory.mktemp("paper") / "run.img"
    write_image(path, run.header, golden.run(run.header, run.counts, run.imu))
    return read_image(path), run.truth


def test_the_chainage_is_creep_corrected_and_carries_the_bend_list(paper_run, tmp_path):
    image, truth = paper_run
    result = analyze(image, truth, tmp_path, plots=False)
    assert result.creep is not None and result.creep.method != "none"
    assert result.chainage_source == "creep-corrected"
    np.testing.assert_array_equal(result.chainage_m, result.creep.distance_m)
    # every bend sits on the chainage, by its records
    for b in result.bends:
        before = result.chainage_m[b.first - 1] if b.first else 0.0
        assert (b.start_m, b.end_m) == (before, result.chainage_m[b.last])
    # the feature list and the centreline are placed on it too
    assert result.centreline.source == "creep-corrected"
    assert result.features.rows
    for f in result.features.rows:
        assert f.position_m == (result.chainage_m[f.first - 1] if f.first else 0.0)
    # the creep scale takes out the creep common to all wheels that the bend-corrected
    # distance keeps (docs/creep.md): closer to the truth at the end of the run
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["chainage"]["source"] == "creep-corrected"
    assert abs(rep["chainage"]["error_pct"]) < abs(rep["robust_distance"]["errors"]["error_pct"])
    with open(tmp_path / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    np.testing.assert_allclose([float(r["chainage_m"]) for r in rows], result.chainage_m,
                               atol=1e-6)
    plain = analyze(image, truth, creep=False, plots=False)
    assert plain.creep is None and plain.chainage_source == "bend-corrected"
    np.testing.assert_array_equal(plain.chainage_m, plain.robust.distance_m)


def test_references_align_the_chainage(paper_run, tmp_path):
    from odoscope.host.alignment import parse_references

    image, truth = paper_run
    total = truth.total_distance_m
    marks = np.arange(5.0, total - 1.0, 10.0)
    times = np.interp(marks, truth.distance_m, truth.time_s)
    text = "kind,chainage_m,time_s\n" + "".join(
        f"marker,{m:.4f},{t:.4f}\n" for m, t in zip(marks, times, strict=True))
    (tmp_path / "refs.csv").write_text(text)
    result = analyze(image, truth, tmp_path / "out", plots=False,
                     references=tmp_path / "refs.csv")
    assert result.chainage_source == "aligned"
    assert {"alignment.csv", "alignment-spans.csv"} <= {p.name for p in result.files}
    # at the markers the chainage is the reference's to the timing of one record
    d = result.distance
    at = np.interp(times, d.time_s, result.chainage_m)
    assert np.max(np.abs(at - marks)) < 0.05
    unaligned = analyze(image, truth, plots=False)
    assert np.max(np.abs(np.interp(times, d.time_s, unaligned.chainage_m) - marks)) > 0.05
    # a parsed list does the same
    same = analyze(image, truth, plots=False, references=parse_references(text))
    np.testing.assert_array_equal(same.chainage_m, result.chainage_m)


def test_surveyed_references_hold_the_centreline(paper_run):
    image, truth = paper_run
    marks = np.arange(10.0, truth.total_distance_m - 1.0, 10.0)
    times = np.interp(marks, truth.distance_m, truth.time_s)
    xyz = np.column_stack([np.interp(marks, truth.distance_m, truth.position_m[:, i])
                           for i in range(3)])
    rows = "".join(f"marker,{m:.4f},{t:.4f}," + ",".join(f"{v:.4f}" for v in p) + "\n"
                   for m, t, p in zip(marks, times, xyz, strict=True))
    result = analyze(image, truth, plots=False,
                     references=parse_text("kind,chainage_m,time_s,x_m,y_m,z_m\n" + rows))
    anchors = result.alignment.centreline_anchors()
    assert [a[0] for a in anchors] == pytest.approx(marks)
    c = result.centreline.centreline
    # the line passes through every surveyed point, at its chainage
    at = np.column_stack([np.interp(marks, result.chainage_m, v)
                          for v in (c.x_m, c.y_m, c.z_m)])
    assert np.max(np.abs(at - xyz)) < 0.02
    free = analyze(image, truth, plots=False,
                   references=parse_text("kind,chainage_m,time_s\n" + "".join(
                       f"marker,{m:.4f},{t:.4f}\n" for m, t in zip(marks, times,
                                                                   strict=True))))
    held = result.centreline.errors.stats["3d"]["max_m"]
    assert held < free.centreline.errors.stats["3d"]["max_m"]


def parse_text(text):
    from odoscope.host.alignment import parse_references

    return parse_references(text)
