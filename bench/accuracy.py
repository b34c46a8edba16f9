"""Accuracy of the host analysis against the simulator's truth: issue 11's table.

Run by ``make accuracy`` (``bench/accuracy.py --out docs/ACCURACY.md``). Every run goes
through the model engine exactly as ``odoscope simulate --engine model`` records it
(:func:`odoscope.sim.pig.simulate_run`, the golden model :func:`odoscope.sim.golden.run`,
:func:`odoscope.host.image.write_image`), is decoded by
:func:`odoscope.host.reader.read_image` and analysed by
:func:`odoscope.host.analysis.analyze` with the run's truth (kept in memory: the
truth file the CLI would write holds the same arrays), as ``odoscope analyze`` does.
The figures are those of the analysis' own outputs:

- distance: CntS and the best CntL at the last sample against the true centreline
  distance (:class:`odoscope.host.distance.DistanceErrors`);
- bends: :func:`odoscope.host.bends.detect_bends`' list paired with the truth's elbows
  by :func:`odoscope.host.bends.match_bends` (the analysis' default tolerance): angle
  (odometers, and the IMU heading change ``imu_turn_deg``), radius, direction, start
  and end, hits, misses and false alarms.

The same functions measure any later estimator: :func:`run_one` gives the
:class:`RunMetrics` of one run, :func:`summarise` the figures of a configuration,
:func:`render` the document.
"""

# Ref: docs/ACCURACY.md (the table this script writes; issue 11's goals).
# Ref: docs/analysis.md (the estimators measured), docs/simulator.md (the model engine,
# Ref:   slip presets, truth), docs/paper-models.md (curvature model, CntS trigger).
# Ref: paper sec. 3 (10 laps of the test circuit: CntS -1.38 %, best CntL -15.67 %).

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from odoscope.host.analysis import AnalysisResult, analyze
from odoscope.host.bends import BendParams
from odoscope.host.image import write_image
from odoscope.host.reader import read_image
from odoscope.sim import golden
from odoscope.sim.pig import ODOMETER_RADIUS_M, simulate_run
from odoscope.sim.pipeline import Pipeline, load_pipeline
from odoscope.sim.slip import PAPER

__all__ = [
    "GOALS",
    "RunMetrics",
    "RunSpec",
    "Summary",
    "configurations",
    "elbow_classes",
    "measure",
    "random_available",
    "render",
    "run_all",
    "run_one",
    "summarise",
]

PAPER_CIRCUIT = "paper-test-circuit"
#: Field bends: radius between these multiples of D (the nominal size, NPS x 25.4 mm, as
#: the random pipelines count it; the OD for other pipes), angle at least this.
FIELD_RADIUS_D = (20.0, 40.0)
FIELD_MIN_ANGLE_DEG = 5.0
#: Two elbows are "opposite, no spool" when no more than this much straight lies between
#: them and their directions differ by 180 deg within the tolerance.
SPOOL_MAX_M = 1e-6
OPPOSITE_TOL_DEG = 1.0
#: Directions further off than this count as wrong (issue 11's table).
DIRECTION_WRONG_DEG = 30.0
#: Length of the random pipelines (metres; one pass, open line).
RANDOM_LENGTH_M = 150.0
#: The analysis' bend detector settings (the defaults ``analyze`` uses).
BP = BendParams()


@dataclass(frozen=True)
class RunSpec:
    """One simulated run: ``circuit`` is what ``odoscope simulate --circuit`` takes (a
    built-in name, a pipeline file, ``random:SEED:LENGTH_M``)."""

    circuit: str = PAPER_CIRCUIT
    laps: int = 10
    odometers: int = 3
    slip: str = "paper"
    seed: int = 1
    sampling_mm: float = 10.0


@dataclass
class RunMetrics:
    """What one run measured. Errors are measured minus true.

    - ``truth_m``: true centreline distance; ``cnts_error_pct``, ``best_cntl_error_pct``:
      CntS and the best long counter at the last sample, percent of ``truth_m``;
      ``robust_error_pct``: the bend-corrected, slip-robust distance of the analysis
      (host/robust_distance.py), NaN when the analysis has none.
    - per truth elbow (E,): ``elbow_angle_deg``, ``elbow_radius_m``, ``elbow_found``
      (paired with a detected bend), ``elbow_field``, ``elbow_opposite`` and
      ``elbow_kind`` (:func:`elbow_classes`).
    - per pair (P,): ``angle_err_deg`` (odometers), ``imu_angle_err_deg`` (IMU heading
      change, NaN where the bend has none), ``radius_err_m``, ``radius_true_m``,
      ``direction_err_deg`` (wrapped to [-180, 180), NaN where unknown),
      ``start_err_m``/``end_err_m`` (the truth at the detected bend's edges against the
      elbow's, as :class:`~odoscope.host.bends.BendMatch` gives them),
      ``chainage_start_err_m``/``chainage_end_err_m`` (the bend list's CntS positions
      against the elbow's true positions).
    - ``false_alarms``: detected bends paired with no elbow; ``seconds``: wall time.
    """

    spec: RunSpec
    truth_m: float
    cnts_error_pct: float
    best_cntl_error_pct: float
    robust_error_pct: float
    elbow_angle_deg: np.ndarray
    elbow_radius_m: np.ndarray
    elbow_found: np.ndarray
    elbow_field: np.ndarray
    elbow_opposite: np.ndarray
    elbow_kind: np.ndarray
    angle_err_deg: np.ndarray
    imu_angle_err_deg: np.ndarray
    radius_err_m: np.ndarray
    radius_true_m: np.ndarray
    direction_err_deg: np.ndarray
    start_err_m: np.ndarray
    end_err_m: np.ndarray
    chainage_start_err_m: np.ndarray
    chainage_end_err_m: np.ndarray
    false_alarms: int
    seconds: float = 0.0

    @property
    def elbows(self) -> int:
        return len(self.elbow_found)

    @property
    def hits(self) -> int:
        return int(np.count_nonzero(self.elbow_found))


def random_available() -> bool:
    """True when :mod:`odoscope.sim.random_pipeline` can be imported."""
    try:
        from odoscope.sim import random_pipeline  # noqa: F401
    except ImportError:
        return False
    return True


def _pipeline(spec: RunSpec) -> Pipeline:
    return load_pipeline(spec.circuit)


def _diameter_and_kinds(pipeline: Pipeline) -> tuple[float, list[str]]:
    """D for the radii and the bend group of every elbow ("bend" when unknown)."""
    n = len(pipeline.elbows)
    od = float(pipeline.outer_diameter_m)
    try:
        from odoscope.sim.random_pipeline import bend_table, nominal_diameter_m
    except ImportError:
        return od, ["bend"] * n
    return float(nominal_diameter_m(od)) if od > 0 else 0.0, \
        [b.kind for b in bend_table(pipeline)]


def elbow_classes(pipeline: Pipeline) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(field, opposite, kind) of every elbow of ``pipeline``, in order.

    ``field``: radius within :data:`FIELD_RADIUS_D` times D (the nominal size of a
    B36.10M pipe, else the OD) and angle at least :data:`FIELD_MIN_ANGLE_DEG`.
    ``opposite``: joined to its previous or next elbow with at most
    :data:`SPOOL_MAX_M` of straight between them (no spool) and a direction 180 deg
    away (within :data:`OPPOSITE_TOL_DEG`); around the closing joint too when the
    pipeline is closed. ``kind``: the bend group of
    :func:`odoscope.sim.random_pipeline.bend_table` ("bend" for other pipelines, or
    without that module)."""
    secs = pipeline.sections
    idx = [i for i, s in enumerate(secs) if s.kind == "elbow"]
    d_m, kinds = _diameter_and_kinds(pipeline)
    d_m = d_m if math.isfinite(d_m) else 0.0
    fld = np.array([d_m > 0 and FIELD_RADIUS_D[0] * d_m <= secs[i].radius_m
                    <= FIELD_RADIUS_D[1] * d_m and secs[i].angle_deg >= FIELD_MIN_ANGLE_DEG
                    for i in idx], dtype=bool)
    opp = np.zeros(len(idx), dtype=bool)
    n = len(idx)
    pairs = list(range(n - 1)) + ([n - 1] if pipeline.closed and n > 1 else [])
    for k in pairs:
        a, b = idx[k], idx[(k + 1) % n]
        between = (range(a + 1, b) if b > a else
                   list(range(a + 1, len(secs))) + list(range(0, b)))
        spool = sum(secs[j].length_m for j in between)
        turn = (secs[b].direction_deg - secs[a].direction_deg) % 360.0
        if spool <= SPOOL_MAX_M and abs(turn - 180.0) <= OPPOSITE_TOL_DEG:
            opp[k] = opp[(k + 1) % n] = True
    return fld, opp, np.array(kinds, dtype=object)


def measure(result: AnalysisResult, pipeline: Pipeline, spec: RunSpec,
            seconds: float = 0.0) -> RunMetrics:
    """The :class:`RunMetrics` of an analysis made with the run's truth."""
    err = result.distance.errors
    match = result.match
    if err is None or match is None:
        raise ValueError("the analysis has no truth to measure against")
    fld, opp, kinds = elbow_classes(pipeline)
    n_pipe = len(fld)
    elbows = match.elbows
    per = np.arange(len(elbows)) % n_pipe if n_pipe else np.zeros(0, int)
    found = np.zeros(len(elbows), dtype=bool)
    for _, j in match.pairs:
        found[j] = True
    pairs = [(result.bends[i], elbows[j]) for i, j in match.pairs]

    def per_pair(f: Callable) -> np.ndarray:
        return np.array([f(b, e) for b, e in pairs], dtype=float)

    return RunMetrics(
        spec=spec, truth_m=err.truth_total_m, cnts_error_pct=err.cnts_error_pct,
        best_cntl_error_pct=err.best_cntl_error_pct,
        robust_error_pct=(result.robust_errors.error_pct
                          if result.robust_errors is not None else float("nan")),
        elbow_angle_deg=np.array([e.angle_deg for e in elbows], float),
        elbow_radius_m=np.array([e.radius_m for e in elbows], float),
        elbow_found=found, elbow_field=fld[per] if n_pipe else np.zeros(0, bool),
        elbow_opposite=opp[per] if n_pipe else np.zeros(0, bool),
        elbow_kind=kinds[per] if n_pipe else np.zeros(0, object),
        angle_err_deg=per_pair(lambda b, e: b.angle_deg - e.angle_deg),
        imu_angle_err_deg=per_pair(lambda b, e: b.imu_turn_deg - e.angle_deg),
        radius_err_m=per_pair(lambda b, e: b.radius_m - e.radius_m),
        radius_true_m=per_pair(lambda b, e: e.radius_m),
        direction_err_deg=np.asarray(match.direction_errors_deg, float),
        start_err_m=np.asarray(match.start_errors_m, float),
        end_err_m=np.asarray(match.end_errors_m, float),
        chainage_start_err_m=per_pair(lambda b, e: b.start_m - e.start_m),
        chainage_end_err_m=per_pair(lambda b, e: b.end_m - e.end_m),
        false_alarms=match.n_false_positives, seconds=seconds)


def run_one(spec: RunSpec, workdir: str | Path | None = None) -> RunMetrics:
    """Simulate, record, write, decode and analyse one run; its :class:`RunMetrics`.
    The image goes to ``workdir`` (default: a temporary folder, removed after)."""
    t0 = time.perf_counter()
    pipeline = _pipeline(spec)
    run = simulate_run(pipeline, laps=spec.laps, n_odometers=spec.odometers,
                       sampling_mm=spec.sampling_mm, slip=spec.slip, seed=spec.seed)
    records = golden.run(run.header, run.counts, run.imu)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        path = Path(tmp) / "run.img"
        write_image(path, run.header, records)
        image = read_image(path)
    result = analyze(image, run.truth, None, plots=False)
    return measure(result, pipeline, spec, time.perf_counter() - t0)


def run_all(specs: Sequence[RunSpec], workers: int = 2,
            progress: Callable[[int, int], None] | None = None) -> list[RunMetrics]:
    """:func:`run_one` of every spec, in ``workers`` processes (1: in this one), in
    the order given."""
    done = progress or (lambda i, n: None)
    if workers <= 1:
        out = []
        for i, s in enumerate(specs):
            out.append(run_one(s))
            done(i + 1, len(specs))
        return out
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_one, s) for s in specs]
        out = []
        for i, f in enumerate(futures):
            out.append(f.result())
            done(i + 1, len(specs))
        return out


# --------------------------------------------------------------------------- summaries


def _cat(runs: Iterable[RunMetrics], name: str) -> np.ndarray:
    parts = [np.asarray(getattr(r, name), dtype=float) for r in runs]
    return np.concatenate(parts) if parts else np.zeros(0)


def _stat(x: np.ndarray, how: str) -> float:
    x = x[np.isfinite(x)]
    if not x.size:
        return float("nan")
    return {"mean_abs": lambda: float(np.mean(np.abs(x))),
            "max_abs": lambda: float(np.max(np.abs(x))),
            "median_abs": lambda: float(np.median(np.abs(x))),
            "mean": lambda: float(np.mean(x)),
            "min": lambda: float(np.min(x)),
            "max": lambda: float(np.max(x))}[how]()


@dataclass
class Summary:
    """The figures of one configuration (several runs): ``name``, ``runs``, a dict
    ``v`` of floats and ints (keys in :func:`summarise`) and ``kinds``: per bend group,
    (elbows found, elbows)."""

    name: str
    runs: list[RunMetrics] = field(repr=False)
    v: dict[str, float]
    kinds: dict[str, tuple[int, int]] = field(default_factory=dict)


def summarise(name: str, runs: Sequence[RunMetrics]) -> Summary:
    """Figures of a configuration over its runs (NaN where nothing was measured).

    Distance, percent: ``cnts_mean``/``cnts_min``/``cnts_max`` (signed), ``cnts_worst``
    (largest magnitude), the same for ``cntl_`` (best long counter). Bends, over every
    pair of every run: ``angle_mean_abs``/``angle_max_abs``/``angle_bias`` (deg), the
    same for ``imu_angle_``; ``radius_mean_abs_m``/``radius_max_abs_m``,
    ``radius_mean_abs_pct``/``radius_max_abs_pct``; ``direction_median_abs`` (deg),
    ``direction_wrong`` (pairs off by more than :data:`DIRECTION_WRONG_DEG`, or with
    no direction), ``start_mean_abs_m``/``end_mean_abs_m`` (edges),
    ``chainage_start_mean_abs_m``/``chainage_end_mean_abs_m``; ``elbows``, ``hits``,
    ``misses``, ``false_alarms``; ``field``/``field_found``, ``opposite``/
    ``opposite_found`` (elbows of those classes and how many were found); ``pairs``;
    ``seconds`` (sum of the runs' wall times)."""
    runs = list(runs)
    cnts = np.array([r.cnts_error_pct for r in runs], float)
    cntl = np.array([r.best_cntl_error_pct for r in runs], float)
    robust = np.array([r.robust_error_pct for r in runs], float)
    v: dict[str, float] = {}
    for key, x in (("cnts", cnts), ("cntl", cntl), ("robust", robust)):
        v[f"{key}_mean"] = _stat(x, "mean")
        v[f"{key}_min"] = _stat(x, "min")
        v[f"{key}_max"] = _stat(x, "max")
        v[f"{key}_worst"] = (float(x[np.nanargmax(np.abs(x))])
                             if np.isfinite(x).any() else float("nan"))
    for key, attr in (("angle", "angle_err_deg"), ("imu_angle", "imu_angle_err_deg")):
        x = _cat(runs, attr)
        v[f"{key}_mean_abs"] = _stat(x, "mean_abs")
        v[f"{key}_max_abs"] = _stat(x, "max_abs")
        v[f"{key}_bias"] = _stat(x, "mean")
    rad = _cat(runs, "radius_err_m")
    rad_pct = 100.0 * rad / _cat(runs, "radius_true_m")
    v["radius_mean_abs_m"] = _stat(rad, "mean_abs")
    v["radius_max_abs_m"] = _stat(rad, "max_abs")
    v["radius_mean_abs_pct"] = _stat(rad_pct, "mean_abs")
    v["radius_max_abs_pct"] = _stat(rad_pct, "max_abs")
    d = _cat(runs, "direction_err_deg")
    v["direction_median_abs"] = _stat(d, "median_abs")
    v["direction_wrong"] = int(np.count_nonzero(~(np.abs(d) <= DIRECTION_WRONG_DEG)))
    for key in ("start", "end", "chainage_start", "chainage_end"):
        v[f"{key}_mean_abs_m"] = _stat(_cat(runs, f"{key}_err_m"), "mean_abs")
    v["pairs"] = len(d)
    v["elbows"] = sum(r.elbows for r in runs)
    v["hits"] = sum(r.hits for r in runs)
    v["misses"] = v["elbows"] - v["hits"]
    v["false_alarms"] = sum(r.false_alarms for r in runs)
    big = [r.elbow_angle_deg >= FIELD_MIN_ANGLE_DEG for r in runs]
    fld = [r.elbow_field & b for r, b in zip(runs, big, strict=True)]
    opp = [r.elbow_opposite for r in runs]
    v["field"] = int(sum(np.count_nonzero(f) for f in fld))
    v["field_found"] = int(sum(np.count_nonzero(f & r.elbow_found)
                               for f, r in zip(fld, runs, strict=True)))
    v["opposite"] = int(sum(np.count_nonzero(o) for o in opp))
    v["opposite_found"] = int(sum(np.count_nonzero(o & r.elbow_found)
                                  for o, r in zip(opp, runs, strict=True)))
    v["seconds"] = float(sum(r.seconds for r in runs))
    kinds: dict[str, list[int]] = {}
    for r in runs:
        for k, f in zip(r.elbow_kind, r.elbow_found, strict=True):
            row = kinds.setdefault(str(k), [0, 0])
            row[0] += int(f)
            row[1] += 1
    return Summary(name, runs, v, {k: (a, b) for k, (a, b) in kinds.items()})


# --------------------------------------------------------------------------- configurations


def configurations(seeds: Sequence[int] = (1, 2, 3, 4, 5), laps: int = 10,
                   odometers: Sequence[int] = (3, 4, 8), sd_mm: Sequence[float] = (5, 20),
                   random_seeds: Sequence[int] = tuple(range(1, 21)),
                   random_odometers: Sequence[int] = (3, 8),
                   random_length_m: float = RANDOM_LENGTH_M, random: bool | None = None
                   ) -> dict[str, list[RunSpec]]:
    """The table's configurations: name -> runs. The paper circuit at Sd 10 mm with
    each slip preset and odometer count; at 3 odometers with slip ``paper`` at the other
    sampling distances; the random pipelines (``random``: None when
    :func:`random_available`) with each of ``random_odometers``, slip ``paper``."""
    out: dict[str, list[RunSpec]] = {}
    for slip in ("paper", "none"):
        for n in odometers:
            out[f"paper circuit, slip {slip}, {n} odometers, Sd 10 mm"] = [
                RunSpec(PAPER_CIRCUIT, laps, n, slip, s, 10.0) for s in seeds]
    for sd in sd_mm:
        out[f"paper circuit, slip paper, 3 odometers, Sd {sd:g} mm"] = [
            RunSpec(PAPER_CIRCUIT, laps, 3, "paper", s, float(sd)) for s in seeds]
    if random_available() if random is None else random:
        for n in random_odometers:
            out[f"random pipelines, slip paper, {n} odometers, Sd 10 mm"] = [
                RunSpec(f"random:{s}:{random_length_m:g}", 1, n, "paper", s, 10.0)
                for s in random_seeds]
    return out


# --------------------------------------------------------------------------- document

#: Issue 11's goal column, per row of the table.
GOALS = {
    "distance_3": "within 0.3 %",
    "distance_8": "within 0.1 %",
    "distance_none": "within 0.05 %",
    "angle": "within 2 deg",
    "radius_8": "within 5 %",
    "radius_3": "within 10 %",
    "direction": "within 5 deg",
    "field": "every bend >= 5 deg found",
    "opposite": "each found",
    "position": "within 0.05 m",
}


def _f(x: float, fmt: str = ".2f", unit: str = "") -> str:
    return "-" if not math.isfinite(x) else f"{x:{fmt}}{unit}"


def _name(n: int, slip: str = "paper", sd: float = 10) -> str:
    return f"paper circuit, slip {slip}, {n} odometers, Sd {sd:g} mm"


def _issue_rows(s: dict[str, Summary]) -> list[tuple[str, str, str, str, str]]:
    """(measure, configuration, today, goal, why) of issue 11's table."""
    rows = []

    def get(name: str) -> Summary | None:
        return s.get(name)

    for key, n in (("distance_3", 3), ("distance_8", 8)):
        x = get(_name(n))
        if x:
            v = x.v
            rows.append((
                f"distance, {n} odometers", f"paper circuit, slip paper, {len(x.runs)} seed"
                + ("s" if len(x.runs) != 1 else ""),
                f"CntS {_f(v['cnts_mean'], '+.2f')} % (worst {_f(v['cnts_worst'], '+.2f')} "
                f"%); bend-corrected {_f(v['robust_mean'], '+.2f')} %; best CntL "
                f"{_f(v['cntl_mean'], '+.2f')} %", GOALS[key],
                "CntS is the count of Sd steps of whichever wheel is fastest: every wheel's "
                f"creep ({100 * PAPER.creep:g} % in the preset) takes distance off it, while "
                "in every elbow "
                "the outer wheel, which runs 1 + K r c times the centreline, adds some, "
                "and the two only partly cancel; the bend-corrected distance removes the "
                "elbow gain and the slip it can see, and keeps the creep common to all "
                "wheels, which no odometer-only method can see; the long counters keep "
                "every wheel's slip and contact losses"
                + (" (with 8 wheels the fastest is further out, so CntS reads higher)"
                   if n == 8 else "") + "."))
    nones = [get(_name(n, "none")) for n in (3, 4, 8)]
    nones = [x for x in nones if x]
    if nones:
        cntl = max(nones, key=lambda x: abs(x.v["cntl_worst"]))
        rows.append((
            "distance, no slip", "paper circuit, slip none, 3/4/8 odometers",
            "CntS " + ", ".join(f"{_f(x.v['cnts_mean'], '+.2f')} % ({x.name.split(', ')[2]})"
                                for x in nones)
            + "; bend-corrected worst "
            + f"{_f(max((x.v['robust_worst'] for x in nones), key=abs), '+.3f')} %"
            + f"; best CntL worst {_f(cntl.v['cntl_worst'], '+.2f')} %",
            GOALS["distance_none"],
            "Without slip CntS still follows the outermost wheel in every elbow, 2 pi r c "
            f"too long per 360 deg of turn (r = {ODOMETER_RADIUS_M:g} m): a few percent "
            "on a 22.46 m lap; "
            "each long counter is exact for its own wheel's path, which differs from the "
            "centreline by r times the turn projected on that wheel's side."))
    three, eight = get(_name(3)), get(_name(8))
    nan = float("nan")
    none3 = get(_name(3, "none"))
    nv = none3.v if none3 else {}

    def nf(key: str, fmt: str) -> str:
        return _f(nv.get(key, nan), fmt)

    if three:
        v = three.v
        extra = f"; 8 odometers {_f(eight.v['angle_mean_abs'], '.1f')} deg" if eight else ""
        rows.append((
            "bend angle", "paper circuit, slip paper, 3 odometers",
            f"odometers: mean {_f(v['angle_mean_abs'], '.1f')} deg, max "
            f"{_f(v['angle_max_abs'], '.1f')}, bias {_f(v['angle_bias'], '+.1f')}{extra}; "
            f"IMU turn: mean {_f(v['imu_angle_mean_abs'], '.1f')} deg, bias "
            f"{_f(v['imu_angle_bias'], '+.1f')}", GOALS["angle"],
            "The angle is the median K summed over the centreline arc, the arc being the "
            "bend's CntS steps divided by 1 + K r c, the outer wheel's excess, which is "
            f"right without slip (bias {nf('angle_bias', '+.1f')} deg with slip none); in "
            f"the preset's elbows the wheels lose contact often "
            f"({PAPER.elbow_bounce_rate_per_m:g} bounces per metre), "
            "another wheel triggers the samples, CntS over-reads less and the division "
            "cuts the arc short, so the angle comes out short; the IMU heading change "
            "across the bend does not depend on the wheels."))
    for key, x in (("radius_8", eight), ("radius_3", three)):
        if x:
            v = x.v
            n = int(key[-1])
            ref = get(_name(n, "none"))
            rows.append((
                f"bend radius, {n} odometers", "paper circuit, slip paper",
                f"mean {_f(v['radius_mean_abs_pct'], '.1f')} %, max "
                f"{_f(v['radius_max_abs_pct'], '.1f')} % ({_f(v['radius_mean_abs_m'], '.3f')}"
                " m)", GOALS[key],
                "The radius is 1 over the arc-weighted mean of the median K, from which the "
                "arc's error cancels; what moves it is the slip inside the elbow that the "
                f"median lets through (bursts longer than half its {BP.median_window}-sample "
                f"window, partial slip under the K r {BP.max_kr:g} rejection)"
                + (f"; slip none gives {_f(ref.v['radius_mean_abs_pct'], '.1f')} %"
                   if ref else "") + "."))
    if three:
        v = three.v
        rows.append((
            "bend direction", "paper circuit, slip paper, 3 odometers",
            f"median {_f(v['direction_median_abs'], '.1f')} deg, "
            f"{v['direction_wrong']} of {v['pairs']} off by > 30 deg"
            + (f"; 8 odometers median {_f(eight.v['direction_median_abs'], '.1f')} deg"
               if eight else ""), GOALS["direction"],
            "The direction is the circular mean of phi + IMU roll over the bend's steady "
            "samples (raw K within a factor 2 of the median): exact without slip (median "
            f"{nf('direction_median_abs', '.1f')} deg with slip none), tilted by the samples "
            "in which a wheel slips partly (eq. 17 reads the slipping wheel as the inside "
            "of a bend) that this filter keeps."))
    rnd = [x for k, x in s.items() if k.startswith("random pipelines")]
    if rnd:
        for x in rnd:
            n = x.name.split(", ")[2]
            rows.append((
                f"field bends R 20-40 D, {n}", f"{len(x.runs)} random pipelines",
                f"{x.v['field_found']} of {x.v['field']} found (bends >= 5 deg)",
                GOALS["field"],
                "A field bend's K is 1/R, 0.1-0.2 1/m at 20-40 D on this 10 in line, far "
                f"below the detector's {BP.threshold:g} 1/m threshold, which was set between "
                "the straights' noise and the test circuit's 1.5D elbows (5D elbows, "
                "0.79 1/m, are missed for the same reason)."))
            rows.append((
                f"opposite elbows, no spool, {n}", f"{len(x.runs)} random pipelines",
                f"{x.v['opposite_found']} of {x.v['opposite']} found", GOALS["opposite"],
                "Two elbows joined without a spool give one run of median K above the "
                "threshold (the direction flips, K does not fall), so the detector makes "
                "one bend of them, whose heading change across it, near zero for an "
                f"S-bend, fails the IMU check (at least {BP.min_turn_deg:g} deg); S-bends "
                "of 5D elbows or field bends stay below the threshold altogether."))
    else:
        rows.append(("field bends, opposite elbows", "random pipelines", "not measured",
                     f"{GOALS['field']}; {GOALS['opposite']}",
                     "odoscope.sim.random_pipeline was not there when this table was made, "
                     "so this row is left out."))
    if three:
        v = three.v
        rows.append((
            "bend position (start, end)", "paper circuit, slip paper, 3 odometers",
            f"edges {_f(v['start_mean_abs_m'], '.3f')} / {_f(v['end_mean_abs_m'], '.3f')} m;"
            f" chainage {_f(v['chainage_start_mean_abs_m'], '.2f')} / "
            f"{_f(v['chainage_end_mean_abs_m'], '.2f')} m", GOALS["position"],
            f"The edges are where the running median crosses the {BP.threshold:g} 1/m "
            "threshold, within a "
            f"few mm without slip ({nf('start_mean_abs_m', '.3f')} / "
            f"{nf('end_mean_abs_m', '.3f')} m with slip none) and moved by the bounces at "
            "the elbow's ends; the bend list's chainage is CntS, which drifts with its "
            "distance error lap after lap and is aligned to no reference."))
    return rows


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "unknown"
    return (f"{os.cpu_count()} cores ({cpu}), {platform.system()} {platform.release()} "
            f"{platform.machine()}, Python {platform.python_version()}, numpy "
            f"{np.__version__}; load average at the end {load}")


def render(summaries: Sequence[Summary], *, command: str, wall_s: float,
           workers: int, date: str | None = None, machine: str | None = None) -> str:
    """The markdown of docs/ACCURACY.md for these summaries."""
    s = {x.name: x for x in summaries}
    paper_runs = [r for x in summaries for r in x.runs if r.spec.circuit == PAPER_CIRCUIT]
    n_laps = paper_runs[0].spec.laps if paper_runs else 0
    laps = (f"{n_laps} lap{'s' if n_laps != 1 else ''} of the test circuit, "
            f"{paper_runs[0].truth_m:.1f} m" if paper_runs else "the test circuit")
    date = date or datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Accuracy",
        "",
        "How far the host analysis' distance and bend list are from the simulator's truth,",
        "against the goals of issue 11 (\"Accuracy beyond the paper\"). Every figure below",
        "comes from the command, machine and date given here; the whole file is written by",
        "`bench/accuracy.py` (docs/analysis.md describes the estimators it measures,",
        "docs/simulator.md the simulator and its slip presets).",
        "",
        f"Command: `{command}` (`make accuracy`). Date: {date}. Machine: "
        f"{machine or _machine()}. {sum(len(x.runs) for x in summaries)} runs in "
        f"{wall_s:.0f} s with {workers} worker processes.",
        "",
        "Each run is simulated by the model engine exactly as `odoscope simulate` records "
        "it (simulator, golden model, image), decoded and analysed as `odoscope analyze` "
        "does, with the run's truth; the bends are paired with the truth's elbows by the "
        "analysis' own matcher (overlap or centres within 0.5 m). Errors are measured "
        "minus true.",
        "",
        "## Today and the goal",
        "",
        "| measure | configuration | today | goal | why today's figure is what it is |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in _issue_rows(s):
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "## Distance",
        "",
        "Error of the distance at the end of the run, percent of the true centreline "
        f"distance ({laps}): the mean over the seeds, the "
        "range, and the largest in magnitude (random pipelines: one pass of "
        f"{RANDOM_LENGTH_M:g} m each). CntS is `position x Sd`; best CntL the "
        "long counter that went furthest (the paper's figures: -1.38 % and -15.67 %); "
        "bend-corrected: the analysis' slip-robust centreline distance from all "
        "odometers (docs/analysis.md).",
        "",
        "| configuration | runs | CntS mean | CntS range | CntS worst | bend-corrected mean "
        "| bend-corrected worst | best CntL mean | best CntL worst |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for x in summaries:
        v = x.v
        lines.append(
            f"| {x.name} | {len(x.runs)} | {_f(v['cnts_mean'], '+.3f')} % | "
            f"{_f(v['cnts_min'], '+.2f')} .. {_f(v['cnts_max'], '+.2f')} | "
            f"{_f(v['cnts_worst'], '+.3f')} % | {_f(v['robust_mean'], '+.3f')} % | "
            f"{_f(v['robust_worst'], '+.3f')} % | {_f(v['cntl_mean'], '+.2f')} % | "
            f"{_f(v['cntl_worst'], '+.2f')} % |")
    lines += [
        "",
        "## Bends: detection and position",
        "",
        "Elbows of all runs; hits are elbows paired with a detected bend, false alarms "
        "detected bends paired with none. Edge error: the true distance at the detected "
        "bend's first and last sample against the elbow's start and end (what the "
        "detector places); chainage error: the bend list's CntS start and end against "
        "the elbow's true start and end (what an ILI bend list reports). Means of the "
        "magnitudes, metres.",
        "",
        "| configuration | elbows | hits | misses | false alarms | start edge | end edge "
        "| start chainage | end chainage |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for x in summaries:
        v = x.v
        lines.append(
            f"| {x.name} | {v['elbows']} | {v['hits']} | {v['misses']} | "
            f"{v['false_alarms']} | {_f(v['start_mean_abs_m'], '.3f')} | "
            f"{_f(v['end_mean_abs_m'], '.3f')} | {_f(v['chainage_start_mean_abs_m'], '.2f')}"
            f" | {_f(v['chainage_end_mean_abs_m'], '.2f')} |")
    lines += [
        "",
        "## Bends: angle, radius, direction",
        "",
        "Over every hit: angle error from the odometers (the bend list's `angle_deg`) "
        "and from the IMU (`imu_turn_deg`, the heading change across the bend), mean "
        "and largest magnitude and the bias (mean signed error), degrees; radius error, "
        "mean and largest magnitude in percent of the true radius (mean in metres); "
        "direction error (`direction_deg`, tool-frame phi plus IMU roll, against the "
        "elbow's direction): median magnitude, and the hits off by more than 30 deg or "
        "without a direction.",
        "",
        "| configuration | angle mean / max / bias | IMU turn mean / max / bias "
        "| radius mean / max % (mean m) | direction median | direction > 30 deg |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for x in summaries:
        v = x.v
        lines.append(
            f"| {x.name} | {_f(v['angle_mean_abs'], '.1f')} / {_f(v['angle_max_abs'], '.1f')}"
            f" / {_f(v['angle_bias'], '+.1f')} | {_f(v['imu_angle_mean_abs'], '.1f')} / "
            f"{_f(v['imu_angle_max_abs'], '.1f')} / {_f(v['imu_angle_bias'], '+.1f')} | "
            f"{_f(v['radius_mean_abs_pct'], '.1f')} / {_f(v['radius_max_abs_pct'], '.1f')} "
            f"({_f(v['radius_mean_abs_m'], '.3f')}) | "
            f"{_f(v['direction_median_abs'], '.1f')} | {v['direction_wrong']} of "
            f"{v['pairs']} |")
    rnd = [x for x in summaries if x.name.startswith("random")]
    lines += ["", "## Field bends and opposite elbows", ""]
    if rnd:
        lines += [
            f"Random pipelines (`odoscope.sim.random_pipeline`, {RANDOM_LENGTH_M:g} m "
            "each, one pass, simulator seed = pipeline seed). Field bends: radius "
            f"{FIELD_RADIUS_D[0]:g}-{FIELD_RADIUS_D[1]:g} D (D = NPS x 25.4 mm), angle at least "
            f"{FIELD_MIN_ANGLE_DEG:g} deg; opposite elbows: two elbows joined without a "
            "straight between them, directions 180 deg apart.",
            "",
            "Found per bend group of the generator (elbow, field bend, 3d bend, s-bend, "
            "back-to-back; each bend of a pair counts).",
            "",
            "| configuration | field bends found | opposite elbows found | found per group "
            "| all elbows found | false alarms |",
            "| --- | ---: | ---: | --- | ---: | ---: |",
        ]
        for x in rnd:
            v = x.v
            groups = ", ".join(f"{k} {a} of {b}" for k, (a, b) in x.kinds.items())
            lines.append(f"| {x.name} | {v['field_found']} of {v['field']} | "
                         f"{v['opposite_found']} of {v['opposite']} | {groups} | {v['hits']} of "
                         f"{v['elbows']} | {v['false_alarms']} |")
    else:
        lines.append("Not measured: `odoscope.sim.random_pipeline` (random pipelines with "
                     "field bends and S-bends, `--circuit random:SEED`) did not exist when "
                     "this table was made, so the row is left out; `bench/accuracy.py` "
                     "adds it by itself once the module is there.")
    lines += [
        "",
        "## Notes",
        "",
        f"- Sampling distance: the detector's {BP.median_window}-sample median spans "
        f"{BP.median_window} Sd, 0.30 m at Sd 20 mm, as long as the test circuit's elbows "
        "(0.299 m of arc), so its plateau is shorter than the elbow and angle, radius and "
        "direction all suffer there; at Sd 5 mm it spans 7.5 cm, and the elbow-zone "
        "bounces longer than half of that pass into the radius.",
        "- Random pipelines: two elbows welded back to back come out as one bend, paired "
        "with one of the two elbows, with the angle "
        "and the IMU heading change of both: hence the positive angle biases and the "
        "large maxima there, and the start-edge errors of up to an elbow's length.",
        "- The IMU heading change (`imu_turn_deg`) is measured between the mean headings "
        "of a few samples before and after the bend, so it holds for a single bend only; "
        "it is the analysis' own figure, already in the bend list.",
        "",
        "## Wall time per configuration",
        "",
        "| configuration | runs | seconds (sum over the runs) |",
        "| --- | ---: | ---: |",
    ]
    for x in summaries:
        lines.append(f"| {x.name} | {len(x.runs)} | {x.v['seconds']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None,
                   help="write the markdown here (default: print it)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--seeds", type=int, default=5, help="seeds 1..N per configuration")
    p.add_argument("--laps", type=int, default=10, help="laps of the paper circuit")
    p.add_argument("--random", type=int, default=20,
                   help="random pipelines per odometer count (0: none)")
    a = p.parse_args(argv)
    if a.workers < 1 or a.seeds < 1 or a.laps < 1 or a.random < 0:
        print("accuracy: error: --workers, --seeds and --laps must be at least 1, --random "
              "at least 0", file=sys.stderr)
        return 2
    configs = configurations(seeds=tuple(range(1, a.seeds + 1)), laps=a.laps,
                             random_seeds=tuple(range(1, a.random + 1)),
                             random=None if a.random else False)
    specs = [s for runs in configs.values() for s in runs]
    t0 = time.perf_counter()

    def progress(i: int, n: int) -> None:
        if sys.stderr.isatty():
            print(f"\r{i}/{n} runs", end="", file=sys.stderr, flush=True)

    results = run_all(specs, workers=a.workers, progress=progress)
    wall = time.perf_counter() - t0
    if sys.stderr.isatty():
        print(file=sys.stderr)
    summaries, k = [], 0
    for name, runs in configs.items():
        summaries.append(summarise(name, results[k:k + len(runs)]))
        k += len(runs)
    args = " ".join(argv if argv is not None else sys.argv[1:])
    text = render(summaries, command=f"bench/accuracy.py {args}".strip(), wall_s=wall,
                  workers=a.workers)
    if a.out is None:
        print(text, end="")
    else:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)
        print(f"wrote {a.out}: {len(specs)} runs in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
