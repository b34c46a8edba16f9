"""Analysis of a decoded image: distance, curvature, strain, bends, laps, tables and plots.

:func:`analyze` is the one entry point (the CLI's ``odoscope analyze`` calls it). From
an :class:`~odoscope.host.reader.Image` (and optionally the run's
:class:`~odoscope.host.truth.Truth`) it computes, vectorised over all samples:

- distances (:mod:`odoscope.host.distance`): CntL of each odometer, CntS, and their
  errors against the truth;
- the curvature profile (:func:`curvature_profile`): per-sample K and phi from each
  enabled odometer's displacement since the previous record (eqs. 14-17 through
  :func:`odoscope.host.curvature.curvature`), the paper's 20-sample moving average,
  the running median used by the bend detector, the absolute direction phi + IMU roll
  and the bending strain K OD / 2;
- the bend list: by default the fused list of :mod:`odoscope.host.fused_bends`
  (odometer curvature for the edges, IMU heading for angle and direction, positions on
  the bend-corrected distance), or the running-median detector of
  :mod:`odoscope.host.bends` (``bend_detector="median"``, for comparison); with truth,
  its match against the known elbows (directions gravity referenced,
  :func:`odoscope.host.fused_bends.gravity_referenced_elbows`);
- laps: from ``truth.lap`` when the truth is known, else from ``lap_length_m`` on CntS,
  else one lap (0) for the whole run.

With ``out_dir`` it writes ``report.json``, ``bends.csv`` and ``bends.json`` (the ILI
bend list, :class:`odoscope.host.fused_bends.BendReport`), ``samples.csv`` and the
PNG plots (:mod:`odoscope.host.plots`); the returned :class:`AnalysisResult` lists
them in ``files``.
"""

# Ref: paper sec. 2.2, eqs. 14-17 (K and phi from the odometer displacements).
# Ref: paper sec. 3, Figs. 21-25 (roll/yaw, CntL vs CntS, per-lap curvature, 20-point
#      moving average against the ideal curvature).

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .alignment import Alignment, Reference, ReferenceList, align, bend_entries, read_references
from .bends import Bend, BendMatch, BendParams, detect_bends, detector_median, match_bends
from .centreline import CentrelineReport, analysis_centreline
from .creep_scale import CreepScale, creep_scale
from .curvature import curvature
from .distance import Distances, distances, truth_step_at, unique_records
from .features import Features, detect_features
from .format import FormatError, SessionHeader, Status
from .fused_bends import (
    BendReport,
    FusedBendParams,
    bend_report,
    detect_fused_bends,
    gravity_referenced_elbows,
)
from .reader import DecodeReport, Image
from .robust_distance import RobustDistance, RobustDistanceErrors, robust_distance
from .truth import Truth

__all__ = [
    "AnalysisResult",
    "CurvatureProfile",
    "analyze",
    "curvature_profile",
    "moving_average",
]

Progress = Callable[[str, float], None]

ODOMETER_LETTERS = "ABCDEFGHIJKLMNOP"

#: Rows processed at a time by the per-sample stages (a multiple of the curvature's own
#: block, so that the curvature of every row is computed exactly as in one call).
ROWS = 1 << 16

#: Above this many samples ``samples="auto"`` writes ``samples.npz`` instead of
#: ``samples.csv``: a spreadsheet holds 1,048,576 rows, header included, and the text
#: costs about 5 us a row (docs/analysis.md, "At scale").
SAMPLES_CSV_MAX_ROWS = 1_048_575

SAMPLE_FORMATS = ("auto", "csv", "npz", "none")


@dataclass
class CurvatureProfile:
    """Per-sample curvature of M samples.

    - ``k`` (M,): raw curvature, 1/m; NaN where undefined (fewer than 3 enabled
      odometers, or no odometer moved since the previous record).
    - ``phi_deg`` (M,): its direction in the tool frame, [0, 360) (NaN as ``k``).
    - ``k_smooth`` (M,): centred moving average of ``k`` over ``smooth_window`` samples
      (paper Fig. 25: 20 samples).
    - ``k_median`` (M,): centred running median over ``median_window`` samples of ``k``
      without its physically impossible samples (the bend detector's input,
      :func:`odoscope.host.bends.detector_median`).
    - ``direction_deg`` (M,): absolute direction, ``phi + IMU roll`` wrapped to
      [0, 360); NaN where the IMU data are stale or phi is undefined.
    - ``strain`` (M,): bending strain ``K OD / 2`` (dimensionless), NaN if the OD is
      unknown; ``outer_diameter_m`` the OD used (0 if unknown).
    - ``used`` (N,) bool: odometers that entered the curvature.
    """

    k: np.ndarray
    phi_deg: np.ndarray
    k_smooth: np.ndarray
    k_median: np.ndarray
    direction_deg: np.ndarray
    strain: np.ndarray
    smooth_window: int
    median_window: int
    outer_diameter_m: float
    used: np.ndarray


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (samples ``i - window // 2`` to
    ``i - window // 2 + window - 1``), ignoring NaNs; near the ends the window shrinks
    to the samples that exist. A window of only NaNs gives NaN."""
    x = np.asarray(x, dtype=np.float64)
    if window < 1:
        raise ValueError(f"window must be positive, not {window}")
    m = len(x)
    if m == 0 or window == 1:
        return x.copy()
    ok = np.isfinite(x)
    c = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    n = np.concatenate([[0], np.cumsum(ok)])
    out = np.empty(m)
    for a in range(0, m, ROWS):  # blocks of rows: the index temporaries stay small
        i = np.arange(a, min(a + ROWS, m))
        lo = np.clip(i - window // 2, 0, m)
        hi = np.clip(i - window // 2 + window, 0, m)
        cnt = n[hi] - n[lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[a : a + len(i)] = np.where(cnt > 0, (c[hi] - c[lo]) / cnt, np.nan)
    return out


def curvature_profile(header: SessionHeader, dist: Distances, roll_deg: np.ndarray,
                      imu_valid: np.ndarray | None = None, *, smooth_window: int = 20,
                      bend_params: BendParams | None = None,
                      outer_diameter_m: float | None = None) -> CurvatureProfile:
    """The curvature of every sample from the displacements in ``dist``.

    Only enabled odometers are used, with the header's angles and radius; with fewer
    than 3 the curvature is NaN throughout. ``roll_deg`` (M,) is the IMU roll of each
    record; ``imu_valid`` (M,) marks records whose IMU fields are valid (default: all).
    ``bend_params`` sets the running median (:func:`odoscope.host.bends.detector_median`);
    ``outer_diameter_m`` overrides the header's pipe OD for the strain.
    """
    bp = bend_params or BendParams()
    m = dist.n_samples
    used = dist.enabled.copy()
    k = np.full(m, np.nan)
    phi = np.full(m, np.nan)
    if used.sum() >= 3 and m:
        angles = np.radians(np.asarray(header.angle_deg, dtype=np.float64)[used])
        for a in range(0, m, ROWS):  # never the whole (M, N) displacement array
            b = min(a + ROWS, m)
            disp = dist.displacement(slice(a, b), used)
            kk, pp = curvature(disp, header.odometer_radius_m, angles)
            moved = np.any(disp != 0.0, axis=1) & (disp.sum(axis=1) != 0.0)
            k[a:b] = np.where(moved, kk, np.nan)
            phi[a:b] = np.where(moved, np.degrees(pp), np.nan)
    else:
        used[:] = False
    od = header.pipe_outer_diameter_m if outer_diameter_m is None else outer_diameter_m
    od = float(od) if od and od > 0 else 0.0
    roll = np.asarray(roll_deg, dtype=np.float64)
    valid = np.ones(m, bool) if imu_valid is None else np.asarray(imu_valid, bool)
    direction = np.where(valid & np.isfinite(roll), (phi + roll) % 360.0, np.nan)
    direction[direction >= 360.0] = 0.0  # a tiny negative sum wraps to 360.0
    return CurvatureProfile(
        k=k, phi_deg=phi, k_smooth=moving_average(k, smooth_window),
        k_median=detector_median(k, header.odometer_radius_m, bp),
        direction_deg=direction,
        strain=k * od / 2.0 if od > 0 else np.full(m, np.nan),
        smooth_window=smooth_window, median_window=bp.median_window, outer_diameter_m=od,
        used=used)


@dataclass
class AnalysisResult:
    """Everything :func:`analyze` computed, and the files it wrote.

    - ``header``, ``report``: of the image; ``records``: the records analysed (sorted,
      repeats removed: ``duplicates`` of them).
    - ``distance``: :class:`~odoscope.host.distance.Distances`; ``curvature``:
      :class:`CurvatureProfile`; ``lap`` (M,) int: lap of every sample; ``lap_source``:
      ``"truth"``, ``"lap_length"`` or ``"none"``.
    - ``bends``: the bend list (the fused list unless ``bend_detector="median"``);
      ``match``: :class:`~odoscope.host.bends.BendMatch` against the truth's elbows,
      their directions gravity referenced (None without truth); ``bend_detector``:
      ``"fused"`` or ``"median"``; :meth:`bend_report` the ILI bend list.
    - ``laps``: one dict per lap: ``lap``, ``samples``, ``start_m``, ``end_m``,
      ``cnts_m`` (CntS covered), ``cntl_m`` (per odometer), ``truth_m`` (true length
      or None), ``bends_found``, ``bends_expected`` / ``false_bends`` (None without
      truth), ``max_curvature``, ``max_curvature_smooth``.
    - ``flags``: counts of flagged records (``reverse``, ``qep_error``, ``imu_stale``,
      ``overflow``), ``dropped_samples``, ``duplicate_records``.
    - ``ideal``: the truth's curvature mapped onto CntS, ``(s_m, k)`` at every truth
      step (None without truth), for plots; ``params``: the settings used;
      ``robust``: the bend-corrected, slip-robust distance
      (:class:`~odoscope.host.robust_distance.RobustDistance`, docs/analysis.md; None
      with fewer than 3 enabled odometers or no sample) and ``robust_errors``, its errors
      against the truth (None without truth); ``files``: paths written (empty without
      ``out_dir``).
    - ``creep``: the creep scale measured in the bends
      (:class:`~odoscope.host.creep_scale.CreepScale`, docs/creep.md; None without a
      robust distance); ``alignment``: the map to the references
      (:class:`~odoscope.host.alignment.Alignment`, docs/alignment.md; None without
      references).
    - ``chainage_m`` (M,): the analysis' distance of record, the best one it has:
      ``chainage_source`` ``"aligned"`` (the creep-corrected distance mapped onto the
      references), ``"creep-corrected"`` (the bend-corrected distance divided by the
      creep scale), ``"bend-corrected"`` (when the creep scale is flagged) or ``"cnts"``
      (fewer than 3 odometers). The bend list, the feature list and the centreline are
      placed on it.
    - ``features``: the feature list (:class:`~odoscope.host.features.Features`,
      docs/features.md; None without a robust distance); ``centreline``: the 3D
      centreline (:class:`~odoscope.host.centreline.CentrelineReport`,
      docs/centreline.md; None without valid IMU data).
    """

    header: SessionHeader
    report: DecodeReport
    records: np.ndarray
    duplicates: int
    distance: Distances
    curvature: CurvatureProfile
    lap: np.ndarray
    lap_source: str
    bends: list[Bend]
    match: BendMatch | None
    laps: list[dict]
    flags: dict[str, int]
    ideal: tuple[np.ndarray, np.ndarray] | None
    params: dict
    robust: RobustDistance | None = None
    robust_errors: RobustDistanceErrors | None = None
    files: list[Path] = field(default_factory=list)
    bend_detector: str = "fused"
    creep: CreepScale | None = None
    alignment: Alignment | None = None
    chainage_m: np.ndarray | None = None
    chainage_source: str = "cnts"
    features: Features | None = None
    centreline: CentrelineReport | None = None

    def bend_report(self) -> BendReport:
        """The ILI bend list of ``bends`` (pipe OD from the curvature profile; ``elbow``
        column from the match)."""
        return bend_report(self.bends, self.curvature.outer_diameter_m or None,
                           dict(self.match.pairs) if self.match is not None else None)

    def bends_in_lap(self, lap: int) -> list[Bend]:
        return [b for b in self.bends if b.lap == lap]

    def file(self, name: str) -> Path:
        """The written file called ``name`` (e.g. ``"report.json"``)."""
        for p in self.files:
            if p.name == name:
                return p
        raise KeyError(name)

    def _robust_summary(self) -> dict | None:
        if self.robust is None:
            return None
        out = self.robust.to_dict()
        if self.robust_errors is not None:
            out["errors"] = self.robust_errors.to_dict()
        return out

    def _creep_summary(self) -> dict | None:
        if self.creep is None:
            return None
        return {k: v for k, v in self.creep.to_dict().items() if k != "per_bend"}

    def _chainage_summary(self) -> dict | None:
        c = self.chainage_m
        if c is None or not len(c):
            return None
        out: dict = {"source": self.chainage_source, "total_m": float(c[-1])}
        t = self.distance.truth_m
        if t is not None and len(t) and t[-1] > 0:
            out["error_m"] = float(c[-1] - t[-1])
            out["error_pct"] = 100.0 * float(c[-1] - t[-1]) / float(t[-1])
            out["max_abs_error_m"] = float(np.max(np.abs(c - t)))
        return out

    def summary(self) -> dict:
        """The content of ``report.json`` (JSON-ready, NaN as null)."""
        r = self.report
        k = self.curvature.k
        out = {
            "header": self.header.to_dict(),
            "decode": {
                "summary": r.summary(), "session_id": r.session_id, "selection": r.selection,
                "layout": r.layout, "pages": r.pages, "header_pages": r.header_pages,
                "data_pages": r.data_pages, "erased_pages": r.erased_pages,
                "bad_pages": r.n_bad_pages, "missing_page_seqs": r.missing_page_seqs,
                "records": r.records, "truncated_bytes": r.truncated_bytes,
                "errors": list(r.errors),
            },
            "flags": dict(self.flags),
            "distance": self.distance.to_dict(),
            "robust_distance": self._robust_summary(),
            "creep_scale": self._creep_summary(),
            "chainage": self._chainage_summary(),
            "alignment": self.alignment.to_dict() if self.alignment is not None else None,
            "curvature": {
                "odometers_used": [int(i) for i in np.flatnonzero(self.curvature.used)],
                "max_1_m": _nanmax(k),
                "max_smooth_1_m": _nanmax(self.curvature.k_smooth),
                "max_median_1_m": _nanmax(self.curvature.k_median),
                "undefined_samples": int(np.count_nonzero(~np.isfinite(k))),
                "smooth_window": self.curvature.smooth_window,
                "median_window": self.curvature.median_window,
                "outer_diameter_m": self.curvature.outer_diameter_m or None,
                "max_strain": _nanmax(self.curvature.strain),
            },
            "lap_source": self.lap_source,
            "laps": self.laps,
            "bends": {
                "count": len(self.bends),
                "detector": self.bend_detector,
                "convention": self.bend_report().convention,
                "per_lap": {str(lap["lap"]): [b.to_dict() for b in self.bends_in_lap(lap["lap"])]
                            for lap in self.laps},
            },
            "match": self.match.to_dict() if self.match is not None else None,
            "features": self.features.to_dict() if self.features is not None else None,
            "centreline": self.centreline.to_dict() if self.centreline is not None else None,
            "params": self.params,
            "files": sorted(p.name for p in self.files),
        }
        return _jsonable(out)


def _nanmax(x: np.ndarray) -> float | None:
    return float(np.nanmax(x)) if x.size and np.isfinite(x).any() else None


def _jsonable(x):
    """Plain JSON values: numpy scalars and arrays converted, NaN and inf as None."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def _laps(dist: Distances, truth: Truth | None, lap_length_m: float | None
          ) -> tuple[np.ndarray, str]:
    m = dist.n_samples
    if truth is not None and len(truth.time_s):
        return np.asarray(truth.lap)[truth_step_at(truth, dist.time_s)].astype(np.int64), \
            "truth"
    if lap_length_m is not None:
        if not lap_length_m > 0:
            raise ValueError(f"lap_length_m must be positive, not {lap_length_m}")
        before = dist.cnts_m - dist.ds_m  # CntS at the start of each sample's interval
        return np.maximum(np.floor(before / lap_length_m), 0).astype(np.int64), "lap_length"
    return np.zeros(m, np.int64), "none"


def _lap_rows(dist: Distances, prof: CurvatureProfile, lap: np.ndarray, bends: list[Bend],
              match: BendMatch | None, truth: Truth | None) -> list[dict]:
    rows = []
    expected = per_lap = None
    if match is not None:
        per_lap = match.per_lap()
        expected = {}
        for e in match.elbows:
            expected[e.lap] = expected.get(e.lap, 0) + 1
    laps = np.unique(lap)
    sels = [np.flatnonzero(lap == lp) for lp in laps]
    firsts = np.array([int(sel[0]) for sel in sels], dtype=np.int64)
    lasts = np.array([int(sel[-1]) for sel in sels], dtype=np.int64)
    cnts, ds = dist.cnts_m, dist.ds_m  # ds_m is computed on access: once
    cntl_first, cntl_last = dist.cntl_at(firsts), dist.cntl_at(lasts)
    for j, (lp, sel) in enumerate(zip(laps, sels, strict=True)):
        a, b = int(firsts[j]), int(lasts[j])
        start = float(cnts[a] - ds[a])
        cntl_start = cntl_first[j] - dist.displacement(slice(a, a + 1))[0]
        row = {
            "lap": int(lp), "samples": len(sel), "start_m": start,
            "end_m": float(cnts[b]), "cnts_m": float(cnts[b]) - start,
            "cntl_m": [float(x) for x in cntl_last[j] - cntl_start],
            "truth_m": None, "bends_found": sum(1 for x in bends if x.lap == lp),
            "bends_expected": None, "false_bends": None,
            "max_curvature": _nanmax(prof.k[sel]),
            "max_curvature_smooth": _nanmax(prof.k_smooth[sel]),
        }
        if truth is not None:
            in_lap = np.asarray(truth.lap) == lp
            if in_lap.any():
                dl = np.asarray(truth.distance_m)[in_lap]
                row["truth_m"] = float(dl.max() - dl.min())
        if per_lap is not None and expected is not None:
            row["bends_expected"] = expected.get(int(lp), 0)
            row["false_bends"] = per_lap.get(int(lp), {}).get("false_positives", 0)
            row["hits"] = per_lap.get(int(lp), {}).get("hits", 0)
        rows.append(row)
    return rows


def analyze(
    image: Image,
    truth: Truth | None = None,
    out_dir: str | Path | None = None,
    *,
    progress: Progress | None = None,
    header: SessionHeader | None = None,
    lap_length_m: float | None = None,
    outer_diameter_m: float | None = None,
    smooth_window: int = 20,
    bend_params: BendParams | None = None,
    match_tolerance_m: float = 0.5,
    plots: bool = True,
    samples: str = "auto",
    bend_detector: str = "fused",
    fused_params: FusedBendParams | None = None,
    references: str | Path | ReferenceList | Sequence[Reference] | None = None,
    creep: bool = True,
) -> AnalysisResult:
    """Analyse a decoded image; write the outputs to ``out_dir`` when given.

    Args:
        image: from :func:`odoscope.host.reader.read_image` (records in any order;
            repeated ``sample_index`` values are dropped, the first kept).
        truth: the simulated run's truth: adds errors, laps, ideal curvature and the
            match of the bends against its elbows.
        out_dir: folder for ``report.json``, ``bends.csv``, ``samples.csv`` and the PNGs
            (created if needed); None writes nothing.
        progress: ``progress(stage, fraction)`` called as the work advances, fraction
            of the whole analysis in [0, 1], ending with ``("done", 1.0)``.
        header: calibration to use instead of ``image.header`` (needed when the image
            has no intact session header).
        lap_length_m: without truth, cut laps every ``lap_length_m`` metres of CntS.
        outer_diameter_m: pipe OD for the strain, instead of the header's.
        smooth_window: samples of the moving average (paper: 20).
        bend_params: running-median settings (:class:`~odoscope.host.bends.BendParams`:
            the ``k_median`` column, and the ``"median"`` detector).
        bend_detector: ``"fused"`` (default, :mod:`odoscope.host.fused_bends`) or
            ``"median"`` (:func:`odoscope.host.bends.detect_bends`).
        fused_params: settings of the fused detector
            (:class:`~odoscope.host.fused_bends.FusedBendParams`).
        match_tolerance_m: centre distance within which a bend matches an elbow.
        plots: write the PNGs (with ``out_dir``).
        samples: the per-sample table: ``"csv"`` (``samples.csv``), ``"npz"``
            (``samples.npz``, :func:`write_samples_npz`), ``"auto"`` (default: CSV up to
            :data:`SAMPLES_CSV_MAX_ROWS` samples, NPZ above) or ``"none"``; where it is
            NPZ the centreline's samples are too (``centreline.npz``, and
            ``centreline.json`` without them).
        references: reference positions (a CSV path or a parsed list,
            docs/alignment.md): the creep-corrected distance is aligned to them and the
            chainage is the aligned one (``alignment.csv``, ``alignment-spans.csv``);
            references with a surveyed position (``x_m, y_m, z_m``) hold the centreline
            there.
        creep: divide the bend-corrected distance by the creep scale measured in the
            bends (docs/creep.md); False keeps the bend-corrected distance.

    Raises:
        FormatError: the image has no session header and none is given.
        ValueError: a parameter out of range, or references none of which can be used
            (:class:`~odoscope.host.alignment.ReferenceFileError` for a bad CSV).
    """
    report = progress or (lambda stage, fraction: None)
    hdr = header or image.header
    if hdr is None:
        raise FormatError("the image has no intact session header, so the calibration is "
                          "unknown; pass header=")
    params = bend_params or BendParams()
    if samples not in SAMPLE_FORMATS:
        raise ValueError(f"samples must be one of {', '.join(SAMPLE_FORMATS)}, not "
                         f"{samples!r}")
    if bend_detector not in ("fused", "median"):
        raise ValueError(f"bend_detector must be 'fused' or 'median', not {bend_detector!r}")
    fparams = fused_params or FusedBendParams()
    if isinstance(references, str | Path):
        references = read_references(references)
    report("distance", 0.0)
    records, dups = unique_records(image.records)
    dist = distances(hdr, records, truth)
    report("curvature", 0.15)
    imu_valid = (records["status"].astype(np.int64) & Status.IMU_STALE) == 0
    prof = curvature_profile(hdr, dist, records["imu_roll"], imu_valid,
                             smooth_window=smooth_window, bend_params=params,
                             outer_diameter_m=outer_diameter_m)
    report("bends", 0.35)
    lap, lap_source = _laps(dist, truth, lap_length_m)
    used = prof.used
    robust = (robust_distance(hdr, records, dist=dist)
              if dist.n_samples and int(np.count_nonzero(dist.enabled)) >= 3 else None)
    if bend_detector == "fused":
        bends = detect_fused_bends(
            robust.distance_m if robust is not None else dist.cnts_m, prof.k, prof.phi_deg,
            roll_deg=records["imu_roll"], yaw_deg=records["imu_yaw"],
            pitch_deg=records["imu_pitch"], imu_valid=imu_valid,
            step_m=robust.ds_m if robust is not None else dist.ds_m, laps=lap,
            sample_index=dist.sample_index, true_m=dist.truth_m,
            odometer_radius_m=hdr.odometer_radius_m, params=fparams)
    else:
        bends = detect_bends(
            dist.cnts_m, prof.k, phi_deg=prof.phi_deg, direction_deg=prof.direction_deg,
            laps=lap, sample_index=dist.sample_index, true_m=dist.truth_m,
            odometer_angles_deg=[a for a, u in zip(hdr.angle_deg, used, strict=True) if u],
            odometer_radius_m=hdr.odometer_radius_m,
            yaw_deg=records["imu_yaw"], pitch_deg=records["imu_pitch"], imu_valid=imu_valid,
            k_median=prof.k_median, params=params)
    match = (match_bends(bends, gravity_referenced_elbows(truth),
                         tolerance_m=match_tolerance_m)
             if truth is not None else None)
    ideal = None
    if truth is not None and dist.n_samples >= 2:
        ideal = (np.interp(truth.time_s, dist.time_s, dist.cnts_m),
                 np.asarray(truth.curvature, dtype=np.float64))
    status = records["status"].astype(np.int64)
    flags = {f.name.lower(): int(np.count_nonzero(status & f)) for f in Status}
    flags["dropped_samples"] = dist.n_dropped
    flags["duplicate_records"] = dups
    result = AnalysisResult(
        header=hdr, report=image.report, records=records, duplicates=dups, distance=dist,
        curvature=prof, lap=lap, lap_source=lap_source, bends=bends, match=match,
        laps=_lap_rows(dist, prof, lap, bends, match, truth), flags=flags, ideal=ideal,
        params={"smooth_window": smooth_window, "bend": params.__dict__.copy(),
                "bend_detector": bend_detector, "fused_bend": fparams.__dict__.copy(),
                "match_tolerance_m": match_tolerance_m, "lap_length_m": lap_length_m,
                "outer_diameter_m": prof.outer_diameter_m or None}, robust=robust,
        robust_errors=(robust.errors(truth) if robust is not None and truth is not None
                       else None), bend_detector=bend_detector)
    report("chainage", 0.42)
    _chainage(result, references, creep)
    report("features", 0.46)
    result.features = detect_features(result, result.chainage_m) if robust is not None \
        else None
    anchors = result.alignment.centreline_anchors() if result.alignment is not None else []
    result.centreline = analysis_centreline(result, truth, distance_m=result.chainage_m,
                                            distance_source=result.chainage_source,
                                            anchors=anchors or None)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        report("tables", 0.5)
        result.files.append(write_bends_csv(result, out / "bends.csv"))
        result.files.append(result.bend_report().write_json(out / "bends.json"))
        kind = samples
        if kind == "auto":
            kind = "csv" if dist.n_samples <= SAMPLES_CSV_MAX_ROWS else "npz"
        if kind == "csv":
            result.files.append(write_samples_csv(result, out / "samples.csv"))
        elif kind == "npz":
            result.files.append(write_samples_npz(result, out / "samples.npz"))
        if result.creep is not None:
            result.files.append(result.creep.write_csv(out / "creep_bends.csv"))
        if result.alignment is not None:
            result.files.append(result.alignment.write_csv(out / "alignment.csv"))
            result.files.append(result.alignment.write_spans_csv(out / "alignment-spans.csv"))
        if result.features is not None:
            result.files.append(result.features.write_csv(out / "features.csv"))
            result.files.append(result.features.write_json(out / "features.json"))
        if result.centreline is not None:
            # the centreline's samples follow the samples table: NPZ where it is NPZ
            result.files.extend(result.centreline.write(
                out, plot=plots, table="npz" if kind == "npz" else "csv"))
        if plots:
            from . import plots as plotting

            def sub(stage: str, fraction: float) -> None:
                report(stage, 0.6 + 0.4 * fraction)

            result.files.extend(plotting.plot_all(result, out, progress=sub))
        path = out / "report.json"
        result.files.append(path)
        path.write_text(json.dumps(result.summary(), indent=2, allow_nan=False) + "\n")
    report("done", 1.0)
    return result


def _chainage(result: AnalysisResult, references, creep: bool) -> None:
    """Set ``result.creep``, ``result.alignment``, ``result.chainage_m`` and
    ``result.chainage_source``, and move the bend list onto the chainage (module doc of
    :class:`AnalysisResult`): start = the chainage before the bend's first record, end =
    that of its last; the radius, angle and direction do not depend on it."""
    dist, robust = result.distance, result.robust
    if robust is None:
        chain, source = np.asarray(dist.cnts_m, dtype=np.float64), "cnts"
    else:
        chain, source = np.asarray(robust.distance_m, dtype=np.float64), "bend-corrected"
        if creep:
            result.creep = creep_scale(result)
            if result.creep.method != "none":
                chain, source = np.asarray(result.creep.distance_m, np.float64), \
                    "creep-corrected"
    start = 0.0
    if references is not None:
        result.alignment = align(references, time_s=dist.time_s, distance_m=chain,
                                 sample_index=dist.sample_index,
                                 entries=bend_entries(result.bends, chain))
        start = float(result.alignment.apply(np.zeros(1))[0])
        chain, source = result.alignment.apply(chain), "aligned"
    result.chainage_m, result.chainage_source = chain, source
    if result.bend_detector != "fused":  # the running-median detector's stay on CntS
        return
    moved = []
    for b in result.bends:
        lo = float(chain[b.first - 1]) if b.first > 0 else start
        hi = float(chain[b.last])
        lo, hi = min(lo, hi), max(lo, hi)
        moved.append(replace(b, start_m=lo, end_m=hi, length_m=hi - lo, arc_length_m=hi - lo))
    result.bends[:] = moved


def write_bends_csv(result: AnalysisResult, path: str | Path) -> Path:
    """The ILI bend list as CSV (:meth:`AnalysisResult.bend_report`: columns
    :data:`odoscope.host.fused_bends.BEND_REPORT_COLUMNS`, units in the names, ``elbow``
    the index of the matched truth elbow among the truth's elbows, empty if none or no
    truth)."""
    return result.bend_report().write_csv(path)


def _sample_spec(result: AnalysisResult) -> list[tuple[str, str, str]]:
    """(name, printf format, npz dtype) of every column of the samples table."""
    d = result.distance
    spec = [("record", "%d", "<i8"), ("sample_index", "%d", "<i8"), ("position", "%d", "<i8"),
            ("status", "%d", "<i8"), ("lap", "%d", "<i8"), ("time_s", "%.6f", "<f8"),
            ("cnts_m", "%.6f", "<f8")]
    spec += [(f"cntl_{ODOMETER_LETTERS[i]}_m", "%.6f", "<f8") for i in range(d.n_odometers)]
    spec += [("k", "%.6g", "<f8"), ("k_smooth", "%.6g", "<f8"), ("k_median", "%.6g", "<f8"),
             ("phi_deg", "%.3f", "<f8"), ("direction_deg", "%.3f", "<f8"),
             ("strain", "%.6g", "<f8"), ("roll_deg", "%.4f", "<f4"),
             ("pitch_deg", "%.4f", "<f4"), ("yaw_deg", "%.4f", "<f4")]
    if result.robust is not None:
        spec += [("robust_m", "%.6f", "<f8"), ("robust_confidence", "%.3f", "<f8")]
    if result.chainage_m is not None:
        spec.append(("chainage_m", "%.6f", "<f8"))
    if d.truth_m is not None:
        spec.append(("truth_m", "%.6f", "<f8"))
    return spec


class _SampleRows:
    """The samples table's columns for consecutive blocks of rows, from the stored
    arrays and the records (the per-wheel CntL carried from block to block as exact
    integer counts, so nothing of size (M, N) is ever built)."""

    def __init__(self, result: AnalysisResult) -> None:
        self.result = result
        d = result.distance
        self.counts = np.zeros(d.n_odometers, np.int64)  # counts before the next block
        self.robust_m = 0.0
        self.next = 0

    def block(self, a: int, b: int) -> dict[str, np.ndarray]:
        """Columns of rows ``a:b``; blocks must be asked for in order, from row 0."""
        if a != self.next:
            raise ValueError("blocks must follow each other")
        r = self.result
        d, p, rec = r.distance, r.curvature, r.records
        cols: dict[str, np.ndarray] = {
            "record": np.arange(a, b), "sample_index": rec["sample_index"][a:b],
            "position": rec["position"][a:b], "status": rec["status"][a:b],
            "lap": r.lap[a:b], "time_s": d.time_s[a:b], "cnts_m": d.cnts_m[a:b]}
        steps = d.steps(slice(a, b))
        counts = np.cumsum(steps, axis=0) + self.counts
        if b > a:
            self.counts = counts[-1].copy()
        for i in range(d.n_odometers):
            cols[f"cntl_{ODOMETER_LETTERS[i]}_m"] = counts[:, i] / d.counts_per_m[i]
        cols.update(k=p.k[a:b], k_smooth=p.k_smooth[a:b], k_median=p.k_median[a:b],
                    phi_deg=p.phi_deg[a:b], direction_deg=p.direction_deg[a:b],
                    strain=p.strain[a:b], roll_deg=rec["imu_roll"][a:b],
                    pitch_deg=rec["imu_pitch"][a:b], yaw_deg=rec["imu_yaw"][a:b])
        if r.robust is not None:
            ds = r.robust.ds_m[a:b]
            # the cumulative sum continued from the previous block, as one np.cumsum
            run = np.cumsum(np.concatenate([[self.robust_m], ds]))[1:] if a else np.cumsum(ds)
            if b > a:
                self.robust_m = float(run[-1])
            cols["robust_m"] = run
            cols["robust_confidence"] = r.robust.confidence[a:b]
        if r.chainage_m is not None:
            cols["chainage_m"] = r.chainage_m[a:b]
        if d.truth_m is not None:
            cols["truth_m"] = d.truth_m[a:b]
        self.next = b
        return cols


def sample_columns(result: AnalysisResult) -> tuple[list[str], np.ndarray, list[str]]:
    """(names, (M, C) float64 table, printf formats) of ``samples.csv``, whole (8 M C
    bytes: the writers go block by block instead)."""
    spec = _sample_spec(result)
    m = result.distance.n_samples
    cols = _SampleRows(result).block(0, m)
    table = np.column_stack([np.asarray(cols[name], dtype=np.float64) for name, _, _ in spec]) \
        if m else np.zeros((0, len(spec)))
    return [c[0] for c in spec], table, [c[1] for c in spec]


def write_samples_csv(result: AnalysisResult, path: str | Path) -> Path:
    """The per-sample table as CSV (columns from :func:`sample_columns`: record,
    sample_index, position, status, lap, time_s, cnts_m, cntl_<A..>_m, k, k_smooth,
    k_median, phi_deg, direction_deg, strain, roll/pitch/yaw_deg, [robust_m,
    robust_confidence], [chainage_m], [truth_m]); NaN is written as ``nan``. Written :data:`ROWS`
    rows at a time (the bytes of ``numpy.savetxt`` of the whole table)."""
    path = Path(path)
    spec = _sample_spec(result)
    line = ",".join(c[1] for c in spec)
    rows = _SampleRows(result)
    m = result.distance.n_samples
    with open(path, "w") as f:
        f.write(",".join(c[0] for c in spec) + "\n")
        for a in range(0, m, ROWS):
            cols = rows.block(a, min(a + ROWS, m))
            table = np.column_stack([np.asarray(cols[name], dtype=np.float64)
                                     for name, _, _ in spec])
            f.write("".join([line % tuple(r) + "\n" for r in table.tolist()]))
    return path


def write_samples_npz(result: AnalysisResult, path: str | Path) -> Path:
    """The per-sample table as an uncompressed NPZ (``numpy.load``): one array per
    column of :func:`sample_columns`, same names, int64 for the integer columns, the
    IMU angles as the records' float32, float64 otherwise (the values the CSV prints,
    unrounded). Written column by column: one column in memory at a time."""
    import zipfile

    path = Path(path)
    spec = _sample_spec(result)
    m = result.distance.n_samples
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
        for name, _, dtype in spec:
            column = np.ascontiguousarray(_sample_column(result, name, m), dtype=dtype)
            with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, column, allow_pickle=False)
            del column
    return path


def _sample_column(result: AnalysisResult, name: str, m: int) -> np.ndarray:
    """One whole column of the samples table (the values :class:`_SampleRows` gives)."""
    d, p, rec = result.distance, result.curvature, result.records
    if name == "record":
        return np.arange(m)
    if name in ("sample_index", "position", "status"):
        return rec[name]
    if name == "lap":
        return result.lap
    if name.startswith("cntl_"):
        return d.cntl_column(ODOMETER_LETTERS.index(name[5]))
    if name in ("roll_deg", "pitch_deg", "yaw_deg"):
        return rec["imu_" + name[: -len("_deg")]]
    if name in ("time_s", "cnts_m", "truth_m"):
        return getattr(d, name)
    if name == "robust_m":
        return result.robust.distance_m
    if name == "robust_confidence":
        return result.robust.confidence
    if name == "chainage_m":
        return result.chainage_m
    return getattr(p, name)
