"""PNG plots of an analysis (paper Figs. 21-25) and the lazy matplotlib import."""

# Ref: paper Figs. 21-25.

import subprocess
import sys

import numpy as np
from test_host_distance import ELBOW_45, K_ELBOW, synthetic_run

from odoscope.host import plots
from odoscope.host.analysis import analyze
from odoscope.host.reader import DecodeReport, Image

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_MAGIC


def run(truth=True, **kw):
    h, rec, tr = synthetic_run([(1.0, 0.0), (ELBOW_45, K_ELBOW), (1.5, 0.0),
                                (ELBOW_45, K_ELBOW), (1.0, 0.0)], direction_deg=90.0)
    return analyze(Image(h, rec, DecodeReport()), tr if truth else None, **kw)


def test_plot_all_writes_non_empty_pngs(tmp_path):
    result = run()
    files = plots.plot_all(result, tmp_path)
    names = sorted(p.name for p in files)
    assert names == ["attitude.png", "bends.png", "curvature_laps.png",
                     "distance_errors.png", "long_counters.png"]
    assert all(is_png(p) for p in files)


def test_plots_without_truth_skip_the_error_plot(tmp_path):
    files = plots.plot_all(run(truth=False), tmp_path)
    assert "distance_errors.png" not in {p.name for p in files}
    assert all(is_png(p) for p in files)


def test_many_laps_continue_on_further_pages(tmp_path):
    result = run(truth=False, lap_length_m=0.5)
    assert len(result.laps) == 9  # 4.3 m of CntS
    files = plots.plot_curvature_laps(result, tmp_path / "curvature_laps.png",
                                      laps_per_figure=4)
    assert [p.name for p in files] == ["curvature_laps.png", "curvature_laps_2.png",
                                       "curvature_laps_3.png"]
    assert all(is_png(p) for p in files)


def test_progress_reports_every_plot(tmp_path):
    seen = []
    plots.plot_all(run(), tmp_path, progress=lambda stage, f: seen.append((stage, f)))
    assert seen[-1] == ("plots", 1.0)
    assert [f for _, f in seen] == sorted(f for _, f in seen)


def test_envelope_keeps_every_extreme():
    x = np.arange(100_000, dtype=float)
    y = np.zeros_like(x)
    y[12_345] = 14.65
    y[77_777] = -3.0
    y[500] = np.nan
    xe, ye = plots.envelope(x, y, buckets=1000)
    assert len(ye) <= 2 * 1000 + 100
    assert np.nanmax(ye) == 14.65
    assert np.nanmin(ye) == -3.0
    assert np.all(np.diff(xe) > 0)
    short = np.arange(10.0)
    assert plots.envelope(short, short)[1] is not None


def test_host_import_does_not_load_matplotlib():
    code = ("import sys, odoscope.host, odoscope.host.analysis, odoscope.host.plots, "
            "odoscope.host.bends, odoscope.host.distance; "
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('matplotlib', 'amaranth', 'cocotb')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
