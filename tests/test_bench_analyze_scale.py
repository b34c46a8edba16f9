"""bench/analyze_scale.py in a tiny configuration, and the at-scale changes of the
analysis against straightforward whole-array references (docs/analysis.md, "At scale")."""

from __future__ import annotations

import importlib.util
import io
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from odoscope.host import analysis
from odoscope.host import format as fmt
from odoscope.host.analysis import analyze, curvature_profile, moving_average
from odoscope.host.curvature import curvature
from odoscope.host.distance import distances
from odoscope.host.image import write_image
from odoscope.host.reader import read_image
from odoscope.host.robust_distance import fit_samples

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("analyze_scale",
                                                  ROOT / "bench" / "analyze_scale.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["analyze_scale"] = mod
    spec.loader.exec_module(mod)
    return mod


bench = _bench()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 0.2 km, 5-odometer synthetic image (with elbows) and its analysis."""
    cfg = bench.Config(0.2, 5)
    path, made = bench.make_image(cfg, tmp_path_factory.mktemp("img") / "small.img")
    assert made
    image = read_image(path)
    return cfg, path, image, analyze(image, lap_length_m=50.0)


# -------------------------------------------------------------------- the bench itself


def test_bench_tiny_configuration_runs_the_cli_in_a_child(tmp_path):
    cfg = bench.parse_config("0.05:3")
    m = bench.measure(cfg, tmp_path)
    assert m.wall_s > 0 and 20 < m.peak_mib < 5000
    out = tmp_path / f"{bench.image_path(cfg).stem}.analysis"
    report = json.loads((out / "report.json").read_text())
    assert report["distance"]["samples"] == cfg.n_records == 5000
    assert (out / "samples.csv").exists() and (out / "bends.png").exists()
    table = bench.render([m], "python bench/analyze_scale.py --config 0.05:3")
    assert "| 0.05 km, 3 odometers | 5,000 |" in table and "(samples.csv: " in table
    # a second run reuses the cached image
    assert bench.make_image(cfg, tmp_path / bench.image_path(cfg).name)[1] is False


def test_bench_samples_cost(tmp_path, capsys):
    assert bench.main(["--samples-cost", "0.02:3", "--workdir", str(tmp_path)]) == 0
    line = capsys.readouterr().out
    assert line.startswith("0.02 km, 3 odometers, 2,000 samples: samples.csv ")
    assert "samples.npz" in line and not list(tmp_path.glob("*.samples.*"))


@pytest.mark.parametrize(("text", "message"), [
    ("100", "configuration must be KM:ODOMETERS (e.g. 100:8), not '100'"),
    ("x:8", "configuration must be KM:ODOMETERS (e.g. 100:8), not 'x:8'"),
    ("0:8", "km must be positive, not 0"),
    ("10:2", "odometers must be in 3..16, not 2"),
])
def test_bench_bad_configuration(text, message, capsys):
    with pytest.raises(ValueError) as e:
        bench.parse_config(text)
    assert str(e.value) == message
    assert bench.main(["--config", text]) == 2
    assert capsys.readouterr().err == f"analyze_scale: error: {message}\n"


def test_generator_records_are_physical(small):
    """The fastest wheel triggers every sample (a step of Sd counts, to the count), no
    wheel rolls further, the curvature is 0 on straights and 1/R in elbows."""
    cfg, _, image, result = small
    rec = image.records
    assert np.array_equal(rec["sample_index"], np.arange(cfg.n_records))
    steps = result.distance.steps()[1:]
    assert np.all(np.abs(steps.max(axis=1) - bench.SD_COUNTS) <= 1)
    k = result.curvature.k
    kr = k * bench.RADIUS_M
    assert np.nanmax(kr) < 1 / 4 + 0.05  # radius at least 4 odometer radii
    assert np.nanmedian(kr) < 0.02  # mostly straight
    assert len(result.bends) >= 2


# ---------------------------------------------------- equivalence with whole-array code


def _old_unwrap(long: np.ndarray) -> np.ndarray:
    raw = long.astype(np.int64)
    step = np.empty_like(raw)
    step[0] = raw[0]
    step[1:] = (np.diff(raw, axis=0) + (1 << 31)) % (1 << 32) - (1 << 31)
    return step


def test_distances_on_access_equal_the_whole_arrays():
    rng = np.random.default_rng(3)
    n, m = 4, 3000
    h = fmt.SessionHeader(n, 800, (80000.0, 79000.0, 81000.0, 80500.0),
                          (0.0, 90.0, 180.0, 270.0), 0.1365)
    rec = np.zeros(m, h.record.dtype)
    rec["sample_index"] = np.cumsum(rng.integers(1, 3, m))
    rec["position"] = np.cumsum(rng.choice([-1, 1, 1], m))
    rec["status"] = rng.integers(0, 16, m)
    # counters crossing the 32-bit wrap both ways, and random jumps
    rec["long"] = (np.cumsum(rng.integers(-2**20, 2**29, (m, n)), axis=0)
                   % (1 << 32) - (1 << 31)).astype(np.int32)
    d = distances(h, rec)
    step = _old_unwrap(rec["long"])
    cpm = np.array(h.counts_per_m)
    assert np.array_equal(d.counts, np.cumsum(step, axis=0))
    assert np.array_equal(d.cntl_m, np.cumsum(step, axis=0) / cpm)
    assert np.array_equal(d.displacement_m, step / cpm)
    assert np.array_equal(d.cntl_total_m, (np.cumsum(step, axis=0) / cpm)[-1])
    for i in range(n):
        assert np.array_equal(d.cntl_column(i), d.cntl_m[:, i])
    for a, b in ((0, 1), (0, 17), (5, 6), (1000, 2500), (2999, 3000)):
        assert np.array_equal(d.displacement(slice(a, b)), (step / cpm)[a:b])
        mask = np.array([True, False, True, True])
        assert np.array_equal(d.displacement(slice(a, b), mask), (step / cpm)[a:b][:, mask])
    rows = [0, 7, 2999]
    assert np.array_equal(d.cntl_at(rows), d.cntl_m[rows])
    pos = rec["position"].astype(np.int64)
    assert np.array_equal(d.dpos, np.diff(pos, prepend=0))
    assert np.array_equal(d.gap, np.maximum(np.diff(rec["sample_index"].astype(np.int64),
                                                    prepend=-1) - 1, 0))


@pytest.mark.parametrize("n", [3, 5, 8])
def test_robust_fit_does_not_depend_on_the_block(small, n):
    """Overlapping blocks give the bits of one whole-array fit (block >= M)."""
    rng = np.random.default_rng(n)
    m = 600
    theta = 2 * np.pi * np.arange(n) / n
    seg = np.arange(m) // 20
    k = np.where(seg % 2 == 1, 2.0, 0.0)  # elbows of K r = 0.27, 20 samples long
    phi = rng.uniform(0, 2 * np.pi, seg[-1] + 1)[seg]
    d = 0.01 * (1 - k[:, None] * 0.1365 * np.cos(theta[None, :] - phi[:, None]))
    slip = rng.random((m, n)) < 0.2  # side references are taken at the bend ends
    d = d * np.where(slip, rng.uniform(0.3, 0.95, (m, n)), 1.0)
    whole = fit_samples(d, theta, 80000.0, block=m)
    assert whole.rejected.any() and whole.carried.any()
    for block in (1, 2, 7, 64, 599):
        part = fit_samples(d, theta, 80000.0, block=block)
        for name in ("s0", "kr", "phi", "confidence", "rejected", "carried", "limit_hit",
                     "no_reference"):
            assert np.array_equal(getattr(part, name), getattr(whole, name),
                                  equal_nan=True), (block, name)
    with pytest.raises(ValueError) as e:
        fit_samples(d, theta, 80000.0, block=0)
    assert str(e.value) == "block must be a positive integer, not 0"


def test_curvature_does_not_depend_on_block_or_memory():
    rng = np.random.default_rng(0)
    d = 0.01 + rng.normal(0, 1e-4, (5000, 6))
    k, phi = curvature(d, 0.1365)
    shifted = np.empty(d.size + 1)[1:].reshape(d.shape)  # another alignment
    shifted[:] = d
    for other in (d.copy(), shifted, np.asfortranarray(d)):
        k2, phi2 = curvature(other, 0.1365)
        assert np.array_equal(k, k2) and np.array_equal(phi, phi2)
    parts = [curvature(d[a : a + 7], 0.1365) for a in range(0, len(d), 7)]
    assert np.array_equal(k, np.concatenate([p[0] for p in parts]))
    assert np.array_equal(phi, np.concatenate([p[1] for p in parts]))


def test_blocks_of_rows_in_the_analysis(small, monkeypatch):
    """The curvature profile, the moving average and the lap rows in blocks equal the
    whole-array computation."""
    _, _, image, result = small
    d = result.distance
    used = d.enabled
    angles = np.radians(np.asarray(image.header.angle_deg)[used])
    disp = d.displacement_m[:, used]
    kk, _ = curvature(disp, image.header.odometer_radius_m, angles)
    moved = np.any(disp != 0.0, axis=1) & (disp.sum(axis=1) != 0.0)
    assert np.array_equal(result.curvature.k, np.where(moved, kk, np.nan), equal_nan=True)
    x = result.curvature.k
    ok = np.isfinite(x)
    c = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    cnt_all = np.concatenate([[0], np.cumsum(ok)])
    lo = np.clip(np.arange(len(x)) - 10, 0, len(x))
    hi = np.clip(np.arange(len(x)) - 10 + 20, 0, len(x))
    cnt = cnt_all[hi] - cnt_all[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.where(cnt > 0, (c[hi] - c[lo]) / cnt, np.nan)
    monkeypatch.setattr(analysis, "ROWS", 7)
    assert np.array_equal(moving_average(x, 20), ref, equal_nan=True)
    prof = curvature_profile(image.header, d, image.records["imu_roll"])
    for name in ("k", "phi_deg", "k_smooth", "k_median", "direction_deg", "strain"):
        assert np.array_equal(getattr(prof, name), getattr(result.curvature, name),
                              equal_nan=True), name
    cntl = d.cntl_m
    for row in result.laps:
        sel = np.flatnonzero(result.lap == row["lap"])
        a, b = sel[0], sel[-1]
        assert row["cntl_m"] == [float(v) for v in cntl[b] - (cntl[a] - d.displacement_m[a])]
    assert len(result.laps) >= 4


def _old_sample_table(result) -> tuple[list[str], np.ndarray, list[str]]:
    """samples.csv's table as the analysis built it whole, before the blocks."""
    d, p, rec = result.distance, result.curvature, result.records
    cols = [("record", np.arange(d.n_samples), "%d"), ("sample_index", d.sample_index, "%d"),
            ("position", d.position, "%d"), ("status", rec["status"], "%d"),
            ("lap", result.lap, "%d"), ("time_s", d.time_s, "%.6f"),
            ("cnts_m", d.cnts_m, "%.6f")]
    cols += [(f"cntl_{'ABCDEFGHIJKLMNOP'[i]}_m", d.cntl_m[:, i], "%.6f")
             for i in range(d.n_odometers)]
    cols += [("k", p.k, "%.6g"), ("k_smooth", p.k_smooth, "%.6g"),
             ("k_median", p.k_median, "%.6g"), ("phi_deg", p.phi_deg, "%.3f"),
             ("direction_deg", p.direction_deg, "%.3f"), ("strain", p.strain, "%.6g"),
             ("roll_deg", rec["imu_roll"], "%.4f"), ("pitch_deg", rec["imu_pitch"], "%.4f"),
             ("yaw_deg", rec["imu_yaw"], "%.4f")]
    if result.robust is not None:
        cols += [("robust_m", result.robust.distance_m, "%.6f"),
                 ("robust_confidence", result.robust.confidence, "%.3f")]
    if result.chainage_m is not None:
        cols.append(("chainage_m", result.chainage_m, "%.6f"))
    if d.truth_m is not None:
        cols.append(("truth_m", d.truth_m, "%.6f"))
    table = np.column_stack([np.asarray(c[1], dtype=np.float64) for c in cols])
    return [c[0] for c in cols], table, [c[2] for c in cols]


@pytest.mark.parametrize("rows", [7, 1 << 16])
def test_samples_csv_in_blocks_is_savetxt_of_the_whole_table(small, tmp_path, monkeypatch,
                                                             rows):
    _, _, _, result = small
    monkeypatch.setattr(analysis, "ROWS", rows)
    names, table, fmts = _old_sample_table(result)
    ref = io.StringIO()
    ref.write(",".join(names) + "\n")
    np.savetxt(ref, table, fmt=fmts, delimiter=",")
    path = analysis.write_samples_csv(result, tmp_path / "samples.csv")
    assert path.read_text() == ref.getvalue()
    n2, t2, f2 = analysis.sample_columns(result)
    assert n2 == names and f2 == fmts and np.array_equal(t2, table, equal_nan=True)


def test_samples_npz_holds_the_table_columns(small, tmp_path):
    _, _, _, result = small
    names, table, _ = _old_sample_table(result)
    path = analysis.write_samples_npz(result, tmp_path / "samples.npz")
    with zipfile.ZipFile(path) as z:
        assert all(i.compress_type == zipfile.ZIP_STORED for i in z.infolist())
    data = np.load(path)
    assert data.files == names
    for j, name in enumerate(names):
        assert np.array_equal(data[name].astype(np.float64), table[:, j], equal_nan=True), name
    assert data["roll_deg"].dtype == np.float32 and data["sample_index"].dtype == np.int64


def test_samples_format_choice(small, tmp_path, monkeypatch):
    image = small[2]
    r = analyze(image, out_dir=tmp_path / "a", plots=False)
    names = {p.name for p in r.files}
    assert {"bends.csv", "bends.json", "samples.csv", "report.json"} <= names
    assert not any(n.startswith("samples") and n != "samples.csv" for n in names)
    monkeypatch.setattr(analysis, "SAMPLES_CSV_MAX_ROWS", image.records.size - 1)
    r = analyze(image, out_dir=tmp_path / "b", plots=False)
    assert "samples.npz" in {p.name for p in r.files}
    assert "samples.npz" in json.loads((tmp_path / "b" / "report.json").read_text())["files"]
    # the centreline's samples follow the table into an NPZ
    names = {p.name for p in r.files}
    assert {"centreline.npz", "centreline.json"} <= names and "centreline.csv" not in names
    assert json.loads((tmp_path / "b" / "centreline.json").read_text())["samples"] is None
    text = json.loads((tmp_path / "a" / "centreline.json").read_text())["samples"]
    assert np.array_equal(np.load(tmp_path / "b" / "centreline.npz")["x_m"], text["x_m"])
    r = analyze(image, out_dir=tmp_path / "c", plots=False, samples="csv")
    assert (tmp_path / "c" / "samples.csv").read_text() == \
        (tmp_path / "a" / "samples.csv").read_text()
    r = analyze(image, out_dir=tmp_path / "d", plots=False, samples="none")
    assert not any(p.name.startswith("samples") for p in r.files)
    with pytest.raises(ValueError) as e:
        analyze(image, samples="parquet")
    assert str(e.value) == "samples must be one of auto, csv, npz, none, not 'parquet'"


def test_read_image_fills_one_array(tmp_path):
    """Every record of every page comes back, in order (a partial last page, gaps in
    sample_index)."""
    h = fmt.SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), 0.1365)
    n = 12 * fmt.records_per_page(h.record.size) + 17
    rec = np.zeros(n, h.record.dtype)
    rec["sample_index"] = np.cumsum(np.random.default_rng(1).integers(1, 3, n))
    rec["long"] = rec["sample_index"][:, None] * 800
    write_image(tmp_path / "x.img", h, rec)
    image = read_image(tmp_path / "x.img")
    assert np.array_equal(image.records, rec)
