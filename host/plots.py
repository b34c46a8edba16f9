"""PNG plots of an analysis, after the paper's Figs. 21-25.

matplotlib is imported here only, inside the functions, and used through its
object-oriented API on the Agg canvas (no pyplot, no global backend switch), so
importing :mod:`odoscope.host` never loads it and plotting works without a display.

Long traces are reduced for drawing to a min/max envelope of a few thousand buckets,
which keeps every spike visible; the data written to the tables are never reduced.
"""

# Ref: paper Fig. 21 (yaw and roll), Fig. 22 (CntL of each odometer against CntS, all
#      laps), Fig. 23 (one lap), Fig. 24 (curvature of one lap), Fig. 25 (20-point moving
#      average against the ideal curvature), Fig. 18 (ideal curvature of one lap).

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .analysis import AnalysisResult
    from .bends import Bend

__all__ = [
    "envelope",
    "plot_all",
    "plot_attitude",
    "plot_bends",
    "plot_curvature_laps",
    "plot_distance_errors",
    "plot_long_counters",
]

LETTERS = "ABCDEFGHIJKLMNOP"
MAX_BUCKETS = 4000


def _figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    fig.savefig(path, format="png")
    return path


def _finish(fig: Figure, ax, path: str | Path, xlabel: str, ylabel: str, title: str,
            legend_loc: str, title_pad: float | None = None) -> Path:
    """Label and grid a single-axes figure, add its legend if it has entries, save it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, pad=title_pad)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc=legend_loc, fontsize=8)
    return _save(fig, path)


def envelope(x: np.ndarray, y: np.ndarray, buckets: int = MAX_BUCKETS
             ) -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` reduced to the minimum and maximum of ``y`` in each of ``buckets``
    consecutive groups of samples (unchanged when short enough), in sample order."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(y)
    if n <= 2 * buckets:
        return x, y
    size = -(-n // buckets)
    nb = n // size
    body = y[: nb * size].reshape(nb, size)
    hi = np.argmax(np.where(np.isnan(body), -np.inf, body), axis=1)
    lo = np.argmin(np.where(np.isnan(body), np.inf, body), axis=1)
    base = np.arange(nb) * size
    idx = np.unique(np.concatenate([base + lo, base + hi, np.arange(nb * size, n)]))
    return x[idx], y[idx]


def plot_long_counters(result: AnalysisResult, path: str | Path) -> Path:
    """Fig. 22: CntL of every odometer against CntS over the whole run, with CntS itself
    (the line y = x) for reference and the lap starts."""
    d = result.distance
    fig = _figure(9, 5.5)
    ax = fig.add_subplot()
    for i in range(d.n_odometers):
        label = f"CntL {LETTERS[i]}: {d.cntl_total_m[i]:.2f} m"
        if not d.enabled[i]:
            label += " (disabled)"
        ax.plot(*envelope(d.cnts_m, d.cntl_column(i)), lw=1.2, label=label)
    ax.plot(*envelope(d.cnts_m, d.cnts_m), "k--", lw=0.8, label=f"CntS: {d.cnts_total_m:.2f} m")
    if d.errors is not None:
        ax.axhline(d.errors.truth_total_m, color="grey", lw=0.6, ls=":",
                   label=f"truth: {d.errors.truth_total_m:.2f} m")
    _lap_lines(ax, result)
    return _finish(fig, ax, path, "CntS = samples x Sd (m)", "long counter CntL (m)",
                   "Long counters against distance sampling (all laps)", "upper left")


def _lap_lines(ax, result: AnalysisResult) -> None:
    if result.lap_source == "none" or not len(result.lap):
        return
    for row in result.laps[1:]:
        ax.axvline(row["start_m"], color="grey", lw=0.5, alpha=0.5)


def _shade_bends(ax, bends: list[Bend], lo: float, hi: float, cnts_m: np.ndarray,
                 label: bool = True) -> None:
    """Shade every bend on a CntS axis: from the CntS before its first record to that of
    its last (the bend list's own positions are on the analysis' chainage)."""
    for b in bends:
        a = float(cnts_m[b.first - 1]) if b.first > 0 else 0.0
        e = float(cnts_m[b.last])
        if e < lo or a > hi:
            continue
        ax.axvspan(a, e, color="tab:green", alpha=0.15, lw=0)
        if label:
            ax.annotate(f"{b.number}", (0.5 * (a + e), 1.0),
                        xycoords=("data", "axes fraction"), ha="center", va="bottom",
                        fontsize=6, color="tab:green")


def plot_curvature_laps(result: AnalysisResult, path: str | Path, *,
                        laps_per_figure: int = 10) -> list[Path]:
    """Figs. 24-25, one panel per lap: raw K, the moving average (paper: 20 samples),
    the running median of the bend detector, the ideal curvature from the truth when
    known, and the detected bends shaded. More than ``laps_per_figure`` laps continue
    on further files ``<stem>_2.png``, ``<stem>_3.png``..."""
    path = Path(path)
    d, p = result.distance, result.curvature
    laps = [row["lap"] for row in result.laps] or [0]
    pages = [laps[i : i + laps_per_figure] for i in range(0, len(laps), laps_per_figure)]
    out = []
    ds = d.ds_m  # computed on access: once
    for page_no, page in enumerate(pages):
        rows = len(page)
        fig = _figure(10, 1.9 * rows + 0.8)
        axes = fig.subplots(rows, 1, squeeze=False)[:, 0]
        for ax, lap in zip(axes, page, strict=True):
            sel = np.flatnonzero(result.lap == lap)
            if len(sel):
                s = d.cnts_m[sel]
                lo, hi = float(s.min() - ds[sel[0]]), float(s.max())
                ax.plot(*envelope(s, p.k[sel]), color="tab:blue", lw=0.5, alpha=0.45,
                        label="K raw")
                ax.plot(*envelope(s, p.k_smooth[sel]), color="tab:blue", lw=1.1,
                        label=f"K moving average ({p.smooth_window})")
                ax.plot(*envelope(s, p.k_median[sel]), color="tab:orange", lw=1.0,
                        label=f"K running median ({p.median_window})")
                if result.ideal is not None:
                    xs, ks = result.ideal
                    w = (xs >= lo) & (xs <= hi)
                    ax.plot(*envelope(xs[w], ks[w]), color="tab:red", lw=1.2,
                            label="ideal (truth)")
                _shade_bends(ax, result.bends_in_lap(lap), lo, hi, result.distance.cnts_m)
                ax.set_xlim(lo, hi)
            ax.set_ylabel(f"lap {lap}\nK (1/m)")
            ax.grid(alpha=0.3)
        if axes[0].get_legend_handles_labels()[0]:
            axes[0].legend(loc="upper right", fontsize=7, ncols=2)
        axes[0].set_title("Curvature per lap")
        axes[-1].set_xlabel("CntS (m)")
        target = path if page_no == 0 else path.with_name(f"{path.stem}_{page_no + 1}.png")
        out.append(_save(fig, target))
    return out


def plot_attitude(result: AnalysisResult, path: str | Path) -> Path:
    """Fig. 21: IMU yaw, pitch and roll against CntS (stale IMU samples left out; yaw
    and roll unwrapped, so laps and roll turns accumulate)."""
    d, rec = result.distance, result.records
    from .format import Status

    valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    fig = _figure(9, 6)
    axes = fig.subplots(3, 1, sharex=True)
    for ax, name in zip(axes, ("yaw", "pitch", "roll"), strict=True):
        y = np.full(d.n_samples, np.nan)
        if valid.any():
            raw = rec[f"imu_{name}"][valid].astype(np.float64)
            y[valid] = raw if name == "pitch" else np.unwrap(raw, period=360.0)
        ax.plot(*envelope(d.cnts_m, y), lw=0.8)
        ax.set_ylabel(f"{name} (deg)" if name == "pitch" else f"{name}, unwrapped (deg)")
        ax.grid(alpha=0.3)
        _lap_lines(ax, result)
    axes[0].set_title("IMU attitude")
    axes[-1].set_xlabel("CntS (m)")
    return _save(fig, path)


def plot_bends(result: AnalysisResult, path: str | Path) -> Path:
    """The bend list over the curvature trace of the whole run: raw K, its running
    median, the detection threshold and every detected bend (numbered)."""
    d, p = result.distance, result.curvature
    fig = _figure(12, 4.5)
    ax = fig.add_subplot()
    ax.plot(*envelope(d.cnts_m, p.k), color="tab:blue", lw=0.4, alpha=0.4, label="K raw")
    ax.plot(*envelope(d.cnts_m, p.k_median), color="tab:orange", lw=0.9,
            label=f"K running median ({p.median_window})")
    thr = result.params.get("bend", {}).get("threshold")
    if thr is not None:
        ax.axhline(thr, color="k", lw=0.6, ls="--", label=f"threshold {thr:g} 1/m")
    if d.n_samples:
        _shade_bends(ax, result.bends, float(d.cnts_m.min()), float(d.cnts_m.max()),
                     d.cnts_m, label=len(result.bends) <= 40)
    if result.bends:
        c = d.cnts_m
        ax.plot([0.5 * ((float(c[b.first - 1]) if b.first > 0 else 0.0) + float(c[b.last]))
                 for b in result.bends], [b.mean_curvature for b in result.bends],
                "v", color="tab:green", ms=5, label="bend: mean K")
    _lap_lines(ax, result)
    return _finish(fig, ax, path, "CntS (m)", "K (1/m)", f"Detected bends: {len(result.bends)}",
                   "upper right", title_pad=12)


def plot_distance_errors(result: AnalysisResult, path: str | Path) -> Path:
    """CntS and each CntL minus the true distance, against the true distance (needs
    truth)."""
    d = result.distance
    if d.errors is None or d.truth_m is None:
        raise ValueError("distance errors need the truth")
    fig = _figure(9, 4.5)
    ax = fig.add_subplot()
    for i in range(d.n_odometers):
        ax.plot(*envelope(d.truth_m, d.errors.cntl_error_column(i)), lw=1.0,
                label=f"CntL {LETTERS[i]} ({d.errors.cntl_error_pct[i]:+.2f} %)")
    ax.plot(*envelope(d.truth_m, d.errors.cnts_error_m), "k", lw=1.4,
            label=f"CntS ({d.errors.cnts_error_pct:+.2f} %)")
    chain = result.chainage_m
    if chain is not None and len(chain) == len(d.truth_m) and len(chain):
        total = float(d.truth_m[-1])
        pct = 100.0 * (float(chain[-1]) - total) / total if total > 0 else float("nan")
        ax.plot(*envelope(d.truth_m, chain - d.truth_m), color="tab:purple", lw=1.4,
                label=f"chainage, {result.chainage_source} ({pct:+.2f} %)")
    ax.axhline(0.0, color="grey", lw=0.6)
    return _finish(fig, ax, path, "true centreline distance (m)", "measured - true (m)",
                   "Distance errors against the truth", "lower left")


def plot_all(result: AnalysisResult, out_dir: str | Path,
             progress: Callable[[str, float], None] | None = None) -> list[Path]:
    """Every plot of ``result`` into ``out_dir``: ``long_counters.png``,
    ``curvature_laps.png`` (and continuation pages), ``attitude.png``, ``bends.png``
    and, with truth, ``distance_errors.png``. ``progress(stage, fraction)`` reports
    the fraction of the plots done."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tick = progress or (lambda stage, fraction: None)
    jobs: list[tuple[str, Callable[[], list[Path]]]] = [
        ("plot long counters", lambda: [plot_long_counters(result, out / "long_counters.png")]),
        ("plot curvature", lambda: plot_curvature_laps(result, out / "curvature_laps.png")),
        ("plot attitude", lambda: [plot_attitude(result, out / "attitude.png")]),
        ("plot bends", lambda: [plot_bends(result, out / "bends.png")]),
    ]
    if result.distance.errors is not None:
        jobs.append(("plot distance errors",
                     lambda: [plot_distance_errors(result, out / "distance_errors.png")]))
    files: list[Path] = []
    for i, (stage, job) in enumerate(jobs):
        tick(stage, i / len(jobs))
        files.extend(job())
    tick("plots", 1.0)
    return files
