"""Accuracy of the alignment to references (host/alignment.py) against the simulator's truth.

Each run is simulated, recorded by the golden model, written, decoded and analysed with
its truth exactly as ``bench/accuracy.py`` does (its :class:`RunSpec`, the same
pipeline). References are made from the truth:

- ``markers``: above-ground markers every ``marker_every_m`` metres of true distance,
  located by their passage time (the truth's time at that distance, plus a uniform
  timing error of up to ``time_jitter_s``);
- ``bends``: the truth's elbows as an as-built bend list (start and end chainage,
  angle, direction), ``drop`` of them left out and every chainage moved by a normal
  error of ``perturb_m``;

all chainages offset by ``chainage_offset_m`` (the launch is not at chainage 0). The
run is aligned on CntS and on the bend-corrected distance, and the aligned distance of
every record compared with the truth (plus the offset):

- at references: the aligned distance where the truth passes each reference (marker
  distance, elbow centre), against its true chainage;
- between references: the largest error inside each span between two anchors, in
  percent of the span (issue 11: 0.1 %; spans of at least ``MIN_SPAN_PCT_M``), and in
  metres (all spans);
- beyond the first and last anchor (extrapolated with the end spans' scales).

:func:`measure_run` gives the rows of one run, :func:`section` the markdown section
(``make accuracy`` can call both); ``main`` prints it.
"""

# Ref: docs/alignment.md (the references, the map, this benchmark's table).
# Ref: docs/ACCURACY.md (issue 11's goals), bench/accuracy.py (how runs are made).

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy import PAPER_CIRCUIT, RunSpec, analyse

from odoscope.host.alignment import (
    Alignment,
    AlignParams,
    Reference,
    align_analysis,
    analysis_distance,
)
from odoscope.host.analysis import AnalysisResult
from odoscope.host.truth import Truth

__all__ = ["RefSpec", "Row", "analyse", "measure_alignment", "measure_run", "references",
           "section"]

#: Issue 11's goals.
GOAL_AT_M = 0.05
GOAL_BETWEEN_PCT = 0.1
#: The table's names of the distances aligned (``analysis_distance``'s names).
DISTANCE_NAMES = {"cnts": "CntS", "robust": "bend-corrected", "chainage": "chainage"}
#: Spans shorter than this are left out of the percentage (a few cm of bend-position
#: error is several percent of the 0.4 m between two elbows).
MIN_SPAN_PCT_M = 10.0


@dataclass(frozen=True)
class RefSpec:
    """How references are made from the truth (module doc)."""

    name: str = "markers every 25 m"
    marker_every_m: float | None = 25.0
    bends: bool = False
    drop: int = 3
    perturb_m: float = 0.03
    time_jitter_s: float = 0.01
    chainage_offset_m: float = 1000.0
    seed: int = 0


#: The reference sets of the section.
REFSPECS = (
    RefSpec("markers every 25 m", marker_every_m=25.0),
    RefSpec("as-built bends (3 dropped, 3 cm)", marker_every_m=None, bends=True),
    RefSpec("markers every 50 m + bends", marker_every_m=50.0, bends=True),
)


@dataclass(frozen=True)
class Row:
    """What one alignment measured (errors: aligned minus true, metres)."""

    run: str
    refs: str
    distance: str
    references: int
    anchors: int
    unmatched_references: int
    unmatched_entries: int
    entries: int
    flagged_spans: int
    at_ref_max_m: float
    at_ref_rms_m: float
    between_max_pct: float
    between_max_m: float
    beyond_max_m: float
    unaligned_max_m: float
    seconds: float


def _truth_time(truth: Truth, s_m: np.ndarray) -> np.ndarray:
    """Time at which the truth's distance (from its start) first reaches ``s_m``."""
    d = np.asarray(truth.distance_m, dtype=np.float64) - float(truth.distance_m[0])
    run_max = np.maximum.accumulate(d)
    return np.interp(s_m, run_max, truth.time_s)


def references(truth: Truth, rs: RefSpec) -> tuple[list[Reference], np.ndarray]:
    """The references of ``rs`` for ``truth`` and, for each, the true distance (from the
    truth's start, no offset) at which the measurement is taken (marker: its distance;
    bend: its centre, the point its start and end chainage name)."""
    rng = np.random.default_rng(rs.seed)
    total = truth.total_distance_m
    refs: list[Reference] = []
    true_at: list[float] = []
    if rs.marker_every_m:
        s = np.arange(rs.marker_every_m, total, rs.marker_every_m)
        t = _truth_time(truth, s) + rng.uniform(-rs.time_jitter_s, rs.time_jitter_s, len(s))
        for k, (sk, tk) in enumerate(zip(s, t, strict=True)):
            refs.append(Reference("marker", float(rs.chainage_offset_m + sk),
                                  time_s=float(max(tk, 0.0)), name=f"AGM{k + 1}"))
            true_at.append(float(sk))
    if rs.bends:
        elbows = [f for f in truth.features if f.kind == "elbow"]
        drop = set(rng.choice(len(elbows), size=min(rs.drop, len(elbows)),
                              replace=False).tolist()) if elbows else set()
        for k, e in enumerate(elbows):
            da, db = rng.normal(0.0, rs.perturb_m, 2)
            if k in drop:
                continue
            a = rs.chainage_offset_m + e.start_m + da
            b = max(rs.chainage_offset_m + e.end_m + db, a + 1e-3)
            refs.append(Reference("bend", float(a), end_chainage_m=float(b),
                                  angle_deg=float(e.angle_deg),
                                  direction_deg=float(e.direction_deg % 360.0),
                                  name=f"elbow {k + 1}"))
            true_at.append(0.5 * float(e.start_m + e.end_m))
    return refs, np.array(true_at, dtype=np.float64)


def measure_alignment(result: AnalysisResult, truth: Truth, refs: Sequence[Reference],
                      true_at: np.ndarray, *, distance: str, offset_m: float,
                      params: AlignParams | None = None
                      ) -> tuple[Alignment, dict[str, float]]:
    """Align ``result`` to ``refs`` on ``distance`` and measure it against the truth."""
    d = analysis_distance(result, distance)
    al = align_analysis(result, refs, distance=distance, params=params)
    true = np.asarray(result.distance.truth_m, dtype=np.float64) + offset_m
    t = result.distance.time_s
    err = al.apply(d) - true
    at = al.apply(np.interp(_truth_time(truth, true_at), t, d)) - (true_at + offset_m)
    ay = al.anchor_chainage_m
    between_pct, between_m = math.nan, 0.0
    for a, b in itertools.pairwise(ay):
        inside = (true > a) & (true < b)
        if inside.any():
            worst = float(np.max(np.abs(err[inside])))
            between_m = max(between_m, worst)
            if b - a >= MIN_SPAN_PCT_M:
                pct = 100.0 * worst / (b - a)
                between_pct = pct if math.isnan(between_pct) else max(between_pct, pct)
    beyond = (true < ay[0]) | (true > ay[-1])
    return al, {
        "at_ref_max_m": float(np.max(np.abs(at))) if len(at) else math.nan,
        "at_ref_rms_m": float(np.sqrt(np.mean(at**2))) if len(at) else math.nan,
        "between_max_pct": between_pct, "between_max_m": between_m,
        "beyond_max_m": float(np.max(np.abs(err[beyond]))) if beyond.any() else 0.0,
        "unaligned_max_m": float(np.max(np.abs(d + offset_m - true))),
    }


def _run_name(spec: RunSpec) -> str:
    where = "paper circuit" if spec.circuit == PAPER_CIRCUIT else spec.circuit
    laps = f", {spec.laps} laps" if spec.circuit == PAPER_CIRCUIT else ""
    return f"{where}{laps}, slip {spec.slip}, {spec.odometers} odometers, seed {spec.seed}"


def measure_run(spec: RunSpec, refspecs: Sequence[RefSpec] = REFSPECS,
                distances: Sequence[str] = ("cnts", "robust"),
                params: AlignParams | None = None) -> list[Row]:
    """One :class:`Row` per reference set and distance for the run ``spec``."""
    t0 = time.perf_counter()
    result, truth = analyse(spec)
    rows = []
    for rs in refspecs:
        refs, true_at = references(truth, rs)
        for dname in distances:
            t1 = time.perf_counter()
            al, m = measure_alignment(result, truth, refs, true_at, distance=dname,
                                      offset_m=rs.chainage_offset_m, params=params)
            rows.append(Row(
                run=_run_name(spec), refs=rs.name,
                distance=DISTANCE_NAMES.get(dname, dname),
                references=len(refs), anchors=len(al.anchors),
                unmatched_references=len(al.unmatched_references),
                unmatched_entries=len(al.unmatched_entries), entries=len(al.entries),
                flagged_spans=len(al.flagged_spans), seconds=time.perf_counter() - t1,
                **m))
    del t0
    return rows


def _f(v: float, fmt: str) -> str:
    return "n/a" if not math.isfinite(v) else format(v, fmt)


def section(rows: Sequence[Row], command: str = "bench/alignment_accuracy.py") -> str:
    """The markdown section of these rows (grouped by run configuration without the
    seed: the worst over the seeds)."""
    groups: dict[tuple[str, str, str], list[Row]] = {}
    for r in rows:
        cfg = r.run.rsplit(", seed ", 1)[0]
        if cfg.startswith("random:"):
            cfg = "random pipelines, " + cfg.split(", ", 1)[1]
        groups.setdefault((cfg, r.refs, r.distance), []).append(r)
    lines = [
        "## Alignment to references",
        "",
        f"Command: `{command}`. References from the truth (docs/alignment.md): markers "
        "located by passage time (timing error up to 10 ms), and the elbows as an "
        "as-built bend list with 3 left out and every chainage moved by a normal error "
        "of 3 cm; chainage offset 1000 m. Errors of the aligned distance against the "
        f"truth: at the references (goal {GOAL_AT_M:g} m), the worst inside a span "
        f"between anchors in percent of that span (goal {GOAL_BETWEEN_PCT:g} %; spans of "
        f"{MIN_SPAN_PCT_M:g} m or more; n/a: none that long) and in metres (all spans), "
        "beyond the first / last anchor, and the unaligned distance's worst for "
        "comparison. Worst over the seeds; anchors and unmatched summed.",
        "",
        "| run | references | distance | runs | anchors / references | unmatched run "
        "entries | at refs max (rms) m | between max % | between max m | beyond max m "
        "| unaligned max m |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for (cfg, refs, dist), rs in groups.items():
        def worst(name: str, rs=rs) -> float:
            v = [getattr(r, name) for r in rs if math.isfinite(getattr(r, name))]
            return max(v) if v else math.nan

        lines.append(
            f"| {cfg} | {refs} | {dist} | {len(rs)} | {sum(r.anchors for r in rs)} / "
            f"{sum(r.references for r in rs)} | {sum(r.unmatched_entries for r in rs)} of "
            f"{sum(r.entries for r in rs)} | {_f(worst('at_ref_max_m'), '.3f')} "
            f"({_f(worst('at_ref_rms_m'), '.3f')}) | {_f(worst('between_max_pct'), '.3f')} | "
            f"{_f(worst('between_max_m'), '.3f')} | {_f(worst('beyond_max_m'), '.3f')} | "
            f"{_f(worst('unaligned_max_m'), '.2f')} |")
    return "\n".join(lines) + "\n"


def specs(seeds: Sequence[int], laps: int, random_seeds: Sequence[int]) -> list[RunSpec]:
    """The runs of the section: the paper circuit (slip paper, 3 and 8 odometers) per
    seed, and random pipelines (slip paper, 3 odometers)."""
    out = [RunSpec(PAPER_CIRCUIT, laps=laps, odometers=n, slip="paper", seed=s)
           for n in (3, 8) for s in seeds]
    out += [RunSpec(f"random:{s}", laps=1, odometers=3, slip="paper", seed=s)
            for s in random_seeds]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds 1..N of the paper circuit")
    p.add_argument("--laps", type=int, default=10, help="laps of the paper circuit")
    p.add_argument("--random", type=int, default=3, help="random pipelines (seeds 1..N)")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.laps < 1 or a.random < 0:
        print("alignment_accuracy: error: --seeds and --laps must be at least 1, --random "
              "at least 0", file=sys.stderr)
        return 2
    rows: list[Row] = []
    for spec in specs(range(1, a.seeds + 1), a.laps, range(1, a.random + 1)):
        rows += measure_run(spec)
    args = " ".join(argv if argv is not None else sys.argv[1:])
    print(section(rows, f"bench/alignment_accuracy.py {args}".strip()), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
