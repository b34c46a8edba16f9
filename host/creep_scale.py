# Ref: paper sec. 2.2, eqs. 14-17: K and phi from ratios of the odometer displacements
# Ref:   (d_i = s0 (1 - K r cos(theta_i - phi))), so a creep common to all wheels cancels.
# Ref: paper sec. 2.3.1 (MTi-30 attitude: roll, pitch, yaw; 0.2 / 0.5 / 1.0 deg).
# Ref: docs/creep.md (this estimator: principle, assumptions, measured figures).
# Ref: docs/analysis.md ("Bend-corrected, slip-robust distance": the distance corrected here).
"""The creep common to all wheels, measured in every bend from the IMU turn and the
odometer curvature, and the distance corrected for it.

A wheel that creeps by ``c`` rolls ``(1 - c)`` of its path. A creep common to all wheels
shortens every odometer distance alike (the bend-corrected distance of
:mod:`odoscope.host.robust_distance` included) but leaves the curvature untouched: K of
eqs. 14-17 is a ratio of displacement differences to their mean. In a bend of constant
curvature ``K`` the IMU's heading change ``theta`` is absolute, so the bend's true arc is
``L = theta / K`` while the odometers measured ``L_odo = (1 - c) L``. Per bend

``scale = L_odo / L = K_odo L_odo / theta_IMU``  (1 without creep)

and the corrected distance is the odometers' distance divided by the scale.

Per bend (docs/creep.md):

1. **Steps through slip.** The odometer distance ``S`` is the cumulative sum of the
   robust steps, except that a step the robust fit did not make on every wheel
   (carried, a wheel rejected, a fit over the limit) or a step much slower than its
   neighbours (every wheel lifted: a gate valve's slot) is replaced by the speed of the
   clean steps around it, interpolated in time, times its duration (``bridge``; only
   over runs of at most ``max_bridge_s``). The tool's speed changes over seconds, a
   slip run lasts tens of milliseconds.
2. **Turn and arc.** On the straight before and after the bend (``flat_m`` each, kept
   ``guard_m`` off the detected edges and off the neighbouring bends) the mean IMU
   heading (from yaw and pitch) gives the bend plane; the heading angle ``psi`` in that
   plane is fitted, against ``S``, by a flat - ramp - flat line (least squares, edges
   ``S1``, ``S2`` searched on refining grids). ``theta`` is the step between the two
   flats, ``L_odo = S2 - S1``: the fit uses every IMU sample around the bend, so
   neither depends on where slip hides the bend's ends from the odometers.
3. **Curvature.** ``K_odo`` is the median curvature of the clean steps inside the ramp
   (``edge_fraction`` of it off each end).
4. **Rejected** (``status``, with the reason): no IMU data or no straight on a side,
   turn below ``min_turn_deg``, ``K r`` below ``min_kr`` (there a differential creep of
   a few 0.1 % between wheels fakes a curvature comparable with the bend's), fewer than
   ``min_clean`` clean steps in the bend, a fit at the edge of its search, and, in the
   combination, outliers beyond ``clip_sigma``.

The per-bend uncertainty ``sigma`` (relative) combines the ramp fit's
``sqrt(12) rms / (theta sqrt(n))`` (rms: the fit's residual, n: the IMU samples on the
ramp), the flats' share of ``theta``, the curvature's ``1.4826 MAD / sqrt(n) / K`` and
a floor ``sigma_floor`` (1 %) for what the fit cannot see.
The bends are combined by their weighted mean (weights ``1 / sigma^2``) with iterative
clipping; its uncertainty is ``sqrt(1 / sum w)``, inflated by the scatter when the
bends disagree more than their sigmas say. One factor for the whole run by default
(creep that varies over metres averages out along many bends, while one bend's figure
is good to about 1-2 %); with ``window_bends`` a running combination over that many
bends, interpolated along ``S`` between bend centres.

Without IMU data, bends or enough usable bends the scale is 1 and ``flag`` says why
(the bridged distance is still returned).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .bends import heading_vectors, running_median
from .format import Status

if TYPE_CHECKING:
    from .analysis import AnalysisResult

__all__ = [
    "CSV_COLUMNS",
    "USED",
    "BendScale",
    "CreepScale",
    "clean_steps",
    "creep_scale",
    "estimate_creep_scale",
    "heading_vectors",
]

#: Columns of :meth:`CreepScale.write_csv`, units in the names.
CSV_COLUMNS = ("number", "first", "last", "position_m", "imu_turn_deg", "curvature_1_m",
               "odometer_arc_m", "true_arc_m", "scale", "sigma", "weight", "status")

USED = "used"


@dataclass(frozen=True)
class BendScale:
    """One bend's scale estimate.

    - ``number``: the bend's number in the bend list; ``first``/``last``: its record
      indices (inclusive), as detected.
    - ``position_m``: the corrected distance at the fitted ramp's middle (metres).
    - ``imu_turn_deg``: the IMU turn ``theta`` between the two flats (degrees);
      ``curvature_1_m``: ``K_odo`` (1/m); ``odometer_arc_m``: ``L_odo``;
      ``true_arc_m``: ``theta / K_odo`` (metres). NaN where not computed.
    - ``scale``: ``L_odo / (theta / K_odo)``, NaN where not computed; ``sigma``: its
      relative 1-sigma uncertainty; ``weight``: its weight in the combination (0 when
      not used).
    - ``status``: ``"used"`` or why the bend was rejected.
    """

    number: int
    first: int
    last: int
    position_m: float
    imu_turn_deg: float
    curvature_1_m: float
    odometer_arc_m: float
    true_arc_m: float
    scale: float
    sigma: float
    weight: float
    status: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        return {c: _num(getattr(self, c)) for c in CSV_COLUMNS}


@dataclass(frozen=True)
class CreepScale:
    """The creep scale of a run of M samples.

    - ``bends``: one :class:`BendScale` per bend given, in order.
    - ``scale`` (M,): the scale at every sample (1 where there is no information);
      ``global_scale``: the weighted mean over the used bends (1.0 when flagged);
      ``uncertainty``: its 1-sigma uncertainty (absolute, same unit as the scale; NaN
      when flagged).
    - ``ds_m`` (M,): the corrected step of every sample (metres, bridged and divided by
      the scale; the sign of the input step kept); ``distance_m`` (M,): its cumulative
      sum from arm; ``bridged`` (M,) bool: steps taken from the speed.
    - ``method``: ``"global"``, ``"running"`` or ``"none"``; ``flag``: None, or why the
      scale is 1 (``"no IMU data"``, ``"no bends"``, ``"too few usable bends (n of
      min)"``, ``"no robust distance"``).
    - ``settings``: the parameters used.
    """

    bends: tuple[BendScale, ...]
    scale: np.ndarray
    global_scale: float
    uncertainty: float
    ds_m: np.ndarray
    distance_m: np.ndarray
    bridged: np.ndarray
    method: str
    flag: str | None
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def n_used(self) -> int:
        return sum(1 for b in self.bends if b.status == USED)

    @property
    def total_m(self) -> float:
        """Corrected distance at the last sample (0 without samples)."""
        return float(self.distance_m[-1]) if len(self.distance_m) else 0.0

    @property
    def creep_pct(self) -> float:
        """The creep the global scale stands for, ``100 (1 - global_scale)``."""
        return 100.0 * (1.0 - self.global_scale)

    def rejected(self) -> dict[str, int]:
        """Bends per rejection reason."""
        out: dict[str, int] = {}
        for b in self.bends:
            if b.status != USED:
                out[b.status] = out.get(b.status, 0) + 1
        return dict(sorted(out.items()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary with the bend table."""
        return {
            "method": self.method,
            "flag": self.flag,
            "global_scale": _num(self.global_scale),
            "uncertainty": _num(self.uncertainty),
            "creep_pct": _num(self.creep_pct),
            "distance_m": _num(self.total_m),
            "bends": len(self.bends),
            "bends_used": self.n_used,
            "rejected": self.rejected(),
            "bridged_samples": int(np.count_nonzero(self.bridged)),
            "scale_min": _num(float(self.scale.min())) if len(self.scale) else None,
            "scale_max": _num(float(self.scale.max())) if len(self.scale) else None,
            "settings": {k: _num(v) for k, v in self.settings.items()},
            "per_bend": [b.to_dict() for b in self.bends],
        }

    def write_csv(self, path: str | Path) -> Path:
        """The bend table, one row per bend, columns :data:`CSV_COLUMNS` (floats
        ``%.6g``, empty cells for NaN)."""
        path = Path(path)
        lines = [",".join(CSV_COLUMNS)]
        for b in self.bends:
            cells = []
            for c in CSV_COLUMNS:
                v = getattr(b, c)
                if isinstance(v, float):
                    cells.append(f"{v:.6g}" if math.isfinite(v) else "")
                else:
                    cells.append(str(v))
            lines.append(",".join(cells))
        path.write_text("\n".join(lines) + "\n")
        return path

    def write_json(self, path: str | Path) -> Path:
        """:meth:`to_dict` as JSON."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return path


def _num(v: Any) -> Any:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _positive(name: str, value: object, *, zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, not {value!r}")
    v = float(value)
    if v < 0 or (v == 0 and not zero):
        raise ValueError(f"{name} must be {'non-negative' if zero else 'positive'}, "
                         f"not {value!r}")
    return v


def _count(name: str, value: object, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, not {value!r}")
    return int(value)


def clean_steps(result: AnalysisResult) -> np.ndarray:
    """(M,) bool: samples the robust distance fitted on every enabled wheel, within its
    limits, not carried and not bridged (all False without a robust distance)."""
    rb = result.robust
    if rb is None:
        return np.zeros(result.distance.n_samples, bool)
    return (~rb.carried & ~rb.limit_hit & ~rb.bridged & ~rb.rejected.any(axis=1)
            & (rb.ds_m != 0.0))


def _bridge(t: np.ndarray, step: np.ndarray, clean: np.ndarray, max_bridge_s: float,
            slow_ratio: float, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(steps, bridged mask): non-clean or slow steps in short runs from the speed."""
    m = len(step)
    dt = np.diff(t, prepend=0.0) if m else np.zeros(0)
    if m == 0:
        return step.copy(), np.zeros(0, bool)
    dt[0] = t[0] if m else 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(clean & (dt > 0), np.abs(step) / dt, np.nan)
    vmed = running_median(v, window)
    with np.errstate(invalid="ignore"):
        slow = clean & (v < slow_ratio * vmed)
    good = clean & ~slow & np.isfinite(v)
    good[0] = False  # from arm the tool starts from rest
    out = step.copy()
    bridged = np.zeros(m, bool)
    if good.sum() < 2:
        return out, bridged
    gi = np.flatnonzero(good)
    bad = ~good
    bad[0] = False
    e = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(e == 1), np.flatnonzero(e == -1)
    for a, b in zip(starts, ends, strict=True):
        if a == 0 or b >= m or not good[a - 1] or not good[b]:
            continue  # the run must be framed by clean steps on both sides
        if t[b - 1] - t[a - 1] > max_bridge_s:
            continue
        j = np.searchsorted(gi, a)
        lo, hi = gi[max(j - 3, 0):j], gi[j:j + 3]  # up to three clean steps each side
        va, vb = float(np.median(v[lo])), float(np.median(v[hi]))
        ta, tb = float(np.mean(t[lo])), float(np.mean(t[hi]))
        tm = t[a:b] - 0.5 * dt[a:b]
        vi = va + (vb - va) * (tm - ta) / (tb - ta) if tb > ta else np.full(b - a, va)
        sign = np.where(step[a:b] < 0, -1.0, 1.0)
        out[a:b] = sign * vi * dt[a:b]
        bridged[a:b] = True
    return out, bridged


def _between(x: np.ndarray, lo: float, lo_in: bool, hi: float, hi_in: bool,
             ordered: bool) -> slice | np.ndarray:
    """The samples with ``lo < x`` (``<=`` if ``lo_in``) and ``x < hi`` (``<=`` if
    ``hi_in``): a slice by bisection when ``ordered`` (``x`` never decreases), else a
    mask."""
    if not ordered:
        return ((x >= lo) if lo_in else (x > lo)) & ((x <= hi) if hi_in else (x < hi))
    a = int(np.searchsorted(x, lo, side="left" if lo_in else "right"))
    b = int(np.searchsorted(x, hi, side="right" if hi_in else "left"))
    return slice(a, max(a, b))


def _hinge(s: np.ndarray, psi: np.ndarray, s1: float, s2: float, span: float,
           steps: int = 25, rounds: int = 5) -> tuple[float, float, float, float, float, bool]:
    """Least-squares flat-ramp-flat fit ``psi = a0 + (a1 - a0) clip((s - S1) / (S2 - S1),
    0, 1)``. Returns (S1, S2, a0, a1, rms, at_edge): ``at_edge`` when the first grid's
    best edge lies on the grid's border."""
    best = (s1, s2, 0.0, 0.0, float("inf"))
    edge = False
    for rnd in range(rounds):
        g1 = np.linspace(s1 - span, s1 + span, steps)
        g2 = np.linspace(s2 - span, s2 + span, steps)
        a1g, a2g = np.meshgrid(g1, g2, indexing="ij")
        length = a2g - a1g
        ok = length > 1e-4
        x = np.clip((s[None, None, :] - a1g[..., None])
                    / np.where(ok, length, 1.0)[..., None], 0.0, 1.0)
        u = 1.0 - x
        suu, sxx, sux = (u * u).sum(-1), (x * x).sum(-1), (u * x).sum(-1)
        bu, bx = (u * psi).sum(-1), (x * psi).sum(-1)
        det = suu * sxx - sux * sux
        ok &= np.abs(det) > 1e-9 * np.maximum(suu * sxx, 1e-300)
        det = np.where(ok, det, 1.0)
        a0 = (bu * sxx - bx * sux) / det
        a1 = (suu * bx - sux * bu) / det
        rss = ((psi - a0[..., None] * u - a1[..., None] * x) ** 2).sum(-1)
        rss = np.where(ok, rss, np.inf)
        i, j = np.unravel_index(int(np.argmin(rss)), rss.shape)
        if not math.isfinite(float(rss[i, j])):
            return s1, s2, float("nan"), float("nan"), float("nan"), True
        if rnd == 0:
            edge = i in (0, steps - 1) or j in (0, steps - 1)
        s1, s2 = float(g1[i]), float(g2[j])
        best = (s1, s2, float(a0[i, j]), float(a1[i, j]), float(rss[i, j]))
        span = 2.0 * (2.0 * span / (steps - 1))
    rms = math.sqrt(best[4] / max(len(s) - 4, 1))
    return best[0], best[1], best[2], best[3], rms, edge


def _combine(x: np.ndarray, sig: np.ndarray, clip: float) -> tuple[float, float, np.ndarray]:
    """Weighted mean with iterative clipping: (mean, uncertainty, kept mask)."""
    keep = np.isfinite(x) & np.isfinite(sig) & (sig > 0)
    mean = float("nan")
    for _ in range(10):
        if not keep.any():
            return float("nan"), float("nan"), keep
        w = 1.0 / sig[keep] ** 2
        mean = float(np.sum(w * x[keep]) / np.sum(w))
        z = (x - mean) / sig
        zk = z[keep]
        spread = max(1.0, 1.4826 * float(np.median(np.abs(zk - np.median(zk)))))
        new = np.isfinite(x) & np.isfinite(sig) & (sig > 0) & (np.abs(z) <= clip * spread)
        if np.array_equal(new, keep):
            break
        keep = new
    w = 1.0 / sig[keep] ** 2
    n = int(keep.sum())
    chi2 = float(np.sum(w * (x[keep] - mean) ** 2))
    unc = math.sqrt(1.0 / float(np.sum(w))) * (math.sqrt(max(1.0, chi2 / (n - 1)))
                                               if n > 1 else 1.0)
    return mean, unc, keep


def estimate_creep_scale(
    time_s: np.ndarray,
    ds_m: np.ndarray,
    clean: np.ndarray,
    k: np.ndarray,
    yaw_deg: np.ndarray | None,
    pitch_deg: np.ndarray | None,
    bends: Sequence[Any],
    *,
    odometer_radius_m: float,
    imu_valid: np.ndarray | None = None,
    flat_m: float = 0.5,
    guard_m: float = 0.1,
    min_flat: int = 5,
    min_turn_deg: float = 10.0,
    min_kr: float = 0.1,
    min_clean: int = 3,
    edge_fraction: float = 0.1,
    min_bends: int = 3,
    clip_sigma: float = 3.0,
    sigma_floor: float = 0.01,
    window_bends: int | None = None,
    bridge: bool = True,
    max_bridge_s: float = 0.5,
    slow_ratio: float = 0.5,
) -> CreepScale:
    """The creep scale of the module docstring from plain per-sample arrays.

    Args:
        time_s (M,): sample times, seconds, increasing.
        ds_m (M,): the odometers' centreline step of each sample, metres (negative in
            reverse; the fit uses magnitudes), e.g. ``RobustDistance.ds_m``.
        clean (M,) bool: steps measured on every wheel without slip (the curvature and
            the speed are taken from these only), e.g. :func:`clean_steps`.
        k (M,): curvature of each sample, 1/m (used at clean samples only).
        yaw_deg, pitch_deg (M,): IMU attitude, degrees (None: no IMU).
        bends: the bends, objects with ``first``/``last`` record indices (inclusive;
            :class:`odoscope.host.bends.Bend`) or ``(first, last)`` pairs, in sample
            order; optional ``number`` (default: position in the list, from 1).
        odometer_radius_m: r of the odometer contacts (for ``min_kr``).
        imu_valid (M,) bool: samples with valid IMU data (default: finite yaw and pitch).
        flat_m, guard_m: length of each flat and its distance from the bend's detected
            edges and from the neighbouring bends (metres of ``S``).
        min_flat: fewest valid IMU samples on each flat.
        min_turn_deg, min_kr, min_clean, edge_fraction: see the module docstring.
        min_bends: fewest used bends for a scale (else 1, flagged).
        clip_sigma: clipping of the combination, in units of the bends' sigma.
        sigma_floor: relative uncertainty added (in quadrature) to every bend's: what
            the fit does not see (a differential creep between the wheels faking some
            curvature, slip the clean-step test lets through), docs/creep.md.
        window_bends: None for one global factor, else an odd number of bends of the
            running combination (global when fewer bends are used).
        bridge, max_bridge_s, slow_ratio: the bridging of step 1 (a clean step slower
            than ``slow_ratio`` times the running median speed of 15 clean steps
            counts as slipped).

    Returns:
        :class:`CreepScale`.

    Raises:
        ValueError: arrays of different lengths, a bend outside the samples, or a bad
            setting (the message names it).
    """
    for name, val in (("flat_m", flat_m), ("odometer_radius_m", odometer_radius_m),
                      ("max_bridge_s", max_bridge_s), ("clip_sigma", clip_sigma)):
        _positive(name, val)
    _positive("guard_m", guard_m, zero=True)
    _positive("sigma_floor", sigma_floor, zero=True)
    _positive("min_kr", min_kr, zero=True)
    if not 0 <= _positive("min_turn_deg", min_turn_deg, zero=True) < 180:
        raise ValueError(f"min_turn_deg must be below 180, not {min_turn_deg!r}")
    if not 0 <= _positive("edge_fraction", edge_fraction, zero=True) < 0.5:
        raise ValueError(f"edge_fraction must be below 0.5, not {edge_fraction!r}")
    if not 0 < _positive("slow_ratio", slow_ratio) < 1:
        raise ValueError(f"slow_ratio must be below 1, not {slow_ratio!r}")
    _count("min_flat", min_flat, 1)
    _count("min_clean", min_clean, 1)
    _count("min_bends", min_bends, 1)
    if window_bends is not None and (_count("window_bends", window_bends, 1) % 2 == 0):
        raise ValueError(f"window_bends must be odd, not {window_bends!r}")
    t = np.asarray(time_s, dtype=np.float64)
    step = np.asarray(ds_m, dtype=np.float64)
    cl = np.asarray(clean, dtype=bool)
    kk = np.asarray(k, dtype=np.float64)
    m = len(t)
    for name, arr in (("ds_m", step), ("clean", cl), ("k", kk)):
        if arr.shape != (m,):
            raise ValueError(f"{name} must have shape ({m},) like time_s, got {arr.shape}")
    spans = []
    for i, b in enumerate(bends):
        first, last = (b if isinstance(b, tuple) else (b.first, b.last))
        if not 0 <= int(first) <= int(last) < m:
            raise ValueError(f"bend {i + 1} spans records {first}..{last}, outside the "
                             f"{m} samples")
        spans.append((int(getattr(b, "number", i + 1)), int(first), int(last)))
    settings = {"flat_m": flat_m, "guard_m": guard_m, "min_flat": min_flat,
                "min_turn_deg": min_turn_deg, "min_kr": min_kr, "min_clean": min_clean,
                "edge_fraction": edge_fraction, "min_bends": min_bends,
                "clip_sigma": clip_sigma, "sigma_floor": sigma_floor,
                "window_bends": window_bends, "bridge": bridge,
                "max_bridge_s": max_bridge_s, "slow_ratio": slow_ratio}

    if bridge:
        steps, bridged = _bridge(t, step, cl, max_bridge_s, slow_ratio, 15)
    else:
        steps, bridged = step.copy(), np.zeros(m, bool)
    s = np.cumsum(np.abs(steps))
    s_before = s - np.abs(steps)

    imu = yaw_deg is not None and pitch_deg is not None
    if imu:
        u = heading_vectors(np.asarray(yaw_deg), np.asarray(pitch_deg))
        valid = np.all(np.isfinite(u), axis=1)
        if imu_valid is not None:
            valid &= np.asarray(imu_valid, dtype=bool)
        imu = bool(valid.any())

    rows: list[BendScale] = []
    nan = float("nan")
    # on distances that never decrease, the samples between two distances are one run
    # found by bisection (cost log M a bend, not M); otherwise a mask over every sample
    mono = bool(np.all(np.diff(s) >= 0)) and bool(np.all(np.diff(s_before) >= 0))

    def between(x: np.ndarray, lo: float, lo_in: bool, hi: float, hi_in: bool
                ) -> slice | np.ndarray:
        return _between(x, lo, lo_in, hi, hi_in, mono)

    def reject(number: int, a: int, b: int, why: str, **kw: float) -> None:
        vals = {"imu_turn_deg": nan, "curvature_1_m": nan, "odometer_arc_m": nan,
                "true_arc_m": nan, "scale": nan, "sigma": nan, "position_m": nan}
        vals.update(kw)
        rows.append(BendScale(number=number, first=a, last=b, weight=0.0, status=why,
                              **vals))

    for idx, (number, a, b) in enumerate(spans):
        if not imu:
            reject(number, a, b, "no IMU data")
            continue
        e1, e2 = float(s_before[a]), float(s[b])
        prev_end = float(s[spans[idx - 1][2]]) if idx else -math.inf
        next_start = float(s_before[spans[idx + 1][1]]) if idx + 1 < len(spans) else math.inf
        lo0 = max(e1 - guard_m - flat_m, prev_end + guard_m)
        lo1 = e1 - guard_m
        hi0 = e2 + guard_m
        hi1 = min(e2 + guard_m + flat_m, next_start - guard_m)
        w_before = between(s, lo0, False, lo1, True)
        w_after = between(s, hi0, True, hi1, False)
        before, after = valid[w_before], valid[w_after]
        if before.sum() < min_flat:
            reject(number, a, b, "no straight before the bend")
            continue
        if after.sum() < min_flat:
            reject(number, a, b, "no straight after the bend")
            continue
        h0 = u[w_before][before].sum(axis=0)
        h1 = u[w_after][after].sum(axis=0)
        h0 /= np.linalg.norm(h0)
        h1 /= np.linalg.norm(h1)
        cross = h1 - float(h1 @ h0) * h0
        turn0 = math.degrees(math.atan2(float(np.linalg.norm(cross)), float(h1 @ h0)))
        if turn0 < max(min_turn_deg, 1e-6):
            reject(number, a, b, "turn below min_turn_deg", imu_turn_deg=turn0)
            continue
        ax2 = cross / np.linalg.norm(cross)
        w_sel = between(s, lo0, False, hi1, False)
        sel = valid[w_sel]
        ss = s[w_sel][sel]
        u_sel = u[w_sel][sel]
        psi = np.arctan2(u_sel @ ax2, u_sel @ h0)
        span = max(guard_m, 0.25 * (e2 - e1))
        s1, s2, a0, a1, rms, edge = _hinge(ss, psi, e1, e2, span)
        theta = a1 - a0
        if edge or not (s2 > s1) or not theta > 0:
            reject(number, a, b, "fit at the edge of its search",
                   imu_turn_deg=math.degrees(theta) if math.isfinite(theta) else turn0)
            continue
        length = s2 - s1
        margin = edge_fraction * length
        w_in = between(s_before, s1 + margin, True, math.inf, True)
        w_end = between(s, -math.inf, True, s2 - margin, True)
        if mono:
            w_in = slice(w_in.start, max(w_in.start, min(w_in.stop, w_end.stop)))
        else:
            w_in = w_in & w_end
        k_in = kk[w_in]
        kin = k_in[cl[w_in] & np.isfinite(k_in)]
        if kin.size < min_clean:
            reject(number, a, b, "too few clean samples in the bend",
                   imu_turn_deg=math.degrees(theta), odometer_arc_m=length)
            continue
        kb = float(np.median(kin))
        if not kb * odometer_radius_m >= max(min_kr, 1e-12):
            reject(number, a, b, "curvature below min_kr", imu_turn_deg=math.degrees(theta),
                   curvature_1_m=kb, odometer_arc_m=length)
            continue
        n_ramp = int(np.count_nonzero((ss > s1) & (ss < s2)))
        n0 = int(np.count_nonzero(ss <= s1))
        n1 = int(np.count_nonzero(ss >= s2))
        mad = 1.4826 * float(np.median(np.abs(kin - kb)))
        sig_k = mad / math.sqrt(kin.size) / kb
        sig_l = math.sqrt(12.0) * rms / (theta * math.sqrt(max(n_ramp, 1)))
        sig_t = rms * math.sqrt(1.0 / max(n0, 1) + 1.0 / max(n1, 1)) / theta
        sigma = math.sqrt(sig_k ** 2 + sig_l ** 2 + sig_t ** 2 + sigma_floor ** 2)
        true_arc = theta / kb
        scale = length / true_arc
        rows.append(BendScale(
            number=number, first=a, last=b, position_m=0.5 * (s1 + s2),
            imu_turn_deg=math.degrees(theta), curvature_1_m=kb, odometer_arc_m=length,
            true_arc_m=true_arc, scale=scale, sigma=max(sigma, 1e-9), weight=0.0,
            status=USED))

    x = np.array([r.scale for r in rows if r.status == USED], dtype=np.float64)
    sg = np.array([r.sigma * r.scale for r in rows if r.status == USED], dtype=np.float64)
    pos = np.array([r.position_m for r in rows if r.status == USED], dtype=np.float64)
    flag = None
    if not len(spans):
        flag = "no bends"
    elif not imu:
        flag = "no IMU data"
    glob, unc, keep = (_combine(x, sg, clip_sigma) if len(x)
                       else (float("nan"), float("nan"), np.zeros(0, bool)))
    if flag is None and int(keep.sum()) < min_bends:
        flag = f"too few usable bends ({int(keep.sum())} of {min_bends})"
    used_rows = [i for i, r in enumerate(rows) if r.status == USED]
    for j, i in enumerate(used_rows):
        r = rows[i]
        if flag is None and keep[j]:
            rows[i] = _replace(r, weight=1.0 / (r.sigma * r.scale) ** 2)
        elif flag is None:
            rows[i] = _replace(r, status="outlier")
        else:
            rows[i] = _replace(r, status=f"not combined: {flag}")
    method = "none"
    scale_s = np.ones(m)
    if flag is not None:
        glob, unc = 1.0, float("nan")
    elif window_bends is None or int(keep.sum()) < window_bends:
        method = "global"
        scale_s[:] = glob
    else:
        method = "running"
        xk, sk, pk = x[keep], sg[keep], pos[keep]
        h = window_bends // 2
        local = np.empty(len(xk))
        for j in range(len(xk)):
            lo, hi = max(0, j - h), min(len(xk), j + h + 1)
            if hi - lo < window_bends:  # keep the window's width at the ends
                lo, hi = (0, window_bends) if lo == 0 else (len(xk) - window_bends, len(xk))
            local[j] = _combine(xk[lo:hi], sk[lo:hi], clip_sigma)[0]
        scale_s = np.interp(s - 0.5 * np.abs(steps), pk, local)
    corrected = steps / scale_s
    distance = np.cumsum(corrected)
    # positions on the corrected distance
    if m:
        for i, r in enumerate(rows):
            if math.isfinite(r.position_m):
                j = min(int(np.searchsorted(s, r.position_m)), m - 1)
                before_j = float(distance[j - 1]) if j else 0.0
                frac = ((r.position_m - float(s_before[j])) / abs(float(steps[j]))
                        if steps[j] else 0.0)
                rows[i] = _replace(r, position_m=before_j + frac * float(corrected[j]))
    return CreepScale(bends=tuple(rows), scale=scale_s, global_scale=float(glob),
                      uncertainty=float(unc), ds_m=corrected, distance_m=distance,
                      bridged=bridged, method=method, flag=flag, settings=settings)


def _replace(r: BendScale, **kw: Any) -> BendScale:
    from dataclasses import replace

    return replace(r, **kw)


def creep_scale(result: AnalysisResult, **settings: Any) -> CreepScale:
    """The creep scale of an analysis: the robust distance's steps
    (``result.robust.ds_m``) and curvature (``result.robust.k``) at its clean steps
    (:func:`clean_steps`), the records' IMU yaw and pitch (valid where ``IMU_STALE`` is
    clear), the bend list ``result.bends`` (``first``/``last``) and the header's
    odometer radius. ``settings`` are those of :func:`estimate_creep_scale`.

    Without a robust distance (fewer than 3 enabled odometers) the scale is 1, flagged
    ``"no robust distance"``, and the distance is CntS.

    Raises:
        ValueError: a bad setting.
    """
    rb = result.robust
    dist = result.distance
    rec = result.records
    if rb is None:
        est = estimate_creep_scale(dist.time_s, dist.ds_m, np.zeros(dist.n_samples, bool),
                                   np.full(dist.n_samples, np.nan), None, None, [],
                                   odometer_radius_m=result.header.odometer_radius_m,
                                   **{**settings, "bridge": False})
        return CreepScale(bends=(), scale=est.scale, global_scale=1.0,
                          uncertainty=float("nan"), ds_m=est.ds_m,
                          distance_m=est.distance_m, bridged=est.bridged, method="none",
                          flag="no robust distance", settings=est.settings)
    imu_valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    return estimate_creep_scale(
        dist.time_s, rb.ds_m, clean_steps(result), rb.k, rec["imu_yaw"], rec["imu_pitch"],
        result.bends, odometer_radius_m=result.header.odometer_radius_m,
        imu_valid=imu_valid, **settings)
