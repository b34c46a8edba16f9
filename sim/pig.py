# Ref: paper sec. 2.1 and docs/paper-models.md (odometer i at angle theta_i on radius r
# Ref:   travels d_i = ds (1 - K r cos(theta_i + roll - phi_bend)) along an arc of
# Ref:   curvature K; exact for a wheel aligned with the axis, which rolls only the axial
# Ref:   component of its contact point's motion, sec. 3).
# Ref: paper sec. 2.3.1 (1024 pulses/rev quadrature encoders on 51.2 mm wheels; long and
# Ref:   short counters; equal-distance sampling, Fig. 14), sec. 2.3.3 (PIG speed 0.5 m/s),
# Ref:   sec. 3 (10 laps, ~6.5 roll turns; 189.4 m / 221.5 m / 224.6 m; eq. 16 worst case
# Ref:   14.65 1/m, so r = 0.1365 m).
# Ref: docs/simulator.md (defaults) (4096 counts/rev at 4x = 80000 counts/m, Sd 10 mm, 50 MHz).
"""Simulated PIG runs: odometer count streams, IMU packets and the exact truth.

:func:`simulate_run` drives a tool with N odometers through a :class:`Pipeline` for a
number of laps and returns a :class:`SimRun`:

- ``header``: the :class:`~odoscope.host.format.SessionHeader` the DAQ would be armed
  with (N, Sd in counts, counts/m and angle of each odometer, radius, pipe OD, clock,
  a session id derived from the seed);
- ``counts``: a :class:`~odoscope.sim.streams.CountStream`, the signed counts of each
  odometer in each step of ``step_s`` (``period_cycles = step_s * clock_hz``);
- ``imu``: an :class:`~odoscope.sim.streams.ImuStream` (MTi-30 at 400 Hz, see
  :mod:`odoscope.sim.imu`);
- ``truth``: a :class:`~odoscope.host.truth.Truth`, one row per step, with every elbow
  and feature of every lap and the centreline position (``Pipeline.position`` of the
  step's end, the pipeline's ENU frame, the frame of the IMU's yaw and pitch);
- ``events``: the slip events (:class:`~odoscope.sim.slip.SlipEvents`).

Kinematics, per step j (all vectorised over the steps):

- speed ``v(t) = v0 (1 + speed_variation * n(t))``, ``n`` a smooth seeded random
  function in [-1, 1] (periods of 5 to 80 s), eased in over the first second; the
  centreline distance ``s_j`` is its sum, the last step stops exactly at ``laps x L``;
- roll (about the axis, relative to the pipeline frame) ``roll(s) = roll0 + rate * s +
  roll_wander_deg * n(s)`` (wavelengths of 3 to 15 m), so it only turns while moving;
  the default rate is the paper's 6.5 turns in 10 laps of 22.46 m;
- path of odometer i: ``dw_ij = ds_j - r * (integral of K over the step) *
  cos(theta_i + roll - psi)``, evaluated at the curvature-weighted centre of the step
  (exact across section boundaries);
- rolled distance ``dc_ij = f_ij dw_ij`` with ``f`` from :mod:`odoscope.sim.slip`;
- counts: ``C_i(j) = floor(cpm_i * sum(dc_i, 0..j))``, ``counts[j] = C_i(j) - C_i(j-1)``:
  the encoder quantisation is exact and nothing drifts.

The run is deterministic for a seed: one :class:`numpy.random.SeedSequence` is split
into independent streams for speed, roll, slip and IMU.

``python -m odoscope.sim.pig`` prints the 10-lap calibration figures of the paper
preset (:func:`paper_figures`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from odoscope.host.analysis import curvature_profile
from odoscope.host.bends import BendParams, detect_bends
from odoscope.host.distance import distances, truth_at
from odoscope.host.format import SessionHeader
from odoscope.host.truth import Feature, Truth

from . import golden
from . import slip as slip_mod
from .imu import MTI30_NOISE_DEG, simulate_imu
from .pipeline import Pipeline, load_pipeline
from .slip import SlipEvents, SlipModel
from .streams import CountStream, ImuStream

__all__ = [
    "COUNTS_PER_M",
    "ODOMETER_RADIUS_M",
    "PAPER_ROLL_RATE_DEG_PER_M",
    "SimRun",
    "paper_figures",
    "simulate_run",
]

#: 1024 pulses/rev x 4 (quadrature) / 51.2 mm circumference.
COUNTS_PER_M = 1024 * 4 / 0.0512
#: Radius of the odometer contact circle implied by the paper's 14.65 1/m (2 / r).
ODOMETER_RADIUS_M = 0.1365
#: 6.5 roll turns in 10 laps of 22.46 m.
PAPER_ROLL_RATE_DEG_PER_M = 6.5 * 360.0 / 224.6


@dataclass
class SimRun:
    """A simulated run (see the module docstring)."""

    header: SessionHeader
    counts: CountStream
    imu: ImuStream
    truth: Truth
    pipeline: Pipeline
    slip: SlipModel
    events: SlipEvents
    step_s: float
    laps: int

    @property
    def duration_s(self) -> float:
        return float(self.truth.time_s[-1])


class _Wave:
    """A smooth random function in [-1, 1]: ``n_terms`` sinusoids with wavelengths
    log-uniform in [lo, hi], random amplitudes and phases, normalised by the amplitude
    sum. The terms are drawn once, so the function can be evaluated anywhere."""

    def __init__(self, rng: np.random.Generator, lo: float, hi: float, n_terms: int = 5
                 ) -> None:
        self.lam = np.exp(rng.uniform(math.log(lo), math.log(hi), n_terms))
        amp = rng.uniform(0.3, 1.0, n_terms)
        self.amp = amp / amp.sum()
        self.phase = rng.uniform(0, 2 * np.pi, n_terms)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        out = np.zeros_like(x)
        for lam, a, ph in zip(self.lam, self.amp, self.phase, strict=True):
            out += a * np.sin(2 * np.pi * x / lam + ph)
        return out


def _euler_deg(t: np.ndarray, e1: np.ndarray, e2: np.ndarray, roll_rad: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles (roll, pitch, yaw; degrees) of a tool with x along ``t`` rolled by
    ``roll_rad`` from the pipeline frame (y = e1, z = e2 at zero roll)."""
    c, s = np.cos(roll_rad)[..., None], np.sin(roll_rad)[..., None]
    y = c * e1 + s * e2
    z = -s * e1 + c * e2
    yaw = np.degrees(np.arctan2(t[..., 1], t[..., 0]))
    pitch = np.degrees(-np.arcsin(np.clip(t[..., 2], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(y[..., 2], z[..., 2]))
    return roll, pitch, yaw


def _resolve_slip(slip: str | SlipModel) -> SlipModel:
    if isinstance(slip, SlipModel):
        return slip
    if isinstance(slip, str) and slip in slip_mod.PRESETS:
        return slip_mod.PRESETS[slip]
    raise ValueError(f"unknown slip model {slip!r} (presets: "
                     f"{', '.join(slip_mod.PRESETS)}, or a SlipModel)")


def simulate_run(
    pipeline: Pipeline | str | Path,
    *,
    laps: int = 1,
    n_odometers: int = 3,
    sampling_mm: float = 10.0,
    slip: str | SlipModel = "paper",
    seed: int = 0,
    speed_mps: float = 0.5,
    speed_variation: float = 0.15,
    clock_hz: int = 50_000_000,
    step_s: float = 0.001,
    odometer_radius_m: float = ODOMETER_RADIUS_M,
    counts_per_m: float | tuple[float, ...] = COUNTS_PER_M,
    roll_start_deg: float | None = None,
    roll_rate_deg_per_m: float = PAPER_ROLL_RATE_DEG_PER_M,
    roll_wander_deg: float = 20.0,
    imu_rate_hz: float = 400.0,
    imu_noise_deg: tuple[float, float, float] = MTI30_NOISE_DEG,
    imu_baud: int = 921_600,
    firmware_id: int = 0,
) -> SimRun:
    """Simulate ``laps`` laps of ``pipeline`` (a :class:`Pipeline`, a built-in name or a
    JSON path) by a tool with ``n_odometers`` odometers equally spaced from 0 deg.

    ``slip`` is ``"paper"``, ``"none"`` or a :class:`~odoscope.sim.slip.SlipModel`;
    ``roll_start_deg`` None draws it from the seed; an open pipeline is run once
    (``laps`` must be 1). ``step_s * clock_hz`` must be a whole number of cycles.
    Raises ``ValueError`` on bad parameters.
    """
    if not isinstance(pipeline, Pipeline):
        pipeline = load_pipeline(pipeline)
    model = _resolve_slip(slip)
    if isinstance(laps, bool) or not isinstance(laps, int) or laps < 1:
        raise ValueError(f"laps must be a positive integer, not {laps!r}")
    if not pipeline.closed and laps != 1:
        raise ValueError(f"pipeline {pipeline.name!r} is open: laps must be 1, not {laps}")
    if not 1 <= n_odometers <= 16:
        raise ValueError(f"n_odometers must be in 1..16, not {n_odometers}")
    if not (speed_mps > 0 and 0 <= speed_variation < 0.9):
        raise ValueError("speed_mps must be positive and speed_variation in [0, 0.9)")
    if not (step_s > 0 and clock_hz > 0 and odometer_radius_m > 0 and sampling_mm > 0):
        raise ValueError("step_s, clock_hz, odometer_radius_m and sampling_mm must be "
                         "positive")
    period = round(step_s * clock_hz)
    if period < 1 or abs(period - step_s * clock_hz) > 1e-6 * period:
        raise ValueError(f"step_s * clock_hz must be a whole number of cycles, not "
                         f"{step_s * clock_hz:g}")
    dt = period / clock_hz
    cpm = np.broadcast_to(np.asarray(counts_per_m, np.float64), (n_odometers,)).copy()
    if np.any(cpm <= 0):
        raise ValueError("counts_per_m must be positive")
    sd = round(sampling_mm / 1000.0 * float(np.mean(cpm)))
    if sd < 1:
        raise ValueError(f"sampling distance {sampling_mm} mm is below one count")
    angles = 360.0 * np.arange(n_odometers) / n_odometers
    theta = np.radians(angles)

    ss = np.random.SeedSequence(seed)
    rng_speed, rng_roll, rng_slip, rng_imu = (np.random.default_rng(c) for c in ss.spawn(4))
    session_id = int(ss.generate_state(1)[0])

    # ---- speed and centreline distance per step
    length = pipeline.length_m
    total = laps * length
    vmin = speed_mps * (1 - speed_variation)
    n_max = math.ceil(total / vmin / dt) + int(2 / dt) + 16
    t_mid = (np.arange(n_max) + 0.5) * dt
    v = speed_mps * (1 + speed_variation * _Wave(rng_speed, 5.0, 80.0)(t_mid))
    v *= np.clip(t_mid / 1.0, 0.0, 1.0) ** 2 * (3 - 2 * np.clip(t_mid / 1.0, 0.0, 1.0))
    s_end = np.cumsum(v * dt)
    n_steps = int(np.searchsorted(s_end, total, side="left")) + 1
    s_end = s_end[:n_steps]
    s_end[-1] = total
    s_prev = np.concatenate([[0.0], s_end[:-1]])
    ds = s_end - s_prev

    # ---- roll profile (degrees, as a function of centreline distance)
    roll0 = rng_roll.uniform(0, 360) if roll_start_deg is None else float(roll_start_deg)
    roll_wave = _Wave(rng_roll, 3.0, 15.0)

    def roll_at(s: np.ndarray) -> np.ndarray:
        return roll0 + roll_rate_deg_per_m * s + roll_wander_deg * roll_wave(s)

    # ---- wheel paths: K-weighted centre of each step for direction and roll
    turn = pipeline.turning_angle(s_end)
    kds = np.diff(turn, prepend=0.0)
    moment = np.diff(pipeline.curvature_moment(s_end), prepend=0.0)
    curved = kds > 1e-15
    s_c = np.where(curved, moment / np.where(curved, kds, 1.0), 0.5 * (s_prev + s_end))
    s_c = np.clip(s_c, s_prev, s_end)
    psi_c = np.radians(np.nan_to_num(pipeline.bend_direction_deg(s_c), nan=0.0))
    roll_c = np.radians(roll_at(s_c))
    dw = ds[:, None] - odometer_radius_m * kds[:, None] * np.cos(
        theta[None, :] + (roll_c - psi_c)[:, None])

    # ---- slip and counts
    roll_end = roll_at(s_end)
    frac, events = slip_mod.rolled_fraction(model, pipeline, s_end, roll_end, angles,
                                            rng_slip, laps=laps, speed_mps=speed_mps)
    dc = dw * frac
    wheel = np.cumsum(dw, axis=0)
    counted = np.cumsum(dc, axis=0)
    level = np.floor(counted * cpm[None, :]).astype(np.int64)
    counts = np.diff(level, axis=0, prepend=np.zeros((1, n_odometers), np.int64))
    stream = CountStream(counts.astype(np.int32), period)

    # ---- truth
    time_s = (np.arange(n_steps) + 1) * dt
    position, t_vec, e1, e2 = pipeline.frame(s_end)
    roll_deg, pitch_deg, yaw_deg = _euler_deg(t_vec, e1, e2, np.radians(roll_end))
    k_end = pipeline.curvature(s_end)
    psi_end = pipeline.bend_direction_deg(s_end)
    bend_dir = np.where(k_end > 0, np.mod(psi_end - roll_end, 360.0), np.nan)
    lap = np.minimum(np.floor_divide(s_end, length), laps - 1).astype(np.int32)
    features: list[Feature] = []
    for n in range(laps):
        base = n * length
        items = [(base + a, Feature("elbow", base + a, base + b, lap=n,
                                    angle_deg=sec.angle_deg, radius_m=sec.radius_m,
                                    direction_deg=float(np.mod(sec.direction_deg, 360.0))))
                 for _, sec, a, b in pipeline.elbows]
        items += [(base + f.s_m, Feature(f.kind, base + f.s_m, base + f.end_m, lap=n,
                                         direction_deg=f.azimuth_deg))
                  for f in pipeline.features]
        features += [f for _, f in sorted(items, key=lambda x: x[0])]
    truth = Truth(
        time_s=time_s, distance_m=s_end, curvature=k_end, bend_direction_deg=bend_dir,
        roll_deg=roll_deg, pitch_deg=pitch_deg, yaw_deg=yaw_deg,
        wheel_distance_m=wheel, counted_distance_m=counted, lap=lap, features=features,
        position_m=position,
        meta={"circuit": pipeline.name, "laps": laps, "lap_length_m": length, "seed": seed,
              "slip": model.name, "n_odometers": n_odometers, "sampling_mm": sampling_mm,
              "speed_mps": speed_mps, "step_s": dt, "clock_hz": clock_hz,
              "odometer_radius_m": odometer_radius_m,
              "roll_rate_deg_per_m": roll_rate_deg_per_m, "simulator": "odoscope.sim.pig"})

    # ---- IMU
    t_grid = np.concatenate([[0.0], time_s])
    s_grid = np.concatenate([[0.0], s_end])

    def attitude(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.interp(t, t_grid, s_grid)
        _, tt, a1, a2 = pipeline.frame(s)
        return _euler_deg(tt, a1, a2, np.radians(roll_at(s)))

    imu = simulate_imu(attitude, float(time_s[-1]), clock_hz=clock_hz, rng=rng_imu,
                       rate_hz=imu_rate_hz, noise_deg=imu_noise_deg, baud=imu_baud)

    header = SessionHeader(
        n_odometers=n_odometers, sampling_distance=sd,
        counts_per_m=tuple(float(c) for c in cpm), angle_deg=tuple(float(a) for a in angles),
        odometer_radius_m=float(odometer_radius_m), clock_hz=int(clock_hz),
        pipe_outer_diameter_m=float(pipeline.outer_diameter_m), session_id=session_id,
        firmware_id=firmware_id)
    return SimRun(header=header, counts=stream, imu=imu, truth=truth, pipeline=pipeline,
                  slip=model, events=events, step_s=dt, laps=laps)


# ----------------------------------------------------------------------- calibration aids


def paper_figures(run: SimRun, records: np.ndarray | None = None, *,
                  median_window: int = 15, threshold: float = 1.0,
                  min_length_m: float = 0.10, merge_gap_m: float = 0.10) -> dict:
    """The figures the paper preset is calibrated on, for a run.

    ``records`` are the DAQ's records of the run (default: :func:`odoscope.sim.golden.run`
    on its streams). Everything is computed with the host analysis: distances by
    :func:`odoscope.host.distance.distances`; K per sample, its 20-sample moving average
    and its running median over ``median_window`` samples (every sample kept: no
    ``max_kr`` rejection) by :func:`odoscope.host.analysis.curvature_profile`; bend runs
    by :func:`odoscope.host.bends.detect_bends` (without the IMU check). Returns a dict
    with:

    - distance errors in percent of the true centreline distance:
      ``best_long_error_pct`` (the largest long counter), ``long_error_pct`` (each),
      ``cnts_error_pct`` (samples x Sd);
    - raw K per elbow pass: ``elbow_peak_min`` / ``elbow_peak_max`` (smallest and
      largest per-elbow maximum), ``elbows_above_10``;
    - raw K at branches: ``branch_peak_median``, the median, over the passes where an
      odometer crossed the opening (``branch_crossed`` of ``branch_passes``), of the
      largest K within 5 cm of the opening;
    - the paper's 20-sample moving average: ``elbow_ma20_peak_median``,
      ``branch_ma20_peak_median`` (medians of per-pass peaks), ``straight_ma20_p50``;
    - the running median of K: on straights (``straight_median_p50`` / ``_p99`` /
      ``_max``; samples at least 0.15 m from an elbow and half a window from the run's
      ends) and in elbows (``elbow_median_min``: the smallest per-elbow maximum);
    - a bend count (runs of the running median above ``threshold`` for at least
      ``min_length_m`` of CntS, merged across ``merge_gap_m``), each run matched to the
      elbows it overlaps within 5 cm on the truth: ``bends_found`` (elbows hit),
      ``bends_missed``, ``false_bends`` (runs that touch no elbow).
    """
    h = run.header
    if records is None:
        records = golden.run(h, run.counts, run.imu)
    truth = run.truth
    dist = distances(h, records, truth)
    errors = dist.errors
    params = BendParams(median_window=median_window, threshold=threshold,
                        min_length_m=min_length_m, merge_gap_m=merge_gap_m,
                        min_turn_deg=0.0, max_kr=None)
    prof = curvature_profile(h, dist, records["imu_roll"], smooth_window=20,
                             bend_params=params)
    k, kmed, ma = prof.k, prof.k_median, prof.k_smooth
    # true centreline distance from the run start (the elbows' frame)
    s_true = truth_at(truth, dist.time_s, truth.distance_m)
    s_prev = np.concatenate([[0.0], s_true[:-1]])
    elbows = [f for f in truth.features if f.kind == "elbow"]
    e_start = np.array([f.start_m for f in elbows])
    e_end = np.array([f.end_m for f in elbows])
    peaks, med_in = [], []
    for a, b in zip(e_start, e_end, strict=True):
        sel = (s_true > a) & (s_prev < b)
        peaks.append(float(k[sel].max()) if sel.any() else 0.0)
        med_in.append(float(kmed[sel].max()) if sel.any() else 0.0)
    # straights: samples at least 0.15 m from any elbow (half a window beyond it)
    idx = np.searchsorted(e_start, s_true)
    near = np.zeros(len(s_true), bool)
    for off in (-1, 0):
        j = np.clip(idx + off, 0, max(len(e_start) - 1, 0))
        if len(e_start):
            near |= (s_true > e_start[j] - 0.15) & (s_true < e_end[j] + 0.15)
    edge = np.zeros(len(kmed), bool)
    edge[: median_window // 2] = edge[len(kmed) - median_window // 2:] = True
    straight = kmed[~near & ~edge]
    branch_peaks, branch_ma = [], []
    branch_cause = run.events.causes.index("branch")
    b_ev = run.events.start_m[run.events.cause == branch_cause]
    passes = 0
    for f in truth.features:
        if f.kind == "branch":
            passes += 1
            crossed = np.any((b_ev > f.start_m - 0.05) & (b_ev < f.end_m + 0.05))
            sel = (s_true > f.start_m - 0.05) & (s_true < f.end_m + 0.05)
            if crossed and sel.any():
                branch_peaks.append(float(k[sel].max()))
                branch_ma.append(float(ma[sel].max()))
    elbow_ma = [float(ma[(s_true > a) & (s_prev < b)].max()) for a, b in
                zip(e_start, e_end, strict=True) if np.any((s_true > a) & (s_prev < b))]
    bends = detect_bends(dist.cnts_m, k, true_m=s_true, k_median=kmed, params=params)
    hit = np.zeros(len(elbows), bool)
    false_bends = 0
    for bend in bends:
        over = (bend.true_start_m < e_end + 0.05) & (bend.true_end_m > e_start - 0.05)
        if over.any():
            hit |= over
        else:
            false_bends += 1
    long_m = dist.cntl_total_m
    return {
        "true_distance_m": errors.truth_total_m,
        "samples": dist.n_samples,
        "cnts_m": dist.cnts_total_m,
        "cnts_error_pct": errors.cnts_error_pct,
        "long_m": [float(x) for x in long_m],
        "long_error_pct": [float(x) for x in errors.cntl_error_pct],
        "best_long_error_pct": errors.best_cntl_error_pct,
        "elbows": len(elbows),
        "elbow_peak_min": float(min(peaks)) if peaks else float("nan"),
        "elbow_peak_max": float(max(peaks)) if peaks else float("nan"),
        "elbows_above_10": int(np.sum(np.array(peaks) > 10)),
        "elbow_median_min": float(min(med_in)) if med_in else float("nan"),
        "branch_passes": passes,
        "branch_crossed": len(branch_peaks),
        "branch_peak_median": float(np.median(branch_peaks)) if branch_peaks else float("nan"),
        "branch_peak_max": float(max(branch_peaks)) if branch_peaks else float("nan"),
        "branch_ma20_peak_median": (float(np.median(branch_ma)) if branch_ma
                                    else float("nan")),
        "elbow_ma20_peak_median": float(np.median(elbow_ma)) if elbow_ma else float("nan"),
        "straight_ma20_p50": float(np.percentile(ma[~near & ~edge], 50)),
        "straight_median_p50": float(np.percentile(straight, 50)),
        "straight_median_p99": float(np.percentile(straight, 99)),
        "straight_median_max": float(straight.max()),
        "straight_raw_above_1_pct": float(100 * np.mean(k[~near] > 1.0)),
        "bends_found": int(hit.sum()),
        "bends_missed": int((~hit).sum()),
        "false_bends": false_bends,
    }


def _main() -> None:  # pragma: no cover - a report for docs/simulator.md
    import argparse
    import json

    ap = argparse.ArgumentParser(description="10-lap calibration figures of a slip preset")
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--slip", default="paper")
    ap.add_argument("--odometers", type=int, default=3)
    a = ap.parse_args()
    t0 = time.perf_counter()
    run = simulate_run("paper-test-circuit", laps=a.laps, slip=a.slip, seed=a.seed,
                       n_odometers=a.odometers)
    t1 = time.perf_counter()
    records = golden.run(run.header, run.counts, run.imu)
    t2 = time.perf_counter()
    fig = paper_figures(run, records)
    fig.update(simulate_s=round(t1 - t0, 2), daq_s=round(t2 - t1, 2),
               steps=len(run.counts.counts))
    print(json.dumps(fig, indent=1))


if __name__ == "__main__":
    _main()
