"""Accuracy of the 3D centreline (host/centreline.py) against the simulator's truth.

Each run is simulated, recorded by the golden model, written, decoded and analysed with
its truth as ``bench/accuracy.py``'s ``run_one`` does (its :class:`RunSpec`, pipeline
loader and settings). The centreline is integrated from the records' IMU yaw and pitch
(stale samples interpolated) over three distances, to separate the attitude error from
the distance error:

- ``robust``: the bend-corrected, slip-robust distance of the analysis (what
  ``odoscope analyze`` uses);
- ``CntS``: samples x Sd (bend bias and slip in it);
- ``true``: the truth's distance at each sample (only the attitude errors remain: IMU
  noise, the age of the IMU sample a record carries, the integration rule);

and, on open lines, ``robust + anchors``: the robust line held at surveyed points every
``anchor_every_m`` metres of true distance (and at both ends), located on the run's
robust distance where the truth passes them (a reference found exactly by the
alignment).

Figures per run (:class:`Row`): the horizontal, vertical and 3D error (max, at the end,
RMS; the 3D max also in percent of the distance travelled) and, for closed circuits of
several laps, the lap closure: the largest per-lap closure (3D) and its cross-track
and vertical parts (the along-track part holds the distance error).
:func:`measure_run` gives the rows of one run, :func:`section` the markdown section for
``docs/ACCURACY.md``; ``main`` prints it.
"""

# Ref: docs/centreline.md (the centreline, its errors, this benchmark's table).
# Ref: docs/ACCURACY.md (issue 11's goals), bench/accuracy.py (how runs are made).

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy import PAPER_CIRCUIT, RANDOM_LENGTH_M, RunSpec, _pipeline, analyse

from odoscope.host.analysis import AnalysisResult
from odoscope.host.centreline import (
    centreline,
    centreline_errors,
    lap_closure,
)
from odoscope.host.format import Status
from odoscope.host.truth import Truth

__all__ = ["DISTANCES", "Row", "analyse", "measure", "measure_run", "section", "specs"]

COMMAND = "bench/centreline_accuracy.py"
#: The distances the centreline is integrated over (module docstring).
DISTANCES = ("robust", "CntS", "true")
#: Surveyed anchors on open lines: every so many metres of true distance, and the ends.
ANCHOR_EVERY_M = 50.0


@dataclass(frozen=True)
class Row:
    """What one centreline measured (errors: centreline minus truth, metres; NaN where
    not applicable)."""

    run: str
    closed: bool
    distance: str
    anchors: int
    travelled_m: float
    horizontal_max_m: float
    horizontal_end_m: float
    vertical_max_m: float
    vertical_end_m: float
    error_3d_max_m: float
    error_3d_end_m: float
    error_3d_rms_m: float
    error_3d_max_pct: float
    closure_max_m: float
    closure_cross_max_m: float
    closure_vertical_max_m: float
    seconds: float


def _run_name(spec: RunSpec) -> str:
    if spec.circuit == PAPER_CIRCUIT:
        return (f"paper circuit, {spec.laps} laps, slip {spec.slip}, {spec.odometers} "
                f"odometers, seed {spec.seed}")
    return f"{spec.circuit}, slip {spec.slip}, {spec.odometers} odometers"


def _anchors(result: AnalysisResult, truth: Truth, distance: np.ndarray,
             every_m: float) -> np.ndarray:
    """(distance, x, y, z) rows: surveyed points every ``every_m`` of true distance and at
    both ends, placed on ``distance`` where the truth first passes them."""
    true = np.maximum.accumulate(result.distance.truth_m)
    end = float(true[-1])
    at = np.unique(np.concatenate([np.arange(0.0, end, every_m), [end]]))
    s0 = float(truth.distance_m[0])
    td = np.asarray(truth.distance_m, np.float64) - s0
    pos = np.asarray(truth.position_m, np.float64)
    xyz = np.stack([np.interp(at, td, pos[:, j]) for j in range(3)], axis=-1)
    d_at = np.interp(at, np.concatenate([[0.0], true]), np.concatenate([[0.0], distance]))
    keep = np.concatenate([[True], np.diff(d_at) > 0])
    return np.column_stack([d_at, xyz])[keep]


def measure(result: AnalysisResult, truth: Truth, run: str, closed: bool, *,
            anchor_every_m: float | None = None) -> list[Row]:
    """The rows of one analysed run: one per distance of :data:`DISTANCES`, and with
    ``anchor_every_m`` one for the robust distance held at anchors."""
    d = result.distance
    if d.truth_m is None or truth.position_m is None:
        raise ValueError("the run has no truth positions to measure against")
    rec = result.records
    valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    yaw, pitch = rec["imu_yaw"], rec["imu_pitch"]
    sources = {"CntS": d.cnts_m, "true": d.truth_m}
    if result.robust is not None:
        sources["robust"] = result.robust.distance_m
    jobs: list[tuple[str, np.ndarray, np.ndarray | None]] = [
        (k, sources[k], None) for k in DISTANCES if k in sources]
    if anchor_every_m is not None and "robust" in sources:
        jobs.append(("robust + anchors", sources["robust"],
                     _anchors(result, truth, sources["robust"], anchor_every_m)))
    laps = len(np.unique(result.lap)) > 1
    rows = []
    for name, dist, anchors in jobs:
        t0 = time.perf_counter()
        c = centreline(dist, yaw, pitch, valid, anchors=anchors)
        e = centreline_errors(c, truth, d.time_s)
        cl = lap_closure(c, result.lap) if laps else None
        st = e.stats
        nan = float("nan")
        rows.append(Row(
            run=run, closed=closed, distance=name, anchors=len(c.anchors),
            travelled_m=e.travelled_m, horizontal_max_m=st["horizontal"]["max_m"],
            horizontal_end_m=st["horizontal"]["end_m"], vertical_max_m=st["vertical"]["max_m"],
            vertical_end_m=st["vertical"]["end_m"], error_3d_max_m=st["3d"]["max_m"],
            error_3d_end_m=st["3d"]["end_m"], error_3d_rms_m=st["3d"]["rms_m"],
            error_3d_max_pct=st["3d"]["max_pct"] if st["3d"]["max_pct"] is not None else nan,
            closure_max_m=float(np.max(cl.closure_m)) if cl is not None else nan,
            closure_cross_max_m=float(np.max(np.abs(cl.cross_m))) if cl is not None else nan,
            closure_vertical_max_m=(float(np.max(np.abs(cl.vertical_m))) if cl is not None
                                    else nan),
            seconds=time.perf_counter() - t0))
    return rows


def measure_run(spec: RunSpec, anchor_every_m: float | None = ANCHOR_EVERY_M) -> list[Row]:
    """Simulate and analyse ``spec``, then :func:`measure` it (anchors on open lines
    only)."""
    result, truth = analyse(spec)
    closed = _pipeline(spec).closed
    return measure(result, truth, _run_name(spec), closed,
                   anchor_every_m=None if closed else anchor_every_m)


def _f(v: float, fmt: str = ".3f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def section(rows: Sequence[Row], command: str = COMMAND) -> str:
    """The markdown section: per configuration (the run name without its seed) and
    distance, the worst figures over its runs (mean for the end error)."""
    groups: dict[tuple[str, str], list[Row]] = {}
    for r in rows:
        key = (r.run.rsplit(", seed ", 1)[0] if ", seed " in r.run else
               ("random pipelines" + r.run[r.run.index(","):] if r.run.startswith("random:")
                else r.run), r.distance)
        groups.setdefault(key, []).append(r)
    out = ["## Centreline", "",
           f"Measured with `{command}` (docs/centreline.md).",
           "The 3D centreline integrated from the IMU yaw and pitch of every record over",
           "three distances, against the truth's positions at the sample times (the truth",
           "is translated to start where the centreline does; no rotation). Errors in",
           "metres, the worst over the runs (3D end: the mean); 3D max % is of the distance",
           "run; closure: the largest per-lap closure of a closed circuit, its cross-track",
           "and vertical parts (the along-track rest holds the distance error).", "",
           "| configuration | distance | runs | run (m) | horiz. max | vert. max | 3D max | "
           "3D end | 3D max % | closure | cross | vert. |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for (cfg, dist), rs in groups.items():
        def worst(name: str, rs: list[Row] = rs) -> float:
            v = np.array([getattr(r, name) for r in rs], float)
            v = v[np.isfinite(v)]
            return float(np.max(np.abs(v))) if v.size else float("nan")

        end = float(np.mean([r.error_3d_end_m for r in rs]))
        out.append(
            f"| {cfg} | {dist} | {len(rs)} | {np.mean([r.travelled_m for r in rs]):.1f} | "
            f"{_f(worst('horizontal_max_m'))} | {_f(worst('vertical_max_m'))} | "
            f"{_f(worst('error_3d_max_m'))} | {_f(end)} | "
            f"{_f(worst('error_3d_max_pct'), '.2f')} | {_f(worst('closure_max_m'))} | "
            f"{_f(worst('closure_cross_max_m'))} | {_f(worst('closure_vertical_max_m'))} |")
    return "\n".join(out) + "\n"


def specs(seeds: Sequence[int], laps: int, random_seeds: Sequence[int],
          random_length_m: float = RANDOM_LENGTH_M) -> list[RunSpec]:
    """The runs of the section: the paper circuit (3 odometers, slip paper and none) per
    seed, and random pipelines (3 odometers, slip paper)."""
    out = [RunSpec(PAPER_CIRCUIT, laps=laps, odometers=3, slip=slip, seed=s)
           for slip in ("paper", "none") for s in seeds]
    out += [RunSpec(f"random:{s}:{random_length_m:g}", laps=1, odometers=3, slip="paper",
                    seed=s) for s in random_seeds]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds 1..N of the paper circuit")
    p.add_argument("--laps", type=int, default=10, help="laps of the paper circuit")
    p.add_argument("--random", type=int, default=5, help="random pipelines (seeds 1..N)")
    p.add_argument("--workers", type=int, default=2, help="processes (1: this one)")
    p.add_argument("--out", type=Path, default=None, help="write the section to this file")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.laps < 1 or a.random < 0 or a.workers < 1:
        print("centreline_accuracy: error: --seeds, --laps and --workers must be at least 1, "
              "--random at least 0", file=sys.stderr)
        return 2
    runs = specs(range(1, a.seeds + 1), a.laps, range(1, a.random + 1))
    t0 = time.perf_counter()
    if a.workers == 1:
        per_run = [measure_run(s) for s in runs]
    else:
        with ProcessPoolExecutor(max_workers=a.workers) as pool:
            per_run = list(pool.map(measure_run, runs))
    rows = [r for rs in per_run for r in rs]
    args = " ".join(argv if argv is not None else sys.argv[1:])
    text = section(rows, f"{COMMAND} {args}".strip())
    text += f"\n({len(runs)} runs, {time.perf_counter() - t0:.0f} s wall.)\n"
    if a.out is not None:
        a.out.write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
