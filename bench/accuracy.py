"""Accuracy of the host analysis against the simulator's truth: issue 11's table.

Run by ``make accuracy`` (``bench/accuracy.py --out docs/ACCURACY.md``). Every run goes
through the model engine exactly as ``odoscope simulate --engine model`` records it
(:func:`odoscope.sim.pig.simulate_run`, the golden model :func:`odoscope.sim.golden.run`,
:func:`odoscope.host.image.write_image`), is decoded by
:func:`odoscope.host.reader.read_image` and analysed by
:func:`odoscope.host.analysis.analyze` with the run's truth (kept in memory: the
truth file the CLI would write holds the same arrays), as ``odoscope analyze`` does.
The figures are those of the analysis' own outputs:

- distance: CntS, the bend-corrected distance, the chainage (the analysis' distance of
  record, ``result.chainage_m``: the creep-corrected distance of docs/creep.md, with
  the run's creep scale and its uncertainty) and the best CntL at the last sample
  against the true centreline distance (:class:`odoscope.host.distance.DistanceErrors`,
  report.json's ``chainage``);
- bends: the analysis' bend list (the fused list of :mod:`odoscope.host.fused_bends`)
  paired with the truth's elbows (directions gravity referenced,
  :func:`odoscope.host.fused_bends.gravity_referenced_elbows`) by
  :func:`odoscope.host.bends.match_bends` (the analysis' default tolerance): angle,
  the IMU heading change ``imu_turn_deg``, radius, direction, start and end (the edges
  on the true distance, and the bend list's own start and end, on the chainage), hits,
  misses and false alarms; beside it, as the baseline, the running-median detector
  (:func:`odoscope.host.bends.detect_bends`) on the same analysis
  (:func:`median_result`, on CntS);
- the analysis' centreline (on the chainage) against the truth's positions.

Then (unless ``--only-bends``) the four modules of issue 11 measure their own runs
(:func:`run_modules`): ``bench/alignment_accuracy.py`` (also on the chainage),
``bench/centreline_accuracy.py``, ``bench/creep_accuracy.py`` and
``bench/feature_accuracy.py``; their goals rows join the table and their sections
follow the others (:func:`module_sections`).

The same functions measure any later estimator: :func:`run_one` gives the
:class:`RunMetrics` of one run, :func:`summarise` the figures of a configuration,
:func:`render` the document.
"""

# Ref: docs/ACCURACY.md (the table this script writes; issue 11's goals).
# Ref: docs/creep.md (the chainage's creep scale), docs/alignment.md, docs/centreline.md,
# Ref:   docs/features.md (the modules whose sections it adds).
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
from odoscope.host.truth import Truth
from odoscope.sim import golden
from odoscope.sim.pig import ODOMETER_RADIUS_M, SimRun, simulate_run
from odoscope.sim.pipeline import Pipeline, load_pipeline
from odoscope.sim.slip import PAPER, SlipModel

__all__ = [
    "GOALS",
    "ModuleResults",
    "RunMetrics",
    "RunSpec",
    "Summary",
    "configurations",
    "elbow_classes",
    "measure",
    "median_result",
    "module_sections",
    "random_available",
    "render",
    "run_all",
    "run_modules",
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
      ``chainage_start_err_m``/``chainage_end_err_m`` (the bend list's start and end
      chainage against the elbow's true start and end).
    - ``false_alarms``: detected bends paired with no elbow; ``seconds``: wall time.
    - ``baseline``: the same figures of the running-median detector
      (:func:`odoscope.host.bends.detect_bends`, ``odoscope analyze``'s list before
      the fused one) on the same analysis, or None.
    - ``chainage_error_pct``: the analysis' distance of record (``result.chainage_m``)
      at the last sample against the truth there, percent (report.json's
      ``chainage.error_pct``); ``chainage_source``: what it is (``"creep-corrected"``,
      ``"bend-corrected"`` when the creep scale is flagged, ``"cnts"``).
    - ``creep_scale``, ``creep_uncertainty``: the run's global creep scale and its
      1-sigma (NaN without one, or flagged: ``creep_flagged``), docs/creep.md.
    - ``centreline_3d_max_m``, ``centreline_3d_end_m``: the analysis' centreline (on
      the chainage) against the truth's positions, largest and last 3D error;
      ``centreline_closure_max_m``: its largest lap closure (NaN with one lap or no
      centreline).

    The chainage columns of the pairs are those of the bend list as ``analyze`` gives
    it: the fused list on the chainage, the median detector's on CntS.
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
    chainage_error_pct: float = math.nan
    chainage_source: str = "none"
    creep_scale: float = math.nan
    creep_uncertainty: float = math.nan
    creep_flagged: bool = False
    centreline_3d_max_m: float = math.nan
    centreline_3d_end_m: float = math.nan
    centreline_closure_max_m: float = math.nan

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

    chain, t = result.chainage_m, result.distance.truth_m
    chain_pct = (100.0 * float(chain[-1] - t[-1]) / float(t[-1])
                 if chain is not None and len(chain) and t is not None and t[-1] > 0
                 else math.nan)
    creep = result.creep
    flagged = creep is None or creep.flag is not None
    cl = result.centreline
    cl_err = cl.errors.stats["3d"] if cl is not None and cl.errors is not None else None
    closure = (float(np.max(cl.closure.closure_m))
               if cl is not None and cl.closure is not None else math.nan)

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
        baseline=measure(baseline, pipeline, spec) if baseline is not None else None,
        chainage_error_pct=chain_pct, chainage_source=result.chainage_source,
        creep_scale=math.nan if flagged else float(creep.global_scale),
        creep_uncertainty=math.nan if flagged else float(creep.uncertainty),
        creep_flagged=creep is not None and creep.flag is not None,
        centreline_3d_max_m=float(cl_err["max_m"]) if cl_err else math.nan,
        centreline_3d_end_m=float(cl_err["end_m"]) if cl_err else math.nan,
        centreline_closure_max_m=closure)


def analysed(spec: RunSpec, workdir: str | Path | None = None, *,
             slip: str | SlipModel | None = None) -> tuple[Pipeline, SimRun, AnalysisResult]:
    """(pipeline, run, analysis with truth) of one run: simulated as ``odoscope simulate``
    records it (simulator, golden model, image written and decoded) and analysed as
    ``odoscope analyze`` does, without plots. ``slip`` replaces ``spec.slip`` (a
    :class:`~odoscope.sim.slip.SlipModel` the spec cannot name); the image goes to
    ``workdir`` (default: a temporary folder, removed after). Every benchmark of
    ``make accuracy`` runs its simulations through here."""
    pipeline = _pipeline(spec)
    run = simulate_run(pipeline, laps=spec.laps, n_odometers=spec.odometers,
                       sampling_mm=spec.sampling_mm, slip=spec.slip if slip is None else slip,
                       seed=spec.seed)
    records = golden.run(run.header, run.counts, run.imu)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        path = Path(tmp) / "run.img"
        write_image(path, run.header, records)
        image = read_image(path)
    return pipeline, run, analyze(image, run.truth, None, plots=False)


def analyse(spec: RunSpec) -> tuple[AnalysisResult, Truth]:
    """(analysis with truth, truth) of one run (:func:`analysed`)."""
    _, run, result = analysed(spec)
    return result, run.truth


def run_one(spec: RunSpec, workdir: str | Path | None = None) -> RunMetrics:
    """Simulate, record, write, decode and analyse one run (:func:`analysed`); its
    :class:`RunMetrics`."""
    t0 = time.perf_counter()
    pipeline, run, result = analysed(spec, workdir)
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
    #: chainage source -> runs (``RunMetrics.chainage_source``).
    sources: dict[str, int] = field(default_factory=dict)


def summarise(name: str, runs: Sequence[RunMetrics]) -> Summary:
    """Figures of a configuration over its runs (NaN where nothing was measured).

    Distance, percent: ``cnts_mean``/``cnts_min``/``cnts_max`` (signed), ``cnts_worst``
    (largest magnitude), the same for ``cntl_`` (best long counter), ``robust_`` (the
    bend-corrected distance) and ``chainage_`` (the analysis' chainage); the creep scale:
    ``creep_scale_mean``, ``creep_uncertainty_mean`` (1-sigma, absolute; over the runs
    not flagged), ``creep_flagged`` (runs); the centreline: ``centreline_3d_max_m``
    (largest over the runs), ``centreline_3d_end_mean_m``, ``centreline_closure_max_m``
    (NaN where not measured). Bends, over every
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
    chain = np.array([r.chainage_error_pct for r in runs], float)
    v: dict[str, float] = {}
    for key, x in (("cnts", cnts), ("cntl", cntl), ("robust", robust), ("chainage", chain)):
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
    v["creep_scale_mean"] = _stat(np.array([r.creep_scale for r in runs], float), "mean")
    v["creep_uncertainty_mean"] = _stat(np.array([r.creep_uncertainty for r in runs], float),
                                        "mean")
    v["creep_flagged"] = sum(1 for r in runs if r.creep_flagged)
    v["centreline_3d_max_m"] = _stat(np.array([r.centreline_3d_max_m for r in runs], float),
                                     "max_abs")
    v["centreline_3d_end_mean_m"] = _stat(
        np.array([r.centreline_3d_end_m for r in runs], float), "mean")
    v["centreline_closure_max_m"] = _stat(
        np.array([r.centreline_closure_max_m for r in runs], float), "max_abs")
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
    c_s, c_e = _cat(runs, "chainage_start_err_m"), _cat(runs, "chainage_end_err_m")
    v["chainage_within_5cm_pct"] = share((np.abs(c_s) <= 0.05) & (np.abs(c_e) <= 0.05))
    kinds: dict[str, list[int]] = {}
    for r in runs:
        for k, f in zip(r.elbow_kind, r.elbow_found, strict=True):
            row = kinds.setdefault(str(k), [0, 0])
            row[0] += int(f)
            row[1] += 1
    base = ([r.baseline for r in runs] if runs and all(r.baseline is not None for r in runs)
            else None)
    sources: dict[str, int] = {}
    for r in runs:
        sources[r.chainage_source] = sources.get(r.chainage_source, 0) + 1
    return Summary(name, runs, v, {k: (a, b) for k, (a, b) in kinds.items()},
                   baseline=summarise(name, base) if base is not None else None,
                   sources=sources)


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


# --------------------------------------------------------------------------- modules

#: The headings of the four modules' sections, in the document's order.
MODULE_HEADINGS = {
    "alignment": "Alignment to references",
    "centreline": "Centreline",
    "creep": "Creep scale",
    "features": "Feature list",
}


@dataclass
class ModuleResults:
    """What the four benchmark modules measured within one ``make accuracy`` run:
    ``alignment`` (``bench/alignment_accuracy.py`` rows), ``centreline``
    (``bench/centreline_accuracy.py`` rows), ``creep`` (``bench/creep_accuracy.py``
    rows, grouped by ``creep_names``), ``features`` (``bench/feature_accuracy.py``
    :func:`summarise` rows); None where not run. ``commands``: per module the call that
    made its rows; ``seconds``: wall time per module."""

    alignment: list | None = None
    centreline: list | None = None
    creep: list | None = None
    creep_names: dict | None = None
    features: list[dict] | None = None
    commands: dict[str, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


#: The module of every section.
MODULE_FILES = {"alignment": "alignment_accuracy.py", "centreline": "centreline_accuracy.py",
                "creep": "creep_accuracy.py", "features": "feature_accuracy.py"}

#: Reference distance names of the alignment rows: the analysis' chainage first.
ALIGN_DISTANCES = ("cnts", "robust", "chainage")


def _map(fn: Callable, items: Sequence, workers: int) -> list:
    if workers <= 1:
        return [fn(x) for x in items]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, items))


def _align_one(spec: RunSpec) -> list:
    import alignment_accuracy

    return alignment_accuracy.measure_run(spec, distances=ALIGN_DISTANCES)


def run_modules(*, workers: int = 2, laps: int = 10,
                progress: Callable[[str], None] | None = None) -> ModuleResults:
    """Run the four modules' own configurations (their ``main()`` defaults; the
    alignment also on the analysis' chainage) and collect their rows."""
    import alignment_accuracy
    import centreline_accuracy
    import creep_accuracy
    import feature_accuracy

    say = progress or (lambda name: None)
    out = ModuleResults()
    t0 = time.perf_counter()
    say("alignment")
    specs = alignment_accuracy.specs(range(1, 4), laps, range(1, 4))
    out.alignment = [r for rows in _map(_align_one, specs, workers) for r in rows]
    out.commands["alignment"] = (
        f"alignment_accuracy.measure_run(spec, distances={ALIGN_DISTANCES!r}) for spec in "
        f"alignment_accuracy.specs(range(1, 4), {laps}, range(1, 4))")
    t1 = time.perf_counter()
    out.seconds["alignment"] = t1 - t0
    say("centreline")
    specs = centreline_accuracy.specs(range(1, 4), laps, range(1, 6))
    out.centreline = [r for rows in _map(centreline_accuracy.measure_run, specs, workers)
                      for r in rows]
    out.commands["centreline"] = f"bench/centreline_accuracy.py --laps {laps}"
    t2 = time.perf_counter()
    out.seconds["centreline"] = t2 - t1
    say("creep")
    names = creep_accuracy.configurations(laps=laps)
    specs = [s for ss in names.values() for s in ss]
    out.creep, out.creep_names = _map(creep_accuracy.measure_run, specs, workers), names
    out.commands["creep"] = f"bench/creep_accuracy.py --laps {laps}"
    t3 = time.perf_counter()
    out.seconds["creep"] = t3 - t2
    say("features")
    configs = feature_accuracy.configurations(laps=laps)
    specs = [s for v in configs.values() for s in v]
    metrics = iter(_map(feature_accuracy.run_one, specs, workers))
    out.features = [feature_accuracy.summarise(name, [next(metrics) for _ in v])
                    for name, v in configs.items()]
    out.commands["features"] = f"bench/feature_accuracy.py --laps {laps}"
    out.seconds["features"] = time.perf_counter() - t3
    return out


def _worst(rows: Sequence, name: str) -> float:
    v = [getattr(r, name) for r in rows if math.isfinite(getattr(r, name))]
    return max(v) if v else math.nan


def _module_rows(m: ModuleResults) -> list[tuple[str, ...]]:
    """Goals rows (measure, configuration, before, now, goal, met, why) of the alignment
    and the feature list."""
    rows: list[tuple[str, ...]] = []
    if m.alignment:
        chain = [r for r in m.alignment if r.distance == "chainage"] or list(m.alignment)
        by_refs: dict[str, list] = {}
        for r in chain:
            by_refs.setdefault(r.refs, []).append(r)
        runs = len({r.run for r in chain})
        cfg = (f"{runs} run{'s' if runs != 1 else ''} (paper circuit 3 and 8 odometers, "
               "random pipelines), slip "
               f"paper, the {chain[0].distance} aligned")
        at = {k: _worst(v, "at_ref_max_m") for k, v in by_refs.items()}
        between = {k: _worst(v, "between_max_pct") for k, v in by_refs.items()}
        span_m = {k: _worst(v, "between_max_m") for k, v in by_refs.items()}
        rows.append((
            "alignment: at references", cfg, "-",
            "; ".join(f"{k}: max {_f(x, '.3f')} m" for k, x in at.items()),
            "within 0.05 m",
            " / ".join(("yes" if x <= 0.05 else "no") if math.isfinite(x) else "-"
                       for x in at.values()),
            "At a marker the error is its timing error (10 ms at about 0.5 m/s: a few mm); "
            "at an as-built bend it is the as-built's own 3 cm plus where the bend list "
            "puts the bend's centre under slip, a few cm: a bend is an anchor good to a "
            "few centimetres, a marker's passage time to millimetres (Alignment section)."))
        rows.append((
            "alignment: between references", cfg, "-",
            "; ".join(f"{k}: max {_f(between[k], '.3f')} % of the span "
                      f"({_f(span_m[k], '.3f')} m)" for k in by_refs),
            "within 0.1 % of the span",
            " / ".join(("yes" if x <= 0.1 else "no") if math.isfinite(x) else "n/a"
                       for x in between.values()),
            "Between two references the error is what the slip does inside the span, which "
            "no reference at its ends can see; spans under 10 m are left out of the "
            "percentage (n/a: no span that long, the bends being a few metres apart), their "
            "worst error in metres is beside it."))
    if m.features:
        for r in m.features:
            if "slip paper, 3 odometers" not in r["name"] and \
                    "slip paper, 8 odometers" not in r["name"]:
                continue
            if "skids" in r["name"]:
                continue
            plural = {"valve": "valves", "branch": "branches", "flange": "flanges",
                      "weld": "welds"}
            found = ", ".join(
                f"{plural[k]} {r[f'{k}_found']} of {r[f'{k}_truth']}"
                for k in plural if r[f"{k}_truth"])
            false = ", ".join(
                f"{k} {r[f'{k}_false']} ({_f(r[f'{k}_false_per_km'], '.1f')} / km)"
                for k in ("valve", "branch", "flange"))
            rows.append((
                "feature list", f"{r['name']} ({r['runs']} run{'s' if r['runs'] != 1 else ''}"
                f", {r['km']:.2f} km)", "-",
                f"found: {found}; false alarms: {false}",
                "measured detection and false-alarm rates (no figure set)",
                "yes (measured)",
                "Valves: every wheel off the wall at once over the slot, which nothing else "
                "in the simulator does; branches: only when a wheel crosses the opening; "
                "flanges and welds have no signature of their own in the simulator (a "
                "bounce like the random ones), so none is found; no false branch without "
                "the skids the preset switches off (Feature list section)."))
    return rows


def _strip_heading(text: str) -> str:
    """``text`` without a leading ``## `` heading line (the document sets its own)."""
    lines = text.strip("\n").splitlines()
    if lines and lines[0].startswith("## "):
        lines = lines[1:]
        while lines and not lines[0].strip():
            lines = lines[1:]
    return "\n".join(lines)


def module_sections(m: ModuleResults) -> list[str]:
    """The markdown lines of the four modules' sections (their own ``section()``
    renderings under this document's headings, each with the call that measured it)."""
    import alignment_accuracy
    import centreline_accuracy
    import creep_accuracy
    import feature_accuracy

    parts = {
        "alignment": (lambda: alignment_accuracy.section(m.alignment, m.commands.get(
            "alignment", "bench/alignment_accuracy.py"))) if m.alignment else None,
        "centreline": (lambda: centreline_accuracy.section(m.centreline, m.commands.get(
            "centreline", centreline_accuracy.COMMAND))) if m.centreline else None,
        "creep": (lambda: creep_accuracy.section(m.creep, m.creep_names, command=m.commands.get(
            "creep"))) if m.creep else None,
        "features": (lambda: feature_accuracy.section(m.features, m.commands.get(
            "features", feature_accuracy.COMMAND))) if m.features else None,
    }
    docs = {"alignment": "docs/alignment.md", "centreline": "docs/centreline.md",
            "creep": "docs/creep.md", "features": "docs/features.md"}
    lines: list[str] = []
    for key, heading in MODULE_HEADINGS.items():
        make = parts[key]
        if make is None:
            continue
        lines += ["", f"## {heading}", "",
                  f"Measured by `bench/{MODULE_FILES[key]}` within this `make accuracy` run "
                  f"({m.seconds.get(key, 0.0):.0f} s wall; {docs[key]} describes the method "
                  "and reads the figures).", "", _strip_heading(make())]
    return lines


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
            f" bias {_f(v['angle_bias'], '+.2f')}; {_share(v['angle_within_2_pct'])} % "
            "within 2 deg")


def _radius(x: Summary) -> str:
    v = x.v
    return (f"mean {_f(v['radius_mean_abs_pct'], '.1f')} %, max "
            f"{_f(v['radius_max_abs_pct'], '.1f')} %; {_share(v['radius_within_5_pct'])} / "
            f"{_share(v['radius_within_10_pct'])} % within 5 / 10 %")


def _direction(x: Summary) -> str:
    v = x.v
    return (f"median {_f(v['direction_median_abs'], '.2f')} deg; "
            f"{_share(v['direction_within_5_pct'])} % within 5 deg; "
            f"{v['direction_wrong']} of {v['pairs']} off by > 30 deg")


def _position(x: Summary) -> str:
    v = x.v
    return (f"edges {_f(v['start_mean_abs_m'], '.3f')} / {_f(v['end_mean_abs_m'], '.3f')} m "
            f"({_share(v['edges_within_5cm_pct'])} % within 0.05 m); chainage "
            f"{_f(v['chainage_start_mean_abs_m'], '.2f')} / "
            f"{_f(v['chainage_end_mean_abs_m'], '.2f')} m")


def _kind(x: Summary, kind: str) -> str:
    a, b = x.kinds.get(kind, (0, 0))
    return f"{a} of {b} found"


def _share(pct: float) -> str:
    """A share in percent, whole numbers, rounded down above 99 (99.7, not 100, when
    one pair in 400 is out)."""
    if not math.isfinite(pct):
        return "-"
    if 99.0 < pct < 100.0:
        return f"{math.floor(pct * 10) / 10:.1f}"
    return f"{pct:.0f}"


def _met_share(pct: float, what: str = "within") -> str:
    """"yes" when every pair is within the goal, else how many are."""
    if not math.isfinite(pct):
        return "-"
    return "yes" if pct >= 100.0 else f"no ({_share(pct)} % {what})"


def _met_count(found: int, total: int) -> str:
    if not total:
        return "-"
    return "yes" if found >= total else f"no ({total - found} of {total} missed)"


def _met_value(mean: float, worst: float, limit: float) -> str:
    """"yes" when the worst run is within ``limit``, "on average" when only the mean
    is, else "no"."""
    if not math.isfinite(worst):
        return "-"
    if abs(worst) <= limit:
        return "yes"
    if abs(mean) <= limit:
        return "on average (not every run)"
    return "no"


def _chainage_text(v: dict) -> str:
    return (f"chainage {_f(v['chainage_mean'], '+.3f')} % (worst "
            f"{_f(v['chainage_worst'], '+.3f')} %)")


def _creep_why(x: Summary) -> str:
    v = x.v
    flagged = v["creep_flagged"]
    return (
        "The chainage (the analysis' distance of record) is the bend-corrected distance "
        "divided by the creep scale (docs/creep.md): the creep common to all wheels, which "
        "no ratio of odometers shows, measured in every bend as the odometers' arc "
        "(bridged through the slip runs) over the IMU's turn divided by the median "
        "curvature of the clean steps, combined over the bends into one factor per run "
        f"(mean {_f(v['creep_scale_mean'], '.4f')}) with its own 1-sigma uncertainty of "
        f"{_f(100 * v['creep_uncertainty_mean'], '.2f')} % per run (mean of the runs' "
        "figures, the IMU's 1 deg of yaw noise over about 30 records a bend): the goal is a "
        "figure for one run, and a run is good only to that uncertainty"
        + (f"; {flagged} of {len(x.runs)} runs flagged (scale 1)" if flagged else "")
        + ". ")


def _issue_rows(s: dict[str, Summary], sections: ModuleResults | None = None
                ) -> list[tuple[str, str, str, str, str, str, str]]:
    """(measure, configuration, before, now, goal, met, why) of issue 11's table. Bends:
    before is the running-median detector, now the fused list; distances: before is
    what the analysis reported before the creep scale (CntS, bend-corrected, best CntL),
    now adds the chainage, the analysis' distance of record, which ``met`` judges. The
    rows of the other modules (alignment, centreline, features) come from ``sections``
    and the analysis' centreline of the runs; their before column is "-"."""
    rows: list[tuple[str, ...]] = []

    def get(name: str) -> Summary | None:
        return s.get(name)

    def before_distance(v: dict) -> str:
        return (f"CntS {_f(v['cnts_mean'], '+.2f')} % (worst {_f(v['cnts_worst'], '+.2f')} "
                f"%); bend-corrected {_f(v['robust_mean'], '+.2f')} %; best CntL "
                f"{_f(v['cntl_mean'], '+.2f')} %")

    for key, n, lim in (("distance_3", 3, 0.3), ("distance_8", 8, 0.1)):
        x = get(_name(n))
        if x:
            v = x.v
            rows.append((
                f"distance, {n} odometers", f"paper circuit, slip paper, {len(x.runs)} seed"
                + ("s" if len(x.runs) != 1 else ""), before_distance(v),
                _chainage_text(v) + "; " + before_distance(v), GOALS[key],
                _met_value(v["chainage_mean"], v["chainage_worst"], lim),
                _creep_why(x)
                + "Before it: CntS is the count of Sd steps of whichever wheel is fastest: "
                f"every wheel's creep ({100 * PAPER.creep:g} % in the preset) takes "
                "distance off it, while in every elbow the outer wheel, which runs 1 + K r c "
                "times the centreline, adds some, and the two only partly cancel; the "
                "bend-corrected distance removes the elbow gain and the slip it can see and "
                "keeps the creep common to all wheels; the long counters keep every wheel's "
                "slip and contact losses"
                + (" (with 8 wheels the fastest is further out, so CntS reads higher)"
                   if n == 8 else "") + "."))
    nones = [get(_name(n, "none")) for n in (3, 4, 8)]
    nones = [x for x in nones if x]
    if nones:
        cntl = max(nones, key=lambda x: abs(x.v["cntl_worst"]))
        before = ("CntS " + ", ".join(f"{_f(x.v['cnts_mean'], '+.2f')} % "
                                      f"({x.name.split(', ')[2]})" for x in nones)
                  + "; bend-corrected worst "
                  + f"{_f(max((x.v['robust_worst'] for x in nones), key=abs), '+.3f')} %"
                  + f"; best CntL worst {_f(cntl.v['cntl_worst'], '+.2f')} %")
        worst = max((x.v["chainage_worst"] for x in nones), key=abs)
        mean = max((x.v["chainage_mean"] for x in nones), key=abs)
        now = ("chainage " + ", ".join(f"{_f(x.v['chainage_mean'], '+.3f')} % "
                                       f"({x.name.split(', ')[2]})" for x in nones)
               + f", worst {_f(worst, '+.3f')} %; " + before)
        unc = max(x.v["creep_uncertainty_mean"] for x in nones)
        rows.append((
            "distance, no slip", "paper circuit, slip none, 3/4/8 odometers", before, now,
            GOALS["distance_none"], _met_value(mean, worst, 0.05),
            "Without slip the bend-corrected distance is exact to a few thousandths of a "
            "percent; the creep scale, measured with no creep there, is 1 only within its "
            f"own uncertainty ({_f(100 * unc, '.2f')} % per run), and the chainage carries "
            "that scatter. CntS still follows the outermost wheel in every elbow, 2 pi r c "
            f"too long per 360 deg of turn (r = {ODOMETER_RADIUS_M:g} m): a few percent "
            "on a 22.46 m lap; each long counter is exact for its own wheel's path, which "
            "differs from the centreline by r times the turn projected on that wheel's "
            "side."))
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
                     _met_share(three.v["angle_within_2_pct"]),
                     "The angle is the IMU heading change across the bend: the mean heading "
                     f"of up to {FP.heading_samples} samples on the straight each side "
                     "(the MTi-30's 1 deg of yaw noise averages to about 0.2 deg), "
                     "which no wheel slip reaches; the median detector summed the "
                     "median K over an arc that slip in the elbows cuts short."))
    if r3:
        rows.append(("bend angle", f"{len(r3.runs)} random pipelines, 3 odometers",
                     *pair(r3, _angle), GOALS["angle"], _met_share(r3.v["angle_within_2_pct"]),
                     "Where two bends touch, the heading at their common edge comes from two "
                     "straight lines fitted to the heading either side, so each gets its own "
                     "turn; the maxima are back-to-back elbows of one radius in one plane "
                     "and direction, one circular arc to both instruments, found as one "
                     "bend with the angle of both."))
    for key, x, n in (("radius_8", eight, 8), ("radius_3", three, 3)):
        if x:
            rows.append((f"bend radius, {n} odometers", "paper circuit, slip paper",
                         *pair(x, _radius), GOALS[key],
                         _met_share(x.v["radius_within_5_pct" if n == 8
                                        else "radius_within_10_pct"]),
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
        eight_n = n.startswith("8")
        rows.append((f"bend radius, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, _radius), GOALS["radius_8" if eight_n else "radius_3"],
                     _met_share(x.v["radius_within_5_pct" if eight_n
                                    else "radius_within_10_pct"]),
                     "As on the test circuit; the field bends' 0.1-0.2 1/m are read through "
                     "the straights' ~0.01 1/m of noise, and merged back-to-back elbows "
                     "count against it."))
    if three:
        rows.append(("bend direction", "paper circuit, slip paper, 3 odometers",
                     *pair(three, _direction), GOALS["direction"],
                     _met_share(three.v["direction_within_5_pct"]),
                     "The direction of the IMU heading change in the gravity frame of the "
                     "mean heading (docs/analysis.md: 0 left, 90 up, 180 right, looking "
                     "downstream); the odometers' phi + roll, tilted by partial slip, is "
                     f"used only below {FP.imu_direction_min_turn_deg:g} deg of turn."))
    if r3:
        rows.append(("bend direction", f"{len(r3.runs)} random pipelines, 3 odometers",
                     *pair(r3, _direction), GOALS["direction"],
                     _met_share(r3.v["direction_within_5_pct"]),
                     "Against the truth's direction in the same gravity-referenced convention "
                     "(the pipeline-frame direction of the simulator twists against gravity "
                     "after inclined straights and 3D bends: "
                     "`odoscope.host.fused_bends.gravity_referenced_elbows`); the misses "
                     "beyond 5 deg are merged back-to-back elbows and bends of a few deg."))
    for x in rnd.values():
        n = x.name.split(", ")[2]
        rows.append((f"field bends R 20-40 D, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, lambda y: f"{y.v['field_found']} of {y.v['field']} found "
                           "(bends >= 5 deg)"), GOALS["field"],
                     _met_count(x.v["field_found"], x.v["field"]),
                     "Candidates are samples whose median curvature vector stands "
                     f"{FP.noise_factor:g} x above the straights' own noise (~0.01 1/m, so "
                     "~0.06 1/m), not above a fixed 1 1/m; a field bend's 0.1-0.2 1/m is "
                     "well clear of it, and its IMU turn of 5 deg or more passes the "
                     f"{FP.min_turn_deg:g} deg check."))
        rows.append((f"opposite elbows, no spool, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, lambda y: f"{y.v['opposite_found']} of {y.v['opposite']} "
                           "found"), GOALS["opposite"],
                     _met_count(x.v["opposite_found"], x.v["opposite"]),
                     "The curvature vector turns by 180 deg at the joint: the run is cut "
                     f"where the direction before and after differ by more than "
                     f"{FP.split_deg:g} deg, and each part gets its own IMU turn."))
        found, total = x.kinds.get("back-to-back", (0, 0))
        rows.append((f"back-to-back elbows, {n}", f"{len(x.runs)} random pipelines",
                     *pair(x, lambda y: _kind(y, "back-to-back")), GOALS["opposite"],
                     _met_count(found, total),
                     "Pairs rolled out of plane are cut like opposite elbows (a 90 deg "
                     "change); pairs of one radius in one plane and direction are one "
                     "circular arc to both instruments: one bend, paired with one of the "
                     "two elbows (only the weld between them marks the joint)."))
    if not rnd:
        rows.append(("field bends, opposite elbows", "random pipelines", "not measured",
                     "not measured", f"{GOALS['field']}; {GOALS['opposite']}", "-",
                     "odoscope.sim.random_pipeline was not there when this table was made, "
                     "so this row is left out."))
    for x, cfg in ((three, "paper circuit, slip paper, 3 odometers"),
                   (r3, f"{len(r3.runs) if r3 else 0} random pipelines, 3 odometers")):
        if x:
            rows.append(("bend position (start, end)", cfg, *pair(x, _position),
                         GOALS["position"],
                         _met_share(x.v["chainage_within_5cm_pct"], "of the chainages within"),
                         "Edges: the median curvature vector crosses the noise-relative "
                         "threshold near each edge; the edge is then put on the raw samples: "
                         "the start just after the last straight sample before the bend, the "
                         "end on its last bend-like sample, as the wheels bounce from the "
                         "welds at a fitting's ends on (within a few mm without slip"
                         + (f": {_f(none3.v['start_mean_abs_m'], '.3f')} / "
                            f"{_f(none3.v['end_mean_abs_m'], '.3f')} m with slip none"
                            if none3 else "")
                         + "). Chainage (what the bend list reports, judged here): the fused "
                         "list's start and end are on the analysis' chainage (the "
                         "creep-corrected distance: start the chainage before the bend's "
                         "first record, end at its last; the median detector's on CntS), "
                         "so they carry the chainage's error where the bend lies, the creep "
                         "scale's uncertainty times the distance run; only references "
                         "remove it (alignment rows below)."))
    fa_now = sum(x.v["false_alarms"] for x in s.values())
    fa_before = sum(x.baseline.v["false_alarms"] for x in s.values() if x.baseline)
    rows.append(("false alarms", "every configuration", f"{fa_before}", f"{fa_now}",
                 "none new", "yes" if fa_now <= fa_before else "no",
                 "A candidate is kept only when the IMU turns by at least "
                 f"{FP.min_turn_deg:g} deg, {FP.turn_sigma:g} x its own noise and "
                 f"{FP.min_turn_ratio:g} x the odometers' angle: flanges, valves, branches "
                 "and slip bursts are curvature to the odometers only."))
    if sections is not None:
        rows += _module_rows(sections)
    rows += _centreline_rows(three, s)
    rows.append(("analyze at scale", "100 km, 8 odometers (10 M records)", "-",
                 "not measured here: docs/analysis.md (\"At scale\") and "
                 "docs/BENCHMARKS.md (`make bench`, `bench/analyze_scale.py`)",
                 "< 1 GB peak, >= 1 M samples/s", "see docs/analysis.md",
                 "Measured on synthetic raw dumps of 20 and 100 km through the CLI in a "
                 "child process (wall time, VmHWM), not on the simulator's runs."))
    return rows


def _centreline_rows(three: Summary | None, s: dict[str, Summary]) -> list[tuple[str, ...]]:
    """The goals rows of the analysis' own centreline (on the chainage)."""
    rows: list[tuple[str, ...]] = []
    r3 = next((x for k, x in s.items() if k.startswith("random pipelines")
               and "3 odometers" in k), None)
    for x, cfg in ((three, "paper circuit, slip paper, 3 odometers"),
                   (r3, f"{len(r3.runs) if r3 else 0} random pipelines, 3 odometers")):
        if x is None or not math.isfinite(x.v["centreline_3d_max_m"]):
            continue
        v = x.v
        closure = (f"; lap closure max {_f(v['centreline_closure_max_m'], '.3f')} m"
                   if math.isfinite(v["centreline_closure_max_m"]) else "")
        rows.append((
            "centreline (3D, on the chainage)", cfg, "-",
            f"3D max {_f(v['centreline_3d_max_m'], '.3f')} m, at the end "
            f"{_f(v['centreline_3d_end_mean_m'], '.3f')} m (mean){closure}",
            "its error against the truth reported (no figure set)", "yes (reported)",
            "The line is integrated from the IMU yaw and pitch over the chainage: with the "
            "true distance it stays within a few cm (the yaw noise as a random walk, "
            "Centreline section), so what is left is the chainage's own error along the "
            "line; anchors (references) hold it."))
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
           workers: int, date: str | None = None, machine: str | None = None,
           modules: ModuleResults | None = None, commit: str | None = None) -> str:
    """The markdown of docs/ACCURACY.md for these summaries (and, with ``modules``, the
    four modules' goals rows and sections after the existing ones; ``commit``: the
    commit measured)."""
    s = {x.name: x for x in summaries}
    paper_runs = [r for x in summaries for r in x.runs if r.spec.circuit == PAPER_CIRCUIT]
    n_laps = paper_runs[0].spec.laps if paper_runs else 0
    laps = (f"{n_laps} lap{'s' if n_laps != 1 else ''} of the test circuit, "
            f"{paper_runs[0].truth_m:.1f} m" if paper_runs else "the test circuit")
    date = date or datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    n_mod = len(modules.seconds) if modules is not None else 0
    lines = [
        "# Accuracy",
        "",
        "How far the host analysis' distance and bend list are from the simulator's truth,",
        "against the goals of issue 11 (\"Accuracy beyond the paper\"). Every figure below",
        "comes from the command, machine and date given here; the whole file is written by",
        "`bench/accuracy.py` (docs/analysis.md describes the estimators it measures,",
        "docs/simulator.md the simulator and its slip presets).",
        "",
        f"Command: `{command}` (`make accuracy`). Date: {date}. "
        + (f"Commit measured: {commit}. " if commit else "")
        + f"Machine: {machine or _machine()}. {sum(len(x.runs) for x in summaries)} runs "
        "for the distance and bend tables"
        + (f", then the {n_mod} modules' own runs (alignment, centreline, creep scale, "
           "feature list; their sections below)" if n_mod else "")
        + f", {wall_s:.0f} s in all with {workers} worker processes.",
        "",
        "Each run is simulated by the model engine exactly as `odoscope simulate` records "
        "it (simulator, golden model, image), decoded and analysed as `odoscope analyze` "
        "does, with the run's truth; the bends are paired with the truth's elbows by the "
        "analysis' own matcher (overlap or centres within 0.5 m). Errors are measured "
        "minus true.",
        "",
        "## Before, now and the goal",
        "",
        "Every goal of issue 11. Bend rows: before is the running-median detector "
        "(`bend_detector=\"median\"`, the bend list until the fused one: a fixed 1 1/m "
        "threshold on the median K, CntS positions), now the fused bend list `odoscope "
        "analyze` writes (docs/analysis.md, \"Bend list\"), on the same runs and analyses. "
        "Distance rows: before is what the analysis reported before the creep scale (CntS, "
        "the bend-corrected distance, the best CntL), now adds the chainage, the analysis' "
        "distance of record (`result.chainage_m`, report.json's `chainage`: here the "
        "creep-corrected distance, docs/creep.md), which the met column judges. The "
        "alignment, centreline and feature rows are new measures (before: -). Met: yes "
        "when every run or pair is within the goal; \"on average\" when only the mean over "
        "the runs is.",
        "",
        "| measure | configuration | before | now | goal | met | why the figure is what "
        "it is |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in _issue_rows(s, modules):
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
        "odometers (docs/analysis.md); chainage: the analysis' distance of record, the "
        "bend-corrected distance divided by the creep scale measured in the bends "
        "(docs/creep.md; the bend-corrected distance where the scale is flagged, counted "
        "in the flagged column), with the scale (mean over the runs) and its per-run "
        "1-sigma uncertainty (mean of the runs' own figures).",
        "",
        "| configuration | runs | CntS mean | CntS range | CntS worst | bend-corrected mean "
        "| bend-corrected worst | chainage mean | chainage range | chainage worst "
        "| creep scale (1-sigma) | flagged | best CntL mean | best CntL worst |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
        "| ---: | ---: |",
    ]
    for x in summaries:
        v = x.v
        lines.append(
            f"| {x.name} | {len(x.runs)} | {_f(v['cnts_mean'], '+.3f')} % | "
            f"{_f(v['cnts_min'], '+.2f')} .. {_f(v['cnts_max'], '+.2f')} | "
            f"{_f(v['cnts_worst'], '+.3f')} % | {_f(v['robust_mean'], '+.3f')} % | "
            f"{_f(v['robust_worst'], '+.3f')} % | {_f(v['chainage_mean'], '+.3f')} % | "
            f"{_f(v['chainage_min'], '+.2f')} .. {_f(v['chainage_max'], '+.2f')} | "
            f"{_f(v['chainage_worst'], '+.3f')} % | {_f(v['creep_scale_mean'], '.4f')} "
            f"({_f(100 * v['creep_uncertainty_mean'], '.2f')} %) | {v['creep_flagged']} | "
            f"{_f(v['cntl_mean'], '+.2f')} % | {_f(v['cntl_worst'], '+.2f')} % |")
    lines += [
        "",
        "## Bends: detection and position",
        "",
        "Elbows of all runs; hits are elbows paired with a detected bend, false alarms "
        "detected bends paired with none. Edge error: the true distance at the detected "
        "bend's first and last sample against the elbow's start and end (what the "
        "detector places); chainage error: the bend list's start and end as `odoscope "
        "analyze` reports them (the fused list: on the analysis' chainage, the "
        "creep-corrected distance, start before the bend's first record and end at its "
        "last; the median detector: on CntS) against the elbow's true start and end "
        "(what an ILI bend list reports; no references, so it holds the chainage's "
        "error at the bend). Means of the "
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
    if modules is not None:
        if modules.seconds:
            lines += ["", "The modules' sections below, wall time: " + ", ".join(
                f"{MODULE_HEADINGS[k].lower()} {sec:.0f} s"
                for k, sec in modules.seconds.items()) + "."]
        lines += module_sections(modules)
    return "\n".join(lines) + "\n"


def _commit() -> str | None:
    """The checkout's commit (short hash), with a note when the measured sources
    (host/, sim/, bench/) differ from it; None outside a git checkout."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "host", "sim",
                                "bench"], cwd=root, capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + (" (with local changes in host/, sim/ or bench/)" if dirty else "")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None,
                   help="write the markdown here (default: print it)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--seeds", type=int, default=5, help="seeds 1..N per configuration")
    p.add_argument("--laps", type=int, default=10, help="laps of the paper circuit")
    p.add_argument("--random", type=int, default=20,
                   help="random pipelines per odometer count (0: none)")
    p.add_argument("--commit", default=None,
                   help="the commit measured, stated in the document (default: the git "
                   "checkout's HEAD; for an export without git, e.g. `git archive`)")
    p.add_argument("--only-bends", action="store_true",
                   help="the distance and bend tables only (skip the alignment, "
                   "centreline, creep-scale and feature modules)")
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
    if sys.stderr.isatty():
        print(file=sys.stderr)
    modules = None
    if not a.only_bends:
        modules = run_modules(workers=a.workers, laps=a.laps, progress=lambda name: print(
            f"module {name}", file=sys.stderr) if sys.stderr.isatty() else None)
    wall = time.perf_counter() - t0
    summaries, k = [], 0
    for name, runs in configs.items():
        summaries.append(summarise(name, results[k:k + len(runs)]))
        k += len(runs)
    args = " ".join(argv if argv is not None else sys.argv[1:])
    text = render(summaries, command=f"bench/accuracy.py {args}".strip(), wall_s=wall,
                  workers=a.workers, modules=modules,
                  commit=a.commit or _commit())
    if a.out is None:
        print(text, end="")
    else:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)
        print(f"wrote {a.out}: {len(specs)} runs in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    # run as the module ``accuracy`` (the modules import it by that name), not __main__
    if str(Path(__file__).resolve().parent) not in sys.path:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
    import accuracy

    raise SystemExit(accuracy.main())
