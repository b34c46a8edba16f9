"""The creep scale from bends (host/creep_scale.py) against the simulator's truth.

Every run is simulated, recorded by the golden model, written, decoded and analysed as
``bench/accuracy.py`` does (its ``RunSpec``, the same calls), then
:func:`odoscope.host.creep_scale.creep_scale` is applied to the analysis. Per run:
the bend-corrected distance's error before (``result.robust``), the bridged distance's
(scale 1), and the corrected distance's with and without bridging; the scale, its
uncertainty, the bends used; and, from the truth, the scale the method aims at: the
bridged distance over the true distance.

``python bench/creep_accuracy.py [--out FILE] [--workers 2] [--seeds 1,2,3,4,5]
[--random-seeds 1-20]`` prints (or writes) the markdown section of docs/creep.md;
``--diagnose`` prints the per-bend figures of docs/creep.md instead.
:func:`measure_run` and :func:`section` are for reuse (the coordinator's accuracy table).
"""

# Ref: docs/creep.md (the section this script writes), docs/ACCURACY.md (the distance
# Ref:   goals of issue 11), docs/simulator.md (slip presets, random pipelines).

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy import PAPER_CIRCUIT, RANDOM_LENGTH_M, RunSpec, analysed

from odoscope.host.analysis import AnalysisResult
from odoscope.host.creep_scale import CreepScale, creep_scale
from odoscope.sim.slip import PAPER, SlipModel

__all__ = ["CREEP_ONLY", "CreepRow", "analyse", "configurations", "diagnose", "measure_run",
           "section"]

#: The paper preset's creep alone (no bounces, no features): the case the method models.
CREEP_ONLY = SlipModel(name="creep", creep=PAPER.creep, creep_spread=PAPER.creep_spread,
                       creep_wavelength_m=PAPER.creep_wavelength_m)


@dataclass(frozen=True)
class CreepRow:
    """One run's figures (errors: measured minus true, percent of the true distance).

    ``robust_pct``: the analysis' bend-corrected distance; ``bridged_pct``: the bridged
    distance before the scale; ``corrected_pct``: after it; ``unbridged_pct``: the scale
    measured and applied without bridging; ``scale``, ``uncertainty``: the global scale
    and its 1-sigma; ``target_scale``: the bridged distance over the true distance
    (the scale that would make the corrected distance exact); ``bends``, ``used``:
    bends given and used; ``flag``: the estimator's flag (None when it measured)."""

    spec: RunSpec
    truth_m: float
    robust_pct: float
    bridged_pct: float
    corrected_pct: float
    unbridged_pct: float
    scale: float
    uncertainty: float
    target_scale: float
    bends: int
    used: int
    flag: str | None
    seconds: float


def analyse(spec: RunSpec) -> tuple[AnalysisResult, object]:
    """Simulate, record, write, decode and analyse ``spec`` as bench/accuracy.py's
    ``run_one`` does; (analysis, run). ``spec.slip == "creep"`` is :data:`CREEP_ONLY`."""
    _, run, result = analysed(spec, slip=CREEP_ONLY if spec.slip == "creep" else None)
    return result, run


def _pct(v: float, ref: float) -> float:
    return 100.0 * (v - ref) / ref if ref else float("nan")


def measure_run(spec: RunSpec, **settings: object) -> CreepRow:
    """The :class:`CreepRow` of one run (``settings`` go to
    :func:`~odoscope.host.creep_scale.creep_scale`)."""
    t0 = time.perf_counter()
    result, _ = analyse(spec)
    if result.robust is None or result.robust_errors is None:
        raise ValueError("the run has no robust distance to correct")
    truth = result.robust_errors.truth_total_m
    cs: CreepScale = creep_scale(result, **settings)
    plain = creep_scale(result, **{**settings, "bridge": False})
    bridged_total = float(np.sum(cs.ds_m * cs.scale))
    target = bridged_total / truth
    return CreepRow(
        spec=spec, truth_m=truth, robust_pct=result.robust_errors.error_pct,
        bridged_pct=_pct(bridged_total, truth), corrected_pct=_pct(cs.total_m, truth),
        unbridged_pct=_pct(plain.total_m, truth), scale=cs.global_scale,
        uncertainty=cs.uncertainty, target_scale=target, bends=len(cs.bends),
        used=cs.n_used, flag=cs.flag, seconds=time.perf_counter() - t0)


def configurations(seeds: Sequence[int] = (1, 2, 3, 4, 5), laps: int = 10,
                   random_seeds: Sequence[int] = tuple(range(1, 21))
                   ) -> dict[str, list[RunSpec]]:
    """Name -> runs: the paper circuit with slip paper, none and the creep alone at 3
    and 8 odometers; random pipelines (one pass of 150 m) with slip paper."""
    out: dict[str, list[RunSpec]] = {}
    for slip in ("paper", "none", "creep"):
        for n in (3, 8):
            out[f"paper circuit, slip {slip}, {n} odometers"] = [
                RunSpec(PAPER_CIRCUIT, laps, n, slip, s, 10.0) for s in seeds]
    for n in (3, 8):
        out[f"random pipelines, slip paper, {n} odometers"] = [
            RunSpec(f"random:{s}:{RANDOM_LENGTH_M:g}", 1, n, "paper", s, 10.0)
            for s in random_seeds]
    return out


def _cell(x: np.ndarray, fmt: str = "+.3f") -> str:
    x = x[np.isfinite(x)]
    if not x.size:
        return "-"
    worst = x[np.argmax(np.abs(x))]
    return f"{x.mean():{fmt}} ({worst:{fmt}})"


def section(rows: Sequence[CreepRow], names: dict[str, list[RunSpec]] | None = None,
            *, command: str | None = None) -> str:
    """The markdown table of the runs, grouped by configuration (``names``: name ->
    specs; default: grouped by circuit kind, slip and odometers)."""
    groups: dict[str, list[CreepRow]] = {}
    if names is not None:
        index = {spec: name for name, specs in names.items() for spec in specs}
        for r in rows:
            groups.setdefault(index.get(r.spec, str(r.spec)), []).append(r)
    else:
        for r in rows:
            kind = "random pipelines" if r.spec.circuit.startswith("random") else \
                "paper circuit"
            groups.setdefault(f"{kind}, slip {r.spec.slip}, {r.spec.odometers} odometers",
                              []).append(r)
    lines = []
    if command:
        lines += [f"Command: `{command}`.", ""]
    lines += [
        "Distance error at the end of the run, percent of the true distance: mean over "
        "the runs (the worst in brackets). Before: the analysis' bend-corrected distance "
        "(`result.robust`); bridged: with the slip runs bridged from the speed, scale 1; "
        "corrected: bridged and divided by the creep scale; unbridged: the scale measured "
        "and applied without bridging. Scale: the global scale found (mean over the runs) "
        "against the target, the bridged distance over the true distance; "
        "uncertainty: the estimator's own 1-sigma (mean); bends: used of detected "
        "(totals); flagged: runs left at scale 1.",
        "",
        "| configuration | runs | before % | bridged % | corrected % | unbridged % | "
        "scale (target) | uncertainty | bends used | flagged |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, rs in groups.items():
        def col(attr: str, rs: list[CreepRow] = rs) -> np.ndarray:
            return np.array([getattr(r, attr) for r in rs], dtype=float)
        flagged = sum(1 for r in rs if r.flag is not None)
        measured = [r for r in rs if r.flag is None]
        sc = np.array([r.scale for r in measured], float)
        tg = np.array([r.target_scale for r in measured], float)
        un = np.array([r.uncertainty for r in measured], float)
        scale = f"{sc.mean():.4f} ({tg.mean():.4f})" if len(sc) else "-"
        unc = f"{100 * un.mean():.2f} %" if len(un) else "-"
        lines.append(
            f"| {name} | {len(rs)} | {_cell(col('robust_pct'))} | {_cell(col('bridged_pct'))}"
            f" | {_cell(col('corrected_pct'))} | {_cell(col('unbridged_pct'))} | {scale} | "
            f"{unc} | {sum(r.used for r in rs)} of {sum(r.bends for r in rs)} | "
            f"{flagged} |")
    return "\n".join(lines) + "\n"


def diagnose(spec: RunSpec) -> dict[str, float]:
    """Per-bend figures of one run: the built method's per-bend scales (mean, standard
    deviation, bends used) beside the first idea's, the odometer angle over the IMU
    turn (the magnitude of the summed curvature vector ``k |ds| (cos, sin)(phi + roll)``
    of the robust fit over the bend and ``guard`` samples each side, against the same
    :func:`~odoscope.host.creep_scale.heading_vectors` turn), and the share of clean
    steps inside the detected bends."""
    from odoscope.host.creep_scale import clean_steps, heading_vectors

    result, _ = analyse(spec)
    rb = result.robust
    if rb is None:
        raise ValueError("the run has no robust distance")
    cs = creep_scale(result)
    used = np.array([b.scale for b in cs.bends if b.status == "used"])
    rec = result.records
    u = heading_vectors(rec["imu_yaw"], rec["imu_pitch"])
    roll = np.radians(rec["imu_roll"].astype(np.float64))
    ds = np.abs(rb.ds_m)
    k = np.nan_to_num(rb.k)
    ph = np.nan_to_num(rb.phi) + roll
    cv = np.vstack([[0.0, 0.0], np.cumsum(np.column_stack([k * ds * np.cos(ph),
                                                           k * ds * np.sin(ph)]), axis=0)])
    clean = clean_steps(result)
    ratios, inside = [], []
    g, w = 15, 30
    bends = result.bends
    for i, b in enumerate(bends):
        lo = max(bends[i - 1].last + 1 + g if i else 0, b.first - g - w)
        hi = min(bends[i + 1].first - g if i + 1 < len(bends) else len(ds), b.last + 1 + g + w)
        if b.first - g - lo < 3 or hi - (b.last + 1 + g) < 3:
            continue
        h0 = u[lo:b.first - g].sum(axis=0)
        h1 = u[b.last + 1 + g:hi].sum(axis=0)
        turn = math.acos(float(np.clip(h0 @ h1 / np.linalg.norm(h0) / np.linalg.norm(h1),
                                       -1.0, 1.0)))
        m0, m1 = (lo + b.first - g) // 2, (b.last + 1 + g + hi) // 2
        ratios.append(float(np.linalg.norm(cv[m1] - cv[m0])) / turn)
        inside.append(clean[b.first:b.last + 1].mean())
    r = np.array(ratios)
    return {"bends": len(bends), "scale_mean": float(used.mean()) if used.size else math.nan,
            "scale_std": float(used.std()) if used.size else math.nan,
            "used": int(used.size), "angle_ratio_mean": float(r.mean()),
            "angle_ratio_std": float(r.std()),
            "clean_in_bends": float(np.mean(inside)) if inside else math.nan}


def _one(spec: RunSpec) -> CreepRow:
    return measure_run(spec)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="write the section here (default: stdout)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--random-seeds", default="1-20", help="'A-B' or comma-separated; "
                    "'' for none")
    ap.add_argument("--diagnose", action="store_true",
                    help="per-bend figures of one run per configuration (the first seed) "
                    "instead of the table")
    a = ap.parse_args(argv)
    try:
        seeds = [int(x) for x in a.seeds.split(",") if x]
        if "-" in a.random_seeds:
            lo, hi = (int(x) for x in a.random_seeds.split("-"))
            rseeds = list(range(lo, hi + 1))
        else:
            rseeds = [int(x) for x in a.random_seeds.split(",") if x]
    except ValueError:
        print("error: seeds must be integers", file=sys.stderr)
        return 2
    if a.workers < 1 or a.laps < 1:
        print("error: --workers and --laps must be positive", file=sys.stderr)
        return 2
    names = configurations(seeds, a.laps, rseeds)
    if a.diagnose:
        print("| configuration | bends | used | per-bend scale mean (std) | odometer angle "
              "/ IMU turn mean (std) | clean steps in bends |")
        print("| --- | ---: | ---: | ---: | ---: | ---: |")
        for name, specs in names.items():
            if specs and not specs[0].circuit.startswith("random"):
                d = diagnose(specs[0])
                print(f"| {name}, seed {specs[0].seed} | {d['bends']} | {d['used']} | "
                      f"{d['scale_mean']:.4f} ({100 * d['scale_std']:.2f} %) | "
                      f"{d['angle_ratio_mean']:.4f} ({100 * d['angle_ratio_std']:.2f} %) | "
                      f"{100 * d['clean_in_bends']:.0f} % |", flush=True)
        return 0
    specs = [s for ss in names.values() for s in ss]
    t0 = time.perf_counter()
    if a.workers == 1:
        rows = [_one(s) for s in specs]
    else:
        with ProcessPoolExecutor(max_workers=a.workers) as pool:
            rows = list(pool.map(_one, specs))
    wall = time.perf_counter() - t0
    cmd = "python bench/creep_accuracy.py" + "".join(f" {x}" for x in (argv or sys.argv[1:]))
    text = section(rows, names, command=cmd)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    text += (f"\n{len(rows)} runs in {wall:.0f} s with {a.workers} worker processes on "
             f"{os.cpu_count()} cores ({platform.python_version()}, numpy "
             f"{np.__version__}), {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, load {load}.\n")
    if a.out:
        a.out.write_text(text)
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
