# Ref: paper sec. 3 (10 laps: best long counter 189.4 m, CntS 221.5 m, expected 224.6 m;
# Ref:   slip and loss of contact at bends, flanges, gates and 4-6 in branches; every elbow
# Ref:   shows K > 10 1/m, worst case 14.65 1/m when one odometer moves Sd and two slip;
# Ref:   branches ~5 1/m) and sec. 3.1-3.2 (transient, partial or complete slip and loss
# Ref:   of contact from contact forces, roughness, vibration and discontinuities).
# Ref: ASME B36.10M (NPS 4 OD 114.3 mm, NPS 6 OD 168.3 mm) for branch openings.
# Ref: ASME B16.9 (long-radius elbow R = 1.5 x NPS: 0.381 m for NPS 10).
"""Odometer slip: how much of its contact point's path each wheel actually rolls.

A slipping wheel rolls less than the path under it, never more. The model combines,
per odometer ``i`` and per step, a rolled fraction ``f_i`` in [0, 1]:

``f_i = (1 - creep_i(s)) * prod over events e covering the step (1 - depth_e,i)``

- **creep**: a small continuous slip of every wheel in contact, ``creep`` on average,
  varying smoothly per odometer by ``+-creep_spread`` (relative) over metres. Equal on
  all wheels it does not change the curvature (eq. 16 depends on ratios only) but it
  shortens CntS as much as the long counters.
- **bounces** (tool level): the tool is knocked off centre towards a random direction
  ``alpha`` in the tool frame; every odometer with ``cos(theta_i - alpha) <
  lift_threshold`` (the far side) loses contact (depth 1) over a length uniform in
  ``bounce_length_m``. With 3 odometers and the paper threshold (0.45) a bounce lifts
  two wheels 94 % of the time, else one: the remaining wheel keeps the trigger going
  (CntS barely suffers) while the lifted ones lose distance and the sample's K jumps
  to 2/r = 14.65 1/m (or 1/r = 7.3 1/m).
- **skids** (per odometer, independent): depth uniform in ``skid_depth`` over a length
  uniform in ``skid_length_m``.

Bounces and skids arrive as renewal processes in distance whose spacing is gamma
distributed with shape ``regularity`` (1 = Poisson; larger = more even spacing, like a
vibration). Their rates follow from their causes:

- **curvature**: in the zone of a bend (the bend extended by ``elbow_margin_m`` at both
  ends, where the tool body enters and leaves it) the rate is
  ``rate + (elbow_rate - rate) * w`` with the bend weight
  ``w = clip((K D - 1 / bend_onset_r_over_d) / (1 / bend_full_r_over_d - 1 /
  bend_onset_r_over_d), 0, 1)``, ``K = 1 / R`` the bend's curvature and ``D`` the pipe
  bore (:meth:`SlipModel.bend_weight`): the tool body's misfit in a bend (its sagitta
  ``L^2 K / 8`` against the radial clearance, with the tool length ``L`` and the
  clearance both scaling with ``D``) and the change of the wheel loads grow with ``K``.
  A bend of ``R >= bend_onset_r_over_d`` diameters rolls like a straight (``w = 0``); at
  ``R <= bend_full_r_over_d`` diameters (the paper's elbows, R 0.381 m = 1.5 bores of
  the 10 in pipe) it has the full elbow-zone rates ``elbow_bounce_rate_per_m`` /
  ``elbow_skid_rate_per_m``. ``rate`` is ``bounce_rate_per_m`` / ``skid_rate_per_m``.
- **speed**: every random rate is multiplied by :meth:`SlipModel.speed_factor`,
  ``(v / speed_ref_mps) ** speed_exponent`` with ``v`` the run's nominal speed (1 at
  the paper's 0.5 m/s).

A random bounce in a bend zone is an elbow bounce (cause ``elbow``, length
``elbow_bounce_length_m``, gap ``elbow_bounce_gap_m``) with probability ``w`` (in a full
zone every one, without a draw, as in the paper's elbows), else a plain one. The tool
bounces once at a time and settles between bounces: a random plain bounce is dropped
when it comes closer than ``bounce_gap_m`` to another bounce (``elbow_bounce_gap_m``
between elbow bounces) or closer than ``feature_clearance_m`` to a feature; the
fixed-place bounces below always win.
Features cause their own events, at fixed places:

- every pass through a tight bend (``R < elbow_bounce_max_r_over_d`` bores): one
  contact loss of all far-side wheels, with ``alpha`` on a random odometer (for 3
  odometers: two wheels lifted, K = 14.65 1/m), length uniform in ``elbow_bounce_m``
  (``elbow_bounce=True``), so every elbow shows a K > 10 sample. It is the impact of
  the tool's nose on the outer wall where the curvature steps from 0 to ``1 / R``, one
  per pass whatever the bend's length; a bend wide enough for the body to follow it
  without touching the wall (a field bend) has no such impact;
- flanges and welds: a bounce with probability ``flange_bounce`` / ``weld_bounce``
  (length uniform in ``joint_bounce_m``);
- gate valves: every wheel loses contact over the gate slot (``valve_gap_m`` at the
  valve's middle; all odometers at once, so no sample is taken there);
- branches: an odometer whose angle in the pipe (``theta_i`` + roll) is within the
  opening's half-angle (``asin(branch OD / pipe ID)``) of the branch azimuth loses
  traction at the downstream edge of the opening (depth uniform in ``branch_depth``,
  length uniform in ``branch_edge_m``): K ~ 4-6 1/m on a few samples; with probability
  ``branch_bounce`` the tool also bounces there (``branch_bounce_m``).

A step is covered by an event when its centreline midpoint lies inside the event.
All randomness comes from the generator passed in, so a seed fixes every event.
:data:`PAPER` is calibrated to the paper's 10-lap figures (``docs/simulator.md``);
:data:`NONE` rolls exactly the path. ``python -m odoscope.sim.slip`` prints the bend
law's effect on single bends of 1.5 to 40 bores (the figures in ``docs/simulator.md``).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace

import numpy as np

from .pipeline import PAPER_OD_M, PAPER_WALL_M, Pipeline

__all__ = ["NONE", "PAPER", "PRESETS", "SlipEvents", "SlipModel", "bend_weights",
           "pipe_bore_m", "rolled_fraction"]

# NPS -> outside diameter in metres (ASME B36.10M)
_NPS_OD_M = {2: 0.0603, 3: 0.0889, 4: 0.1143, 6: 0.1683, 8: 0.2191, 10: 0.27305,
             12: 0.3239}

CAUSES = ("bounce", "skid", "elbow", "flange", "weld", "valve", "branch")


@dataclass(frozen=True)
class SlipModel:
    """Parameters of the slip model (see the module docstring). Rates are events per
    metre of centreline travel on plain straights; lengths are centreline metres."""

    name: str = "custom"
    creep: float = 0.0
    creep_spread: float = 0.0
    creep_wavelength_m: float = 4.0
    bounce_rate_per_m: float = 0.0
    elbow_bounce_rate_per_m: float = 0.0
    bounce_length_m: tuple[float, float] = (0.02, 0.05)
    elbow_bounce_length_m: tuple[float, float] = (0.02, 0.05)
    lift_threshold: float = 0.3
    bounce_gap_m: float = 0.01
    elbow_bounce_gap_m: float = 0.01
    feature_clearance_m: float = 0.0
    skid_rate_per_m: float = 0.0
    elbow_skid_rate_per_m: float = 0.0
    skid_length_m: tuple[float, float] = (0.01, 0.04)
    skid_depth: tuple[float, float] = (0.3, 1.0)
    regularity: float = 1.0
    elbow_margin_m: float = 0.0
    elbow_bounce: bool = False
    elbow_bounce_m: tuple[float, float] = (0.035, 0.07)
    flange_bounce: float = 0.0
    weld_bounce: float = 0.0
    joint_bounce_m: tuple[float, float] = (0.01, 0.03)
    valve_gap_m: float = 0.0
    branch_depth: tuple[float, float] = (0.0, 0.0)
    branch_edge_m: tuple[float, float] = (0.02, 0.04)
    branch_bounce: float = 0.0
    branch_bounce_m: tuple[float, float] = (0.04, 0.07)
    bend_onset_r_over_d: float = 5.0
    bend_full_r_over_d: float = 1.5
    elbow_bounce_max_r_over_d: float = 5.0
    speed_ref_mps: float = 0.5
    speed_exponent: float = 1.0

    def __post_init__(self) -> None:
        for name in ("creep", "lift_threshold"):
            v = getattr(self, name)
            if not -1.0 <= v < 1.0:
                raise ValueError(f"SlipModel.{name} must be in [-1, 1), not {v}")
        if self.creep < 0:
            raise ValueError(f"SlipModel.creep must not be negative, not {self.creep}")
        if not 0 <= self.creep_spread <= 1:
            raise ValueError("SlipModel.creep_spread must be in [0, 1]")
        for name in ("bounce_rate_per_m", "elbow_bounce_rate_per_m", "skid_rate_per_m",
                     "elbow_skid_rate_per_m", "elbow_margin_m", "valve_gap_m",
                     "bounce_gap_m", "elbow_bounce_gap_m", "feature_clearance_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"SlipModel.{name} must not be negative")
        for name in ("creep_wavelength_m", "regularity"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SlipModel.{name} must be positive")
        for name in ("flange_bounce", "weld_bounce", "branch_bounce"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"SlipModel.{name} is a probability in [0, 1]")
        for name in ("skid_depth", "branch_depth"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi <= 1:
                raise ValueError(f"SlipModel.{name} must be (lo, hi) with 0 <= lo <= hi <= 1")
        for name in ("bounce_length_m", "elbow_bounce_length_m", "skid_length_m",
                     "elbow_bounce_m", "joint_bounce_m", "branch_edge_m", "branch_bounce_m"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"SlipModel.{name} must be (lo, hi) with 0 < lo <= hi")
        full, onset = self.bend_full_r_over_d, self.bend_onset_r_over_d
        if not (0 < full < onset and math.isfinite(full)):
            raise ValueError(f"SlipModel.bend_full_r_over_d must be positive and below "
                             f"bend_onset_r_over_d, not {full!r} and {onset!r}")
        for name in ("elbow_bounce_max_r_over_d", "speed_ref_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SlipModel.{name} must be positive")
        if not (self.speed_exponent >= 0 and math.isfinite(self.speed_exponent)):
            raise ValueError(f"SlipModel.speed_exponent must be finite and not negative, "
                             f"not {self.speed_exponent!r}")

    def with_(self, **changes: object) -> SlipModel:
        """A copy with some parameters changed."""
        return replace(self, **changes)

    def bend_weight(self, curvature_per_m: float | np.ndarray, bore_m: float
                    ) -> np.ndarray:
        """Share of the elbow-zone rates a bend of curvature ``K`` (1/m) in a pipe of
        bore ``D`` (m) gets, in [0, 1]: 0 for ``R >= bend_onset_r_over_d * D``, 1 for
        ``R <= bend_full_r_over_d * D``, linear in ``K`` between."""
        kd = np.asarray(curvature_per_m, np.float64) * bore_m
        lo, hi = 1.0 / self.bend_onset_r_over_d, 1.0 / self.bend_full_r_over_d
        return np.where(kd >= hi, 1.0, np.where(kd > lo, (kd - lo) / (hi - lo), 0.0))

    def speed_factor(self, speed_mps: float) -> float:
        """Factor on every random rate at nominal speed ``speed_mps`` (m/s):
        ``(v / speed_ref_mps) ** speed_exponent``, exactly 1 at the reference speed.
        Raises ``ValueError`` unless ``speed_mps`` is positive and finite."""
        v = float(speed_mps)
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"speed must be positive and finite, not {speed_mps!r}")
        if v == self.speed_ref_mps:
            return 1.0
        return (v / self.speed_ref_mps) ** self.speed_exponent

    def zone_rates(self, curvature_per_m: float | np.ndarray, bore_m: float,
                   speed_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(bounce, skid)`` rates per metre in the zone of a bend of curvature ``K``
        (0: a straight) at nominal speed ``speed_mps`` (None: ``speed_ref_mps``)."""
        w = self.bend_weight(curvature_per_m, bore_m)
        f = 1.0 if speed_mps is None else self.speed_factor(speed_mps)
        return (_blend(self.bounce_rate_per_m, self.elbow_bounce_rate_per_m, w) * f,
                _blend(self.skid_rate_per_m, self.elbow_skid_rate_per_m, w) * f)

    @property
    def is_none(self) -> bool:
        """True when the model never slips."""
        return (self.creep == 0 and self.bounce_rate_per_m == 0 and self.skid_rate_per_m == 0
                and self.elbow_bounce_rate_per_m == 0 and self.elbow_skid_rate_per_m == 0
                and not self.elbow_bounce and self.flange_bounce == 0
                and self.weld_bounce == 0 and self.valve_gap_m == 0 and self.branch_bounce == 0
                and self.branch_depth[1] == 0)


#: No slip at all: every wheel rolls exactly its contact point's path.
NONE = SlipModel(name="none")

#: Calibrated to the paper's 10 laps of the test circuit (docs/simulator.md).
PAPER = SlipModel(
    name="paper",
    creep=0.018,
    creep_spread=0.2,
    bounce_rate_per_m=5.0,
    elbow_bounce_rate_per_m=80.0,
    bounce_length_m=(0.03, 0.06),
    elbow_bounce_length_m=(0.03, 0.08),
    lift_threshold=0.45,
    bounce_gap_m=0.12,
    elbow_bounce_gap_m=0.005,
    feature_clearance_m=0.15,
    skid_rate_per_m=0.0,
    elbow_skid_rate_per_m=0.0,
    regularity=12.0,
    elbow_margin_m=0.06,
    elbow_bounce=True,
    flange_bounce=1.0,
    weld_bounce=1.0,
    joint_bounce_m=(0.03, 0.06),
    valve_gap_m=0.04,
    branch_depth=(0.65, 0.85),
    branch_edge_m=(0.02, 0.04),
    branch_bounce=0.0,
)

PRESETS = {"paper": PAPER, "none": NONE}


@dataclass
class SlipEvents:
    """Every slip event of a run (creep excluded): centreline start and end in metres
    from the run start, odometer, depth (1 = no contact) and cause (index in
    :data:`CAUSES`)."""

    start_m: np.ndarray
    end_m: np.ndarray
    odometer: np.ndarray
    depth: np.ndarray
    cause: np.ndarray
    causes: tuple[str, ...] = field(default=CAUSES)

    def __len__(self) -> int:
        return len(self.start_m)


class _Builder:
    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, ...]] = []

    def add(self, start: np.ndarray, length: np.ndarray, odo: np.ndarray, depth: np.ndarray,
            cause: str) -> None:
        start = np.atleast_1d(np.asarray(start, np.float64))
        n = len(start)
        self.parts.append((start, start + np.broadcast_to(length, n),
                           np.broadcast_to(np.asarray(odo, np.int64), n).copy(),
                           np.broadcast_to(np.asarray(depth, np.float64), n).copy(),
                           np.full(n, CAUSES.index(cause), np.int8)))

    def events(self) -> SlipEvents:
        if not self.parts:
            z = np.zeros(0)
            return SlipEvents(z, z.copy(), np.zeros(0, np.int64), z.copy(),
                              np.zeros(0, np.int8))
        cols = [np.concatenate([p[k] for p in self.parts]) for k in range(5)]
        order = np.argsort(cols[0], kind="stable")
        return SlipEvents(*(c[order] for c in cols))


def _blend(rate: float, elbow_rate: float, w: np.ndarray) -> np.ndarray:
    """``rate + (elbow_rate - rate) w``, exactly ``rate`` at 0 and ``elbow_rate`` at 1."""
    return np.where(w >= 1, elbow_rate, np.where(w > 0, rate + (elbow_rate - rate) * w,
                                                 rate))


def pipe_bore_m(pipeline: Pipeline) -> float:
    """Inside diameter of ``pipeline`` in metres (the paper's 10 in schedule 40 bore,
    0.2545 m, when the pipeline gives no diameter)."""
    bore = pipeline.outer_diameter_m - 2 * pipeline.wall_thickness_m
    return bore if pipeline.outer_diameter_m > 0 and bore > 0 else PAPER_OD_M - 2 * PAPER_WALL_M


def bend_weights(model: SlipModel, pipeline: Pipeline, s: np.ndarray | float, laps: int = 1
                 ) -> np.ndarray:
    """Bend weight (:meth:`SlipModel.bend_weight`) at run distances ``s`` (m): that of
    the bend whose zone (the bend extended by ``elbow_margin_m`` at both ends) holds
    ``s``, the largest where zones overlap, 0 outside every zone. The random rates at
    ``s`` are ``rate + (elbow_rate - rate) * weight``, times the speed factor."""
    s = np.asarray(s, np.float64)
    flat = s.ravel()
    order = np.argsort(flat, kind="stable")
    w_sorted = _zone_weights(model, pipeline, flat[order], laps)
    out = np.empty(len(flat))
    out[order] = w_sorted
    return out.reshape(s.shape)


def _zone_weights(model: SlipModel, pipeline: Pipeline, grid: np.ndarray, laps: int
                  ) -> np.ndarray:
    """Bend weight on an ascending ``grid`` of run distances."""
    w = np.zeros(len(grid))
    bore = pipe_bore_m(pipeline)
    for a, b, sec, _ in _zones(pipeline, laps)["elbow"]:
        wk = float(model.bend_weight(sec.curvature, bore))
        if wk > 0:
            i0, i1 = np.searchsorted(grid, [a - model.elbow_margin_m,
                                            b + model.elbow_margin_m])
            np.maximum(w[i0:i1], wk, out=w[i0:i1])
    return w


def _smooth_noise(rng: np.random.Generator, x: np.ndarray, wavelength: float,
                  n_terms: int = 4) -> np.ndarray:
    """A smooth random function of x in [-1, 1] (sum of sinusoids, normalised)."""
    out = np.zeros_like(x)
    amp_sum = 0.0
    for _ in range(n_terms):
        lam = wavelength * rng.uniform(0.5, 2.0)
        a = rng.uniform(0.5, 1.0)
        out += a * np.sin(2 * np.pi * x / lam + rng.uniform(0, 2 * np.pi))
        amp_sum += a
    return out / amp_sum


def _renewal(rng: np.random.Generator, grid: np.ndarray, cum_rate: np.ndarray,
             shape: float) -> np.ndarray:
    """Event positions of a renewal process with gamma(shape) spacing of mean 1 in the
    warped coordinate ``cum_rate(grid)``."""
    total = float(cum_rate[-1])
    if total <= 0:
        return np.zeros(0)
    n = int(total + 6 * math.sqrt(total) + 10)
    gaps = rng.gamma(shape, 1.0 / shape, n)
    u = rng.uniform(0, 1) * gaps[0] + np.cumsum(gaps) - gaps[0]
    while u[-1] < total:  # pragma: no cover - the margin above makes this very rare
        more = rng.gamma(shape, 1.0 / shape, n)
        u = np.concatenate([u, u[-1] + np.cumsum(more)])
    u = u[u < total]
    return np.interp(u, cum_rate, grid)


def _disjoint(start: np.ndarray, end: np.ndarray, prio: np.ndarray, gap: np.ndarray
              ) -> np.ndarray:
    """Mask of the intervals kept when no two may come closer than the larger of their
    ``gap`` values: lower ``prio`` first, then in order of start; an interval that
    clashes with a kept neighbour is dropped."""
    keep = np.zeros(len(start), bool)
    kept_a: list[float] = []
    kept_b: list[float] = []
    kept_g: list[float] = []
    for k in np.lexsort((start, prio)):
        a, b, g = float(start[k]), float(end[k]), float(gap[k])
        j = bisect.bisect_left(kept_a, a)
        if j > 0 and kept_b[j - 1] + max(g, kept_g[j - 1]) > a:
            continue
        if j < len(kept_a) and kept_a[j] < b + max(g, kept_g[j]):
            continue
        kept_a.insert(j, a)
        kept_b.insert(j, b)
        kept_g.insert(j, g)
        keep[k] = True
    return keep


def _near(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, gap: float
          ) -> np.ndarray:
    """For each interval [a, b]: does some interval [c, d] come closer than ``gap``?"""
    if len(c) == 0:
        return np.zeros(len(a), bool)
    order = np.argsort(c)
    c, d = c[order], np.maximum.accumulate(d[order])
    j = np.searchsorted(c, b + gap)
    return (j > 0) & (d[np.maximum(j - 1, 0)] > a - gap)


def _zones(pipeline: Pipeline, laps: int) -> dict[str, list]:
    """Per cause: list of (start, end, object, lap) in run distance. A feature at the
    very start of the run is where the tool sits when armed: it causes no event."""
    length = pipeline.length_m
    out: dict[str, list] = {"elbow": [], "flange": [], "weld": [], "valve": [], "branch": []}
    for lap in range(laps):
        base = lap * length
        for _, sec, a, b in pipeline.elbows:
            out["elbow"].append((base + a, base + b, sec, lap))
        for f in pipeline.features:
            if base + f.end_m > 0:
                out[f.kind].append((base + f.s_m, base + f.end_m, f, lap))
    return out


def rolled_fraction(model: SlipModel, pipeline: Pipeline, s_end: np.ndarray,
                    roll_deg: np.ndarray, angles_deg: np.ndarray, rng: np.random.Generator,
                    laps: int = 1, speed_mps: float | None = None
                    ) -> tuple[np.ndarray, SlipEvents]:
    """Fraction of its contact point's path each odometer rolls in each step.

    ``s_end`` (T,): centreline run distance at the end of each step (non-decreasing,
    from 0 at the start of the run); ``roll_deg`` (T,): tool roll in the pipeline frame
    at each step; ``angles_deg`` (N,): odometer angles in the tool frame; ``speed_mps``:
    the run's nominal speed for :meth:`SlipModel.speed_factor` (None: the model's
    reference speed, factor 1). Returns ``(f, events)`` with ``f`` of shape (T, N) in
    [0, 1] and the :class:`SlipEvents`. A step is covered by an event when its
    centreline midpoint lies in the event. Raises ``ValueError`` on a bad speed.
    """
    speed = 1.0 if speed_mps is None else model.speed_factor(speed_mps)
    s_end = np.asarray(s_end, np.float64)
    theta = np.radians(np.asarray(angles_deg, np.float64))
    n = len(theta)
    t_steps = len(s_end)
    if model.is_none or t_steps == 0:
        return np.ones((t_steps, n)), _Builder().events()
    mid = np.concatenate([[s_end[0] / 2], (s_end[1:] + s_end[:-1]) / 2])
    total = float(s_end[-1])
    zones = _zones(pipeline, laps)
    ev = _Builder()

    # ---- bend zones on a 1 mm grid and the renewal processes
    dx = 1e-3
    grid = np.arange(0.0, total + 2 * dx, dx)
    weight = _zone_weights(model, pipeline, grid, laps)

    def process(rate: float, elbow_rate: float, split: bool = False
                ) -> tuple[np.ndarray, np.ndarray]:
        """Event positions and whether each is an elbow event (with ``split``: with
        probability the bend weight where the zone is partial)."""
        if rate <= 0 and elbow_rate <= 0:
            return np.zeros(0), np.zeros(0, bool)
        density = _blend(rate, elbow_rate, weight)
        if speed != 1.0:
            density = density * speed
        cum = np.concatenate([[0.0], np.cumsum(density[:-1] * dx)])
        pos = _renewal(rng, grid, cum, model.regularity)
        pos = pos[pos < total]
        w = weight[np.minimum(np.round(pos / dx).astype(np.int64), len(grid) - 1)]
        elbow = w >= 1
        part = (w > 0) & ~elbow
        if split and part.any():
            elbow[part] = rng.uniform(0, 1, int(part.sum())) < w[part]
        return pos, elbow

    def lifted(alpha: np.ndarray) -> np.ndarray:
        """(events, N) mask of the odometers a bounce towards alpha lifts."""
        return np.cos(theta[None, :] - alpha[:, None]) < model.lift_threshold

    bounces: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, int]] = []

    def add_bounces(start: np.ndarray, length: np.ndarray, alpha: np.ndarray,
                    cause: str, fixed: bool = True) -> None:
        start = np.atleast_1d(start)
        bounces.append((start, np.atleast_1d(length), np.atleast_1d(alpha),
                        CAUSES.index(cause), 0 if fixed else 1))

    def uniform_len(span: tuple[float, float], k: int) -> np.ndarray:
        return rng.uniform(span[0], span[1], k)

    pos, elbow = process(model.bounce_rate_per_m, model.elbow_bounce_rate_per_m, split=True)
    length = np.where(elbow, uniform_len(model.elbow_bounce_length_m, len(pos)),
                      uniform_len(model.bounce_length_m, len(pos)))
    alpha = rng.uniform(0, 2 * np.pi, len(pos))
    add_bounces(pos[~elbow], length[~elbow], alpha[~elbow], "bounce", fixed=False)
    add_bounces(pos[elbow], length[elbow], alpha[elbow], "elbow", fixed=False)
    for i in range(n):
        pos, elbow = process(model.skid_rate_per_m, model.elbow_skid_rate_per_m)
        lo, hi = model.skid_depth
        ev.add(pos, uniform_len(model.skid_length_m, len(pos)), i,
               rng.uniform(lo, hi, len(pos)), "skid")

    # ---- deterministic places
    bore = pipe_bore_m(pipeline)
    tight = [zz for zz in zones["elbow"]
             if zz[2].radius_m < model.elbow_bounce_max_r_over_d * bore]
    if model.elbow_bounce and tight:
        a = np.array([zz[0] for zz in tight])
        b = np.array([zz[1] for zz in tight])
        lo, hi = model.elbow_bounce_m
        length = rng.uniform(lo, hi, len(a))
        span = np.maximum(b - a - length, 0.0)
        start = a + span * rng.uniform(0.1, 0.9, len(a))
        alpha = theta[rng.integers(0, n, len(a))]
        add_bounces(start, length, alpha, "elbow")
    for kind, p in (("flange", model.flange_bounce), ("weld", model.weld_bounce)):
        if p > 0 and zones[kind]:
            s0 = np.array([zz[0] for zz in zones[kind]])
            hit = rng.uniform(0, 1, len(s0)) < p
            lo, hi = model.joint_bounce_m
            length = rng.uniform(lo, hi, len(s0))
            alpha = rng.uniform(0, 2 * np.pi, len(s0))
            add_bounces(s0[hit], length[hit], alpha[hit], kind)
    if model.branch_bounce > 0 and zones["branch"]:
        s1 = np.array([zz[1] for zz in zones["branch"]])
        hit = rng.uniform(0, 1, len(s1)) < model.branch_bounce
        lo, hi = model.branch_bounce_m
        length = rng.uniform(lo, hi, len(s1))
        alpha = rng.uniform(0, 2 * np.pi, len(s1))
        add_bounces(s1[hit] - length[hit] / 2, length[hit], alpha[hit], "branch")
    if model.valve_gap_m > 0 and zones["valve"]:
        centre = np.array([(zz[0] + zz[1]) / 2 for zz in zones["valve"]])
        for i in range(n):
            ev.add(centre - model.valve_gap_m / 2, model.valve_gap_m, i, 1.0, "valve")
    if model.branch_depth[1] > 0 and zones["branch"]:
        id_m = pipeline.outer_diameter_m - 2 * pipeline.wall_thickness_m
        for _, b, feat, _ in zones["branch"]:
            od = _NPS_OD_M.get(round(feat.size_in), feat.length_m)
            half = (math.asin(min(od / id_m, 1.0)) if id_m > 0 else math.radians(30.0))
            j = min(int(np.searchsorted(s_end, b)), t_steps - 1)
            wheel = theta + math.radians(float(roll_deg[j]))
            diff = np.angle(np.exp(1j * (wheel - math.radians(feat.azimuth_deg))))
            for i in np.nonzero(np.abs(diff) < half)[0]:
                lo, hi = model.branch_edge_m
                length = rng.uniform(lo, hi)
                ev.add(b - length / 2, length, int(i), rng.uniform(*model.branch_depth),
                       "branch")

    if bounces:
        # the tool bounces once at a time and settles in between: bounces closer than
        # their gap are dropped, fixed-place ones first (see the module docstring)
        start = np.concatenate([b[0] for b in bounces])
        length = np.concatenate([b[1] for b in bounces])
        alpha = np.concatenate([b[2] for b in bounces])
        cause = np.concatenate([np.full(len(b[0]), b[3]) for b in bounces])
        prio = np.concatenate([np.full(len(b[0]), b[4]) for b in bounces])
        gap = np.where(cause == CAUSES.index("bounce"), model.bounce_gap_m,
                       model.elbow_bounce_gap_m)
        keep = _disjoint(start, start + length, prio, gap)
        if model.feature_clearance_m > 0:
            # no random straight bounce within feature_clearance_m of a feature
            fa = np.array([z[0] for kind in ("flange", "weld", "valve", "branch")
                           for z in zones[kind]])
            fb = np.array([z[1] for kind in ("flange", "weld", "valve", "branch")
                           for z in zones[kind]])
            keep &= ~((cause == CAUSES.index("bounce"))
                      & _near(start, start + length, fa, fb, model.feature_clearance_m))
        mask = lifted(alpha[keep])
        for i in range(n):
            sel = mask[:, i]
            s_k, l_k, c_k = start[keep][sel], length[keep][sel], cause[keep][sel]
            for ci in np.unique(c_k):
                ev.add(s_k[c_k == ci], l_k[c_k == ci], i, 1.0, CAUSES[int(ci)])

    events = ev.events()

    # ---- per-step product: full contact losses counted, partial ones summed in log
    lost = np.zeros((t_steps + 1, n), np.int32)
    logf = np.zeros((t_steps + 1, n))
    j0 = np.searchsorted(mid, events.start_m, side="left")
    j1 = np.searchsorted(mid, events.end_m, side="left")
    full = events.depth >= 1.0
    np.add.at(lost, (j0[full], events.odometer[full]), 1)
    np.add.at(lost, (j1[full], events.odometer[full]), -1)
    part = ~full
    lg = np.log1p(-events.depth[part])
    np.add.at(logf, (j0[part], events.odometer[part]), lg)
    np.add.at(logf, (j1[part], events.odometer[part]), -lg)
    off = np.cumsum(lost, axis=0)[:t_steps] > 0
    frac = np.exp(np.cumsum(logf, axis=0)[:t_steps])
    frac = np.minimum(frac, 1.0)
    if model.creep > 0:
        creep = np.empty((t_steps, n))
        for i in range(n):
            w = _smooth_noise(rng, mid, model.creep_wavelength_m)
            creep[:, i] = model.creep * (1 + model.creep_spread * w)
        frac *= 1.0 - creep
    frac[off] = 0.0
    return frac, events


def _bend_report(seeds: range = range(1, 6)) -> list[dict]:  # pragma: no cover - docs
    """Single 90 deg bends of 1.5 to 40 bores (and a straight) in the paper's 10 in pipe,
    3 m of straight either side, ``PAPER`` slip, 0.5 m/s: per bend radius the bend
    weight, the zone bounce rate, the share of samples inside the bend with raw K above
    5 1/m, the elbow-cause events per run and the long counters' loss inside the bend
    (means over ``seeds``)."""
    from odoscope.host.analysis import curvature_profile
    from odoscope.host.bends import BendParams
    from odoscope.host.distance import distances, truth_at

    from . import golden
    from .pig import simulate_run
    from .pipeline import Section

    bore = PAPER_OD_M - 2 * PAPER_WALL_M
    params = BendParams(min_turn_deg=0.0, max_kr=None)
    rows = []
    for r_over_d in (1.5, 3.0, 5.0, 10.0, 40.0, math.inf):
        if math.isinf(r_over_d):
            secs = (Section("straight", length_m=6.0),)
            span, k = (1.5, 4.5), 0.0
        else:
            radius = r_over_d * bore
            secs = (Section("straight", length_m=3.0),
                    Section("elbow", angle_deg=90.0, radius_m=radius),
                    Section("straight", length_m=3.0))
            span, k = (3.0, 3.0 + math.pi / 2 * radius), 1.0 / radius
        pipe = Pipeline("bend", secs, outer_diameter_m=PAPER_OD_M,
                        wall_thickness_m=PAPER_WALL_M)
        above, n_elbow, loss = [], [], []
        for seed in seeds:
            run = simulate_run(pipe, seed=seed, slip="paper")
            rec = golden.run(run.header, run.counts, run.imu)
            dist = distances(run.header, rec, run.truth)
            prof = curvature_profile(run.header, dist, rec["imu_roll"], bend_params=params)
            s = truth_at(run.truth, dist.time_s, run.truth.distance_m)
            sel = (s > span[0]) & (s < span[1])
            above.append(float(np.mean(prof.k[sel] > 5.0)))
            n_elbow.append(int(np.sum(run.events.cause == CAUSES.index("elbow"))))
            t = run.truth
            inb = (t.distance_m > span[0]) & (t.distance_m < span[1])
            dw = np.diff(t.wheel_distance_m, axis=0, prepend=0)
            dc = np.diff(t.counted_distance_m, axis=0, prepend=0)
            loss.append(float((dw - dc)[inb].sum() / dw[inb].sum()))
        rows.append({"r_over_d": r_over_d, "k_per_m": k,
                     "weight": float(PAPER.bend_weight(k, bore)),
                     "bounce_rate_per_m": float(PAPER.zone_rates(k, bore)[0]),
                     "k_above_5_pct": 100 * float(np.mean(above)),
                     "elbow_events": float(np.mean(n_elbow)),
                     "long_loss_pct": 100 * float(np.mean(loss))})
    return rows


if __name__ == "__main__":  # pragma: no cover
    print("| R / D | K (1/m) | bend weight | zone bounces per m | samples K > 5 1/m "
          "| elbow events per run | long-counter loss |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for row in _bend_report():
        name = "straight" if math.isinf(row["r_over_d"]) else f"{row['r_over_d']:g}"
        print(f"| {name} | {row['k_per_m']:.3f} | {row['weight']:.2f} | "
              f"{row['bounce_rate_per_m']:.1f} | {row['k_above_5_pct']:.1f} % | "
              f"{row['elbow_events']:.1f} | {row['long_loss_pct']:.1f} % |")
