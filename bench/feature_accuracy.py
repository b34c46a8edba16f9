"""Detection and false-alarm rates of the feature list against the simulator's truth.

``.venv/bin/python bench/feature_accuracy.py`` prints the markdown section of
docs/features.md (``--out FILE`` writes it). Every run is recorded and analysed exactly
as bench/accuracy.py does it (:class:`accuracy.RunSpec`; the simulator, the golden
model, an image written and read back, :func:`odoscope.host.analysis.analyze` with the
truth), then :func:`odoscope.host.features.detect_features` lists the features.

Matching (:func:`measure_run`): a detected feature covers, on the *true* centreline
distance, the interval from the truth at the record before its first sample to the
truth at its last sample (so the odometry's own drift does not decide the match). It
matches a truth feature of the same kind when that interval comes within
``tolerance_m`` of the feature's [start, end]. A truth feature is found when some
detection matches it; a detection that matches none of its kind is a false alarm
(whatever else lies there, which :attr:`FeatureRunMetrics.false_on` records).
Branches an odometer crossed are those with a ``branch`` slip event of the run
(:class:`odoscope.sim.slip.SlipEvents`): no wheel under the opening, no signature.
Clock errors compare the detected clock position with the branch's true one (its
azimuth turned into a clock position against gravity with the pipeline's frame at the
branch, as the IMU roll measures it).

Joints (flanges and welds) have no signature of their own in the simulator (a bounce at
the joint, like the random ones elsewhere, docs/simulator.md): beside the detector's
rates, ``joint_contact`` counts the joints with a contact loss (an event the detector
set aside as a bounce) within the tolerance and ``background_contact_per_m`` the
contact losses per metre away from every feature, to show that.
"""

# Ref: docs/features.md (the section this script writes), docs/simulator.md (what the
# Ref:   simulator's fittings do to the wheels), bench/accuracy.py (the recording chain).
# Ref: paper sec. 3 (flanges, gates and 4-6 in branches; branches ~5 1/m).

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy import (
    PAPER_CIRCUIT,
    RANDOM_LENGTH_M,
    RunSpec,
    analysed,
    random_available,
)

from odoscope.host.analysis import AnalysisResult
from odoscope.host.features import Features, clock_deg, detect_features
from odoscope.host.truth import Truth
from odoscope.sim.pipeline import Pipeline
from odoscope.sim.slip import CAUSES, PAPER, SlipEvents, SlipModel

__all__ = ["KINDS", "FeatureRunMetrics", "analysed", "configurations", "measure_run",
           "run_one", "section", "skid_model", "summarise", "true_clock_deg"]

#: Truth kinds measured (``weld`` has no detector kind: its detection rate is 0).
KINDS = ("flange", "branch", "valve", "weld")
#: Default match tolerance, metres of true centreline.
TOLERANCE_M = 0.15
#: Skid rate of the stress configuration (per metre and wheel; an assumption, not a
#: calibration: the paper gives no figure for partial slip of single wheels).
SKID_RATE_PER_M = 0.2
#: Laps a row must be seen on to count as recurring (host.features' ``recurrence``).
MIN_RECURRENCE = 2
COMMAND = ".venv/bin/python bench/feature_accuracy.py"


@dataclass
class FeatureRunMetrics:
    """What one run measured: per kind of :data:`KINDS`, ``truth[k]`` features,
    ``found[k]`` of them matched, ``detections[k]`` rows of that kind, ``false[k]``
    detections matching none; ``false_on[k]``: for the false alarms, the truth kind they
    lie on (within the tolerance) or ``"none"``; ``crossed`` / ``crossed_found``:
    branches an odometer crossed and how many of those were found (None without slip
    events); ``clock_err_deg``: per matched branch, detected minus true clock position,
    wrapped to [-180, 180) (NaN without IMU roll); ``joints`` / ``joint_contact``: flanges
    and welds and those with a contact loss within the tolerance;
    ``background_contacts``, ``background_m``: contact losses away from every feature
    and the true distance they were counted over; ``truth_m``: the run's length;
    ``found_recurring[k]``, ``false_recurring[k]``: the same as ``found`` and ``false``
    counting only rows seen on at least :data:`MIN_RECURRENCE` laps (None for a run of
    one lap)."""

    spec: RunSpec
    truth_m: float
    truth: dict[str, int]
    found: dict[str, int]
    detections: dict[str, int]
    false: dict[str, int]
    false_on: dict[str, dict[str, int]]
    crossed: int | None
    crossed_found: int | None
    clock_err_deg: list[float]
    joints: int
    joint_contact: int
    background_contacts: int
    background_m: float
    found_recurring: dict[str, int] | None = None
    false_recurring: dict[str, int] | None = None
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def true_clock_deg(pipeline: Pipeline | None, s_m: float, azimuth_deg: float) -> float:
    """Clock position (0 = 12:00, clockwise looking downstream) of the pipe side at
    ``azimuth_deg`` (pipeline frame) at ``s_m`` metres into ``pipeline``, referred to
    gravity as the IMU roll is: the angle of that side from the horizontal left (9:00)
    towards the upper side, through :func:`odoscope.host.features.clock_deg`. Without a
    pipeline the frame is taken as horizontal and untwisted."""
    if pipeline is None:
        return clock_deg(azimuth_deg)
    s = float(s_m) % pipeline.length_m if pipeline.closed else float(s_m)
    _, t, e1, e2 = (np.asarray(x, dtype=np.float64) for x in pipeline.frame(s))
    a = math.radians(azimuth_deg)
    side = math.cos(a) * e1 + math.sin(a) * e2
    left = np.cross([0.0, 0.0, 1.0], t)
    left = left / np.linalg.norm(left) if np.linalg.norm(left) > 1e-9 else e1
    up = np.cross(t, left)
    return clock_deg(math.degrees(math.atan2(float(side @ up), float(side @ left))))


def _wrap(x: float) -> float:
    return (x + 180.0) % 360.0 - 180.0


def measure_run(result: AnalysisResult, features: Features, truth: Truth, *,
                pipeline: Pipeline | None = None, events: SlipEvents | None = None,
                tolerance_m: float = TOLERANCE_M, spec: RunSpec | None = None,
                seconds: float = 0.0) -> FeatureRunMetrics:
    """The :class:`FeatureRunMetrics` of ``features`` (of ``result``) against ``truth``
    (see the module docstring). Raises ValueError when the analysis has no truth."""
    tm = result.distance.truth_m
    if tm is None:
        raise ValueError("the analysis has no truth to measure against")
    if not tolerance_m >= 0:
        raise ValueError(f"tolerance_m must not be negative, not {tolerance_m!r}")
    before = np.concatenate([[0.0], tm[:-1]])
    feats = {k: [f for f in truth.features if f.kind == k] for k in KINDS}
    lap_len = float(truth.meta.get("lap_length_m") or 0.0)

    def near(lo: float, hi: float, f) -> bool:
        return lo <= f.end_m + tolerance_m and hi >= f.start_m - tolerance_m

    found = {k: np.zeros(len(feats[k]), bool) for k in KINDS}
    found_rec = {k: np.zeros(len(feats[k]), bool) for k in KINDS}
    false_rec = {k: 0 for k in KINDS}
    laps = any(r.recurrence is not None for r in features.rows) or len(
        np.unique(result.lap)) > 1
    detections = {k: 0 for k in KINDS}
    false = {k: 0 for k in KINDS}
    false_on: dict[str, dict[str, int]] = {k: {} for k in KINDS}
    clock_err: list[float] = []
    for r in features.rows:
        lo, hi = float(before[r.first]), float(tm[r.last])
        detections[r.kind] += 1
        hit = [j for j, f in enumerate(feats[r.kind]) if near(lo, hi, f)]
        recurring = (r.recurrence or 0) >= MIN_RECURRENCE
        for j in hit:
            found_rec[r.kind][j] |= recurring
        if not hit:
            false[r.kind] += 1
            false_rec[r.kind] += int(recurring)
            on = next((k for k in KINDS for f in feats[k] if near(lo, hi, f)), "none")
            false_on[r.kind][on] = false_on[r.kind].get(on, 0) + 1
            continue
        for j in hit:
            if r.kind == "branch" and not found[r.kind][j]:
                f = feats["branch"][j]
                s_local = f.start_m - f.lap * lap_len
                true = true_clock_deg(pipeline, s_local, f.direction_deg)
                clock_err.append(_wrap(r.clock_deg - true) if r.clock_deg is not None
                                 else float("nan"))
            found[r.kind][j] = True
    crossed = crossed_found = None
    if events is not None:
        sel = events.cause == CAUSES.index("branch")
        a, b = events.start_m[sel], events.end_m[sel]
        hit = np.array([bool(np.any((a <= f.end_m + tolerance_m) & (b >= f.start_m
                                                                     - tolerance_m)))
                        for f in feats["branch"]], dtype=bool)
        crossed = int(hit.sum())
        crossed_found = int(np.count_nonzero(hit & found["branch"]))
    joints = feats["flange"] + feats["weld"]
    spans = [(float(before[a]), float(tm[b])) for a, b in features.contact_ranges]
    joint_contact = sum(1 for f in joints if any(near(lo, hi, f) for lo, hi in spans))
    every = [f for k in KINDS for f in feats[k]]
    elbows = [f for f in truth.features if f.kind == "elbow"]
    background = sum(1 for lo, hi in spans
                     if not any(near(lo, hi, f) for f in every)
                     and not any(near(lo, hi, e) for e in elbows))
    total = truth.total_distance_m
    # the background length: the run without every feature and elbow and its tolerance
    excluded = sum(f.end_m - f.start_m + 2 * tolerance_m for f in every + elbows)
    return FeatureRunMetrics(
        spec=spec or RunSpec(), truth_m=total,
        truth={k: len(feats[k]) for k in KINDS},
        found={k: int(found[k].sum()) for k in KINDS}, detections=detections, false=false,
        false_on=false_on, crossed=crossed, crossed_found=crossed_found,
        clock_err_deg=clock_err, joints=len(joints), joint_contact=joint_contact,
        background_contacts=background, background_m=max(total - excluded, 0.0),
        found_recurring={k: int(found_rec[k].sum()) for k in KINDS} if laps else None,
        false_recurring=dict(false_rec) if laps else None, seconds=seconds)


def run_one(spec: RunSpec, tolerance_m: float = TOLERANCE_M) -> FeatureRunMetrics:
    """Simulate, record, analyse, list the features and measure one run."""
    t0 = time.perf_counter()
    pipeline, run, result = analysed(spec)
    feats = detect_features(result)
    return measure_run(result, feats, run.truth, pipeline=pipeline, events=run.events,
                       tolerance_m=tolerance_m, spec=spec,
                       seconds=time.perf_counter() - t0)


def skid_model(rate_per_m: float) -> SlipModel:
    """The ``paper`` preset with independent partial skids of every wheel at
    ``rate_per_m`` per metre (depth 0.3-1, 10-40 mm, the model's defaults; off in the
    preset): wheel slip that looks like a branch, which the calibrated preset lacks."""
    return PAPER.with_(name=f"paper + skids {rate_per_m:g}/m", skid_rate_per_m=rate_per_m,
                       elbow_skid_rate_per_m=rate_per_m)


def configurations(seeds: Sequence[int] = (1, 2, 3), laps: int = 10,
                   odometers: Sequence[int] = (3, 8),
                   random_seeds: Sequence[int] = tuple(range(1, 21)),
                   random_length_m: float = RANDOM_LENGTH_M,
                   skid_rate_per_m: float | None = SKID_RATE_PER_M
                   ) -> dict[str, list[RunSpec]]:
    """Name -> runs: the paper circuit (``laps`` laps, slip paper, none and, unless
    ``skid_rate_per_m`` is None, :func:`skid_model`; each odometer count, ``seeds``)
    and, when available, the random pipelines (slip paper, each odometer count, one run
    per seed, the seed also the run's)."""
    out: dict[str, list[RunSpec]] = {}
    slips: list = ["paper", "none"]
    if skid_rate_per_m is not None:
        slips.append(skid_model(skid_rate_per_m))
    for slip in slips:
        label = slip if isinstance(slip, str) else slip.name
        for n in odometers:
            out[f"paper circuit, slip {label}, {n} odometers"] = [
                RunSpec(PAPER_CIRCUIT, laps, n, slip, s) for s in seeds]
    if random_available():
        for n in odometers:
            out[f"random pipelines, slip paper, {n} odometers"] = [
                RunSpec(f"random:{s}:{random_length_m:g}", 1, n, "paper", s)
                for s in random_seeds]
    return out


def summarise(name: str, runs: Sequence[FeatureRunMetrics]) -> dict:
    """One table row: ``name``, ``runs``, ``km``; per kind ``<k>_truth``, ``<k>_found``,
    ``<k>_rate`` (found / truth, NaN without any), ``<k>_detections``, ``<k>_false``,
    ``<k>_false_per_km``; ``branch_crossed``, ``branch_crossed_found``,
    ``branch_crossed_rate`` (None without slip events); ``clock_median_abs_deg``,
    ``clock_max_abs_deg``; ``joints``, ``joint_contact_rate``,
    ``background_contacts_per_m``; ``false_on`` (kind -> lying-on -> count);
    ``<k>_found_recurring``, ``<k>_false_recurring`` (None unless every run has laps);
    ``seconds``."""
    km = sum(r.truth_m for r in runs) / 1000.0
    row: dict = {"name": name, "runs": len(runs), "km": km}
    for k in KINDS:
        t = sum(r.truth[k] for r in runs)
        f = sum(r.found[k] for r in runs)
        row[f"{k}_truth"], row[f"{k}_found"] = t, f
        row[f"{k}_rate"] = f / t if t else float("nan")
        row[f"{k}_detections"] = sum(r.detections[k] for r in runs)
        row[f"{k}_false"] = sum(r.false[k] for r in runs)
        row[f"{k}_false_per_km"] = row[f"{k}_false"] / km if km else float("nan")
    crossed = [r.crossed for r in runs]
    if all(c is not None for c in crossed):
        c = sum(crossed)
        cf = sum(r.crossed_found for r in runs)
        row["branch_crossed"], row["branch_crossed_found"] = c, cf
        row["branch_crossed_rate"] = cf / c if c else float("nan")
    else:
        row["branch_crossed"] = row["branch_crossed_found"] = row["branch_crossed_rate"] = None
    ce = np.array([x for r in runs for x in r.clock_err_deg], dtype=float)
    ce = np.abs(ce[np.isfinite(ce)])
    row["clock_median_abs_deg"] = float(np.median(ce)) if ce.size else float("nan")
    row["clock_max_abs_deg"] = float(ce.max()) if ce.size else float("nan")
    joints = sum(r.joints for r in runs)
    row["joints"] = joints
    row["joint_contact_rate"] = (sum(r.joint_contact for r in runs) / joints if joints
                                 else float("nan"))
    bm = sum(r.background_m for r in runs)
    row["background_contacts_per_m"] = (sum(r.background_contacts for r in runs) / bm
                                        if bm else float("nan"))
    on: dict[str, dict[str, int]] = {}
    for r in runs:
        for k, d in r.false_on.items():
            for where, n in d.items():
                on.setdefault(k, {})[where] = on.setdefault(k, {}).get(where, 0) + n
    row["false_on"] = on
    rec = all(r.found_recurring is not None for r in runs) and bool(runs)
    for k in KINDS:
        row[f"{k}_found_recurring"] = (sum(r.found_recurring[k] for r in runs)
                                       if rec else None)
        row[f"{k}_false_recurring"] = (sum(r.false_recurring[k] for r in runs)
                                       if rec else None)
    row["seconds"] = sum(r.seconds for r in runs)
    return row


def _pct(found: int, total: int) -> str:
    return f"{found} / {total} ({100.0 * found / total:.0f} %)" if total else "-"


def section(rows: Sequence[dict], command: str = COMMAND) -> str:
    """The markdown section of docs/features.md from :func:`summarise` rows."""
    out = ["## Measured detection and false-alarm rates", "",
           f"Measured with `{command}` (matching within {TOLERANCE_M:g} m of true "
           "centreline, see the script's docstring).", "",
           "| configuration | km | valves found | valve false alarms | branches found "
           "| of those crossed by a wheel | branch false alarms | branch clock error "
           "(median / max) | flanges found | flange false alarms | welds found |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        crossed = ("-" if r["branch_crossed"] is None
                   else _pct(r["branch_crossed_found"], r["branch_crossed"]))
        clock = ("-" if not math.isfinite(r["clock_median_abs_deg"]) else
                 f"{r['clock_median_abs_deg']:.0f} / {r['clock_max_abs_deg']:.0f} deg")
        out.append(
            f"| {r['name']} ({r['runs']} runs) | {r['km']:.2f} "
            f"| {_pct(r['valve_found'], r['valve_truth'])} "
            f"| {r['valve_false']} ({r['valve_false_per_km']:.1f} / km) "
            f"| {_pct(r['branch_found'], r['branch_truth'])} | {crossed} "
            f"| {r['branch_false']} ({r['branch_false_per_km']:.1f} / km) | {clock} "
            f"| {_pct(r['flange_found'], r['flange_truth'])} "
            f"| {r['flange_false']} ({r['flange_false_per_km']:.1f} / km) "
            f"| {_pct(r['weld_found'], r['weld_truth'])} |")
    multi = [r for r in rows if r["branch_found_recurring"] is not None]
    if multi:
        out += ["", f"Counting only the rows seen on at least {MIN_RECURRENCE} laps at the "
                "same place (and side) of the lap (`recurrence`, runs of several laps):", "",
                "| configuration | valves found | valve false alarms | branches found "
                "| branch false alarms | flange false alarms |",
                "| --- | --- | --- | --- | --- | --- |"]
        for r in multi:
            out.append(
                f"| {r['name']} | {_pct(r['valve_found_recurring'], r['valve_truth'])} "
                f"| {r['valve_false_recurring']} "
                f"| {_pct(r['branch_found_recurring'], r['branch_truth'])} "
                f"| {r['branch_false_recurring']} | {r['flange_false_recurring']} |")
    out += ["", "Joints against slip: share of the flanges and welds with a contact loss "
            "(a bounce the detector sets aside) within the tolerance, and contact losses "
            "per metre away from every feature and elbow:", "",
            "| configuration | joints | with a contact loss | contact losses per m elsewhere "
            "|", "| --- | --- | --- | --- |"]
    for r in rows:
        rate = r["joint_contact_rate"]
        out.append(f"| {r['name']} | {r['joints']} | "
                   f"{'-' if not math.isfinite(rate) else f'{100 * rate:.0f} %'} | "
                   f"{r['background_contacts_per_m']:.2f} |")
    wrong = [(r["name"], k, on) for r in rows for k, on in r["false_on"].items() if on]
    if wrong:
        out += ["", "False alarms by what lies there:", ""]
        for name, k, on in wrong:
            where = ", ".join(f"{n} on {w if w != 'none' else 'no feature'}"
                              for w, n in sorted(on.items()))
            out.append(f"- {name}: {k}: {where}")
    return "\n".join(out) + "\n"


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3", help="paper-circuit seeds, comma-separated")
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--odometers", default="3,8")
    ap.add_argument("--random-seeds", default="1-20", help="FIRST-LAST or a comma list")
    ap.add_argument("--skids", type=float, default=SKID_RATE_PER_M,
                    help="skid rate of the stress configuration (per m; negative: none)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write the section here")
    a = ap.parse_args(argv)

    def ints(text: str) -> list[int]:
        if "-" in text:
            lo, hi = text.split("-")
            return list(range(int(lo), int(hi) + 1))
        return [int(x) for x in text.split(",") if x]

    configs = configurations(ints(a.seeds), a.laps, ints(a.odometers), ints(a.random_seeds),
                             skid_rate_per_m=None if a.skids < 0 else a.skids)
    specs = [s for v in configs.values() for s in v]
    t0 = time.perf_counter()
    if a.workers <= 1:
        metrics = [run_one(s) for s in specs]
    else:
        with ProcessPoolExecutor(max_workers=a.workers) as pool:
            metrics = list(pool.map(run_one, specs))
    it = iter(metrics)
    rows = [summarise(name, [next(it) for _ in v]) for name, v in configs.items()]
    text = section(rows)
    text += (f"\n{len(specs)} runs in {time.perf_counter() - t0:.0f} s with {a.workers} "
             "workers.\n")
    if a.out is not None:
        a.out.write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(_main())
