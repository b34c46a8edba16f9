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
- bends: the analysis' bend list (the fused list of :mod:`odoscope.host.fused_bends`)
  paired with the truth's elbows (directions gravity referenced,
  :func:`odoscope.host.fused_bends.gravity_referenced_elbows`) by
  :func:`odoscope.host.bends.match_bends` (the analysis' default tolerance): angle,
  the IMU heading change ``imu_turn_deg``, radius, direction, start and end, hits,
  misses and false alarms; beside it, as the baseline, the running-median detector
  (:func:`odoscope.host.bends.detect_bends`) on the same analysis
  (:func:`median_result`).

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
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from odoscope.host.analysis import AnalysisResult, analyze
from odoscope.host.bends import BendParams, detect_bends, match_bends
from odoscope.host.format import Status
from odoscope.host.fused_bends import FusedBendParams, gravity_referenced_elbows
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
    "median_result",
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
#: The analysis' bend detector settings (the defaults ``analyze`` uses): the fused
#: list's, and the running-median detector's (measured beside it as the baseline).
FP = FusedBendParams()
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
    - ``baseline``: the same figures of the running-median detector
      (:func:`odoscope.host.bends.detect_bends`, ``odoscope analyze``'s list before
      the fused one) on the same analysis, or None.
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
    baseline: RunMetrics | None = None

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


def median_result(result: AnalysisResult, truth) -> AnalysisResult:
    """``result`` with the running-median detector's bend list and its match (the
    arguments ``analyze`` gives that detector with ``bend_detector="median"``)."""
    d, prof, rec, hdr = result.distance, result.curvature, result.records, result.header
    imu_valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    bends = detect_bends(
        d.cnts_m, prof.k, phi_deg=prof.phi_deg, direction_deg=prof.direction_deg,
        laps=result.lap, sample_index=d.sample_index, true_m=d.truth_m,
        odometer_angles_deg=[a for a, u in zip(hdr.angle_deg, prof.used, strict=True) if u],
        odometer_radius_m=hdr.odometer_radius_m, yaw_deg=rec["imu_yaw"],
        pitch_deg=rec["imu_pitch"], imu_valid=imu_valid, k_median=prof.k_median, params=BP)
    match = match_bends(bends, gravity_referenced_elbows(truth),
                        tolerance_m=result.params["match_tolerance_m"])
    return replace(result, bends=bends, match=match, bend_detector="median")


def measure(result: AnalysisResult, pipeline: Pipeline, spec: RunSpec,
            seconds: float = 0.0, baseline: AnalysisResult | None = None) -> RunMetrics:
    """The :class:`RunMetrics` of an analysis made with the run's truth (and of
    ``baseline``, the same analysis with another bend list, in ``baseline``)."""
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
        false_alarms=match.n_false_positives, seconds=seconds,
        baseline=measure(baseline, pipeline, spec) if baseline is not None else None)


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
    return measure(result, pipeline, spec, time.perf_counter() - t0,
                   baseline=median_result(result, run.truth))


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
    baseline: Summary | None = None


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
    # shares of the pairs within issue 11's goals (percent; NaN without pairs)
    a = _cat(runs, "angle_err_deg")
    s_e, e_e = _cat(runs, "start_err_m"), _cat(runs, "end_err_m")

    def share(ok: np.ndarray) -> float:
        return 100.0 * float(np.mean(ok)) if ok.size else float("nan")

    v["angle_within_2_pct"] = share(np.abs(a) <= 2.0)
    v["radius_within_5_pct"] = share(np.abs(rad_pct) <= 5.0)
    v["radius_within_10_pct"] = share(np.abs(rad_pct) <= 10.0)
    v["direction_within_5_pct"] = share(np.abs(d) <= 5.0)
    v["edges_within_5cm_pct"] = share((np.abs(s_e) <= 0.05) & (np.abs(e_e) <= 0.05))
    kinds: dict[str, list[int]] = {}
    for r in runs:
        for k, f in zip(r.elbow_kind, r.elbow_found, strict=True):
            row = kinds.setdefault(str(k), [0, 0])
            row[0] += int(f)
            row[1] += 1
    base = ([r.baseline for r in runs] if runs and all(r.baseline is not None for r in runs)
            else None)
    return Summary(name, runs, v, {k: (a, b) for k, (a, b) in kinds.items()},
                   baseline=summarise(name, base) if base is not None else None)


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


def _angle(x: Summary) -> str:
    v = x.v
    return (f"mean {_f(v['angle_mean_abs'], '.2f')} deg, max {_f(v['angle_max_abs'], '.1f')},"
            f" bias {_f(v['angle_bias'], '+.2f')}; {_f(v['angle_within_2_pct'], '.0f')} % "
            "within 2 deg")


def _radius(x: Summary) -> str:
    v = x.v
    return (f"mean {_f(v['radius_mean_abs_pct'], '.1f')} %, max "
            f"{_f(v['radius_max_abs_pct'], '.1f')} %; {_f(v['radius_within_5_pct'], '.0f')} / "
            f"{_f(v['radius_within_10_pct'], '.0f')} % within 5 / 10 %")


def _direction(x: Summary) -> str:
    v = x.v
    return (f"median {_f(v['direction_median_abs'], '.2f')} deg; "
            f"{_f(v['direction_within_5_pct'], '.0f')} % within 5 deg; "
            f"{v['direction_wrong']} of {v['pairs']} off by > 30 deg")


def _position(x: Summary) -> str:
    v = x.v
    return (f"edges {_f(v['start_mean_abs_m'], '.3f')} / {_f(v['end_mean_abs_m'], '.3f')} m "
            f"({_f(v['edges_within_5cm_pct'], '.0f')} % within 0.05 m); chainage "
            f"{_f(v['chainage_start_mean_abs_m'], '.2f')} / "
            f"{_f(v['chainage_end_mean_abs_m'], '.2f')} m")


def _kind(x: Summary, kind: str) -> str:
    a, b = x.kinds.get(kind, (0, 0))
    return f"{a} of {b} found"


def _issue_rows(s: dict[str, Summary]) -> list[tuple[str, str, str, str, str, str]]:
    """(measure, configuration, before: the running-median detector, now: the fused
    list, goal, why) of issue 11's table; distance rows show the same figure twice (the
    distance estimators are those of both lists)."""
    rows: list[tuple[str, ...]] = []

    def get(name: str) -> Summary | None:
        return s.get(name)

    for key, n in (("distance_3", 3), ("distance_8", 8)):
        x = get(_name(n))
        if x:
            v = x.v
            text = (f"CntS {_f(v['cnts_mean'], '+.2f')} % (worst "
                    f"{_f(v['cnts_worst'], '+.2f')} %); bend-corrected "
                    f"{_f(v['robust_mean'], '+.2f')} %; best CntL {_f(v['cntl_mean'], '+.2f')} %")
            rows.append((
                f"distance, {n} odometers", f"paper circuit, slip paper, {len(x.runs)} seed"
                + ("s" if len(x.runs) != 1 else ""), text, text, GOALS[key],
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
        text = ("CntS " + ", ".join(f"{_f(x.v['cnts_mean'], '+.2f')} % "
                                    f"({x.name.split(', ')[2]})" for x in nones)
                + "; bend-corrected worst "
                + f"{_f(max((x.v['robust_worst'] for x in nones), key=abs), '+.3f')} %"
                + f"; best CntL worst {_f(cntl.v['cntl_worst'], '+.2f')} %")
        rows.append((
            "distance, no slip", "paper circuit, slip none, 3/4/8 odometers", text, text,
            GOALS["distance_none"],
            "Without slip CntS still follows the outermost wheel in every elbow, 2 pi r c "
            f"too long per 360 deg of turn (r = {ODOMETER_RADIUS_M:g} m): a few percent "
            "on a 22.46 m lap; "
            "each long counter is exact for its own wheel's path, which differs from the "
            "centreline by r times the turn projected on that wheel's side."))
    three, eight = get(_name(3)), get(_name(8))
    none3 = get(_name(3, "none"))
    rnd = {x.name.split(", ")[2]: x for k, x in s.items() if k.startswith("random pipelines")}
    r3 = rnd.get("3 odometers")

    def pair(x: Summary | None, f: Callable[[Summary], str]) -> tuple[str, str]:
        if x is None:
            return "-", "-"
        return (f(x.baseline) if x.baseline is not None else "-"), f(x)

    if three:
        rows.append(("bend angle", "paper circuit, slip paper, 3 odometers",
                     *pair(three, _angle), GOALS["angle"],
                     "The angle is the IMU heading change across the bend: the mean heading "
                     f"of up to {FP.heading_samples} samples on the straight each side "
                     "(the MTi-30's 1 deg of yaw noise averages to about 0.2 deg), "
                     "which no wheel slip reaches; the median detector summed the "
                     "median K over an arc that slip in the elbows cuts short."))
    if r3:
        rows.append(("bend angle", f"{len(r3.runs)} random pipelines, 3 odometers",
                     *pair(r3, _angle), GOALS["angle"],
                     "Where two bends touch, the heading at their common edge comes from two "
                     "straight lines fitted to the heading either side, so each gets its own "
                     "turn; the maxima are back-to-back elbows of one radius in one plane "
                     "and direction, one circular arc to both instruments, found as one "
                     "bend with the angle of both."))
    for key, x, n in (("radius_8", eight, 8), ("radius_3", three, 3)):
        if x:
            rows.append((f"bend radius, {n} odometers", "paper circuit, slip paper",
                         *pair(x, _radius), GOALS[key],
                         "1 over the median of the plausible per-sample K of the bend "
                         "(K r <= "
                         f"{FP.max_kr:g}): the wheels' ratio holds inside the elbow between "
                         "contact losses, while the bend's edges, and so arc / angle, move "
                         "with the bounces at its ends; what is left is the partial slip "
                         "the median keeps"
                         + (f" (slip none: {_f(none3.v['radius_mean_abs_pct'], '.1f')} %)"
                            if none3 and n == 3 else "") + "."))
    for x in rnd.values():
        n = x.name.split(", ")[2]
        rows.append((f"bend radius, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, _radius), GOALS["radius_8" if n.startswith("8") else "radius_3"],
                     "As on the test circuit; the field bends' 0.1-0.2 1/m are read through "
                     "the straights' ~0.01 1/m of noise, and merged back-to-back elbows "
                     "count against it."))
    if three:
        rows.append(("bend direction", "paper circuit, slip paper, 3 odometers",
                     *pair(three, _direction), GOALS["direction"],
                     "The direction of the IMU heading change in the gravity frame of the "
                     "mean heading (docs/analysis.md: 0 left, 90 up, 180 right, looking "
                     "downstream); the odometers' phi + roll, tilted by partial slip, is "
                     f"used only below {FP.imu_direction_min_turn_deg:g} deg of turn."))
    if r3:
        rows.append(("bend direction", f"{len(r3.runs)} random pipelines, 3 odometers",
                     *pair(r3, _direction), GOALS["direction"],
                     "Against the truth's direction in the same gravity-referenced convention "
                     "(the pipeline-frame direction of the simulator twists against gravity "
                     "after inclined straights and 3D bends: "
                     "`odoscope.host.fused_bends.gravity_referenced_elbows`)."))
    for x in rnd.values():
        n = x.name.split(", ")[2]
        rows.append((f"field bends R 20-40 D, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, lambda y: f"{y.v['field_found']} of {y.v['field']} found "
                           "(bends >= 5 deg)"), GOALS["field"],
                     "Candidates are samples whose median curvature vector stands "
                     f"{FP.noise_factor:g} x above the straights' own noise (~0.01 1/m, so "
                     "~0.06 1/m), not above a fixed 1 1/m; a field bend's 0.1-0.2 1/m is "
                     "well clear of it, and its IMU turn of 5 deg or more passes the "
                     f"{FP.min_turn_deg:g} deg check."))
        rows.append((f"opposite elbows, no spool, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, lambda y: f"{y.v['opposite_found']} of {y.v['opposite']} "
                           "found"), GOALS["opposite"],
                     "The curvature vector turns by 180 deg at the joint: the run is cut "
                     f"where the direction before and after differ by more than "
                     f"{FP.split_deg:g} deg, and each part gets its own IMU turn."))
        rows.append((f"back-to-back elbows, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, lambda y: _kind(y, "back-to-back")), GOALS["opposite"],
                     "Pairs rolled out of plane are cut like opposite elbows (a 90 deg "
                     "change); pairs of one radius in one plane and direction are one "
                     "circular arc to both instruments: one bend, paired with one of the "
                     "two elbows (only the weld between them marks the joint)."))
    if not rnd:
        rows.append(("field bends, opposite elbows", "random pipelines", "not measured",
                     "not measured", f"{GOALS['field']}; {GOALS['opposite']}",
                     "odoscope.sim.random_pipeline was not there when this table was made, "
                     "so this row is left out."))
    for x, cfg in ((three, "paper circuit, slip paper, 3 odometers"),
                   (r3, f"{len(r3.runs) if r3 else 0} random pipelines, 3 odometers")):
        if x:
            rows.append(("bend position (start, end)", cfg, *pair(x, _position),
                         GOALS["position"],
                         "The median curvature vector crosses the noise-relative threshold "
                         "near each edge; the edge is then put on the raw samples: the "
                         "start just after the last straight sample before the bend, the "
                         "end on its last bend-like sample, as the wheels bounce from the "
                         "welds at a fitting's ends on (within a few mm without slip"
                         + (f": {_f(none3.v['start_mean_abs_m'], '.3f')} / "
                            f"{_f(none3.v['end_mean_abs_m'], '.3f')} m with slip none"
                            if none3 else "")
                         + "); the "
                         "chainage is the bend-corrected distance (CntS before), whose "
                         "error grows with the distance run and is aligned to no "
                         "reference."))
    fa_now = sum(x.v["false_alarms"] for x in s.values())
    fa_before = sum(x.baseline.v["false_alarms"] for x in s.values() if x.baseline)
    rows.append(("false alarms", "every configuration", f"{fa_before}", f"{fa_now}",
                 "none new",
                 "A candidate is kept only when the IMU turns by at least "
                 f"{FP.min_turn_deg:g} deg, {FP.turn_sigma:g} x its own noise and "
                 f"{FP.min_turn_ratio:g} x the odometers' angle: flanges, valves, branches "
                 "and slip bursts are curvature to the odometers only."))
    return rows


def _with_baseline(summaries: Sequence[Summary]) -> list[tuple[str, dict]]:
    """(row name, figures) of every summary, each followed by its baseline's."""
    out = []
    for x in summaries:
        out.append((x.name, x.v))
        if x.baseline is not None:
            out.append((f"{x.name} (median)", x.baseline.v))
    return out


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
        "## Before, now and the goal",
        "",
        "Before: the running-median detector (`bend_detector=\"median\"`, the bend list "
        "until the fused one: a fixed 1 1/m threshold on the median K, CntS positions); "
        "now: the fused bend list `odoscope analyze` writes (docs/analysis.md, \"Bend "
        "list\"), on the same runs and analyses. Distance rows show the same figure in "
        "both columns.",
        "",
        "| measure | configuration | before (median detector) | now (fused list) | goal "
        "| why the figure is what it is |",
        "| --- | --- | --- | --- | --- | --- |",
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
        "detector places); chainage error: the bend list's start and end (the fused "
        "list: on the bend-corrected distance; the median detector: on CntS) against "
        "the elbow's true start and end (what an ILI bend list reports). Means of the "
        "magnitudes, metres. Each configuration has a second row, \"(median)\": the "
        "running-median detector on the same analyses.",
        "",
        "| configuration | elbows | hits | misses | false alarms | start edge | end edge "
        "| start chainage | end chainage |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for x, v in _with_baseline(summaries):
        lines.append(
            f"| {x} | {v['elbows']} | {v['hits']} | {v['misses']} | "
            f"{v['false_alarms']} | {_f(v['start_mean_abs_m'], '.3f')} | "
            f"{_f(v['end_mean_abs_m'], '.3f')} | {_f(v['chainage_start_mean_abs_m'], '.2f')}"
            f" | {_f(v['chainage_end_mean_abs_m'], '.2f')} |")
    lines += [
        "",
        "## Bends: angle, radius, direction",
        "",
        "Over every hit: angle error of the bend list's `angle_deg` (fused: the IMU "
        "heading change; median detector: the odometers) and of `imu_turn_deg` (the IMU "
        "heading change as each list measures it), mean and largest magnitude and the "
        "bias (mean signed error), degrees; radius error, mean and largest magnitude in "
        "percent of the true radius (mean in metres); direction error (`direction_deg`, "
        "gravity referenced, against the elbow's direction in the same convention): "
        "median magnitude, and the hits off by more than 30 deg or without a direction.",
        "",
        "| configuration | angle mean / max / bias | IMU turn mean / max / bias "
        "| radius mean / max % (mean m) | direction median | direction > 30 deg |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for x, v in _with_baseline(summaries):
        lines.append(
            f"| {x} | {_f(v['angle_mean_abs'], '.1f')} / {_f(v['angle_max_abs'], '.1f')}"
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
        for y in rnd:
            for x, v, kinds in ((y.name, y.v, y.kinds),
                                *(((f"{y.name} (median)", y.baseline.v, y.baseline.kinds),)
                                  if y.baseline is not None else ())):
                groups = ", ".join(f"{k} {a} of {b}" for k, (a, b) in kinds.items())
                lines.append(f"| {x} | {v['field_found']} of {v['field']} | "
                             f"{v['opposite_found']} of {v['opposite']} | {groups} | "
                             f"{v['hits']} of {v['elbows']} | {v['false_alarms']} |")
    else:
        lines.append("Not measured: `odoscope.sim.random_pipeline` (random pipelines with "
                     "field bends and S-bends, `--circuit random:SEED`) did not exist when "
                     "this table was made, so the row is left out; `bench/accuracy.py` "
                     "adds it by itself once the module is there.")
    lines += [
        "",
        "## Notes",
        "",
        f"- Sampling distance: both lists' {BP.median_window}-sample median spans "
        f"{BP.median_window} Sd, 0.30 m at Sd 20 mm, as long as the test circuit's elbows "
        "(0.299 m of arc), so its plateau is shorter than the elbow and the edges and "
        "radius suffer there; the fused list's angle and direction come from the IMU, "
        "whose heading is averaged over a number of samples, not metres, so at Sd 20 mm "
        "it reaches twice as far along the straights.",
        "- Random pipelines: two elbows of one radius welded back to back in one plane "
        "and direction come out as one bend, paired with one of the two elbows, with the "
        "angle of both: hence the positive angle biases and the large maxima there, and "
        "the start-edge errors of up to an elbow's length.",
        "- The fused list's `imu_turn_deg` is its `angle_deg`; the median detector's "
        "`imu_turn_deg` is measured between a few samples before and after the bend.",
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
