# Ref: paper sec. 2.1 and docs/paper-models.md (curvature model): odometer i at angle
# Ref:   theta_i on radius r travels d_i = s0 (1 - K r cos(theta_i - phi)) while the
# Ref:   centreline advances s0 along an arc of curvature K.
# Ref: paper sec. 2.3.1 (CntS = samples x Sd, triggered by the fastest odometer) and sec. 3
# Ref:   (slip and loss of contact at bends, flanges, valves and branches).
# Ref: docs/analysis.md ("Bend-corrected, slip-robust distance").
"""Centreline distance from every odometer at once, free of the bend bias, robust to slip.

Per sample, the displacement of odometer ``i`` is linear in three unknowns,
``d_i = c0 + c1 cos(theta_i) + c2 sin(theta_i)``, with ``c0 = s0`` the centreline step
and ``(c1, c2) = -s0 K r (cos phi, sin phi)``. With N >= 3 wheels the fit gives ``s0``
without the bias of CntS (the fastest, outer wheel triggers the samples in bends). A
slipping wheel rolls less than its path, never more, so only readings *below* the model
are suspect:

1. **Trimmed fit** (N > 3): least squares on the wheels still trusted; while some wheel
   reads below the model by more than the tolerance ``tau = tolerance_counts / cpm +
   tolerance_rel |s0|``, or the fit's ``K r`` exceeds ``max_kr`` (no pipe bend comes
   near, see :func:`odoscope.host.bends.plausible`), the wheel reading furthest below
   (in units of its tau) is dropped, down to three wheels.
2. **Reference curvature**: the centred running median, over ``window`` samples, of the
   fitted ``w = (c1, c2) / c0 = -K r (cos phi, sin phi)`` of the samples fitted within
   the limit on all wheels or on more than half of them (fewer wheels may fit a wrong
   curvature exactly: two rolling, the others partly lifted). Curvature changes slowly
   except at bend ends, where the median keeps the step. Beside it, the medians of the
   window ending and of the window starting at the sample (the two sides of a bend end).
3. **Carried model**: a sample fitted on three wheels (no redundancy left, always so at
   N = 3) or with wheels dropped, whose ``K r`` exceeds ``max_kr`` or whose ``w`` is
   further than ``kr_tolerance`` from the centred reference, is re-estimated with K and
   phi carried from a reference: each enabled wheel gives ``s0_i = d_i / (1 + w_ref .
   (cos theta_i, sin theta_i))``, which slip can only lower; the wheels within tau of
   the largest ``s0_i`` are kept and averaged, the others rejected. The centred
   reference is used unless, with N > 3, a side's makes more wheels agree, and at least
   three.

Per-sample confidence in [0, 1]: ``(kept wheels / enabled wheels) / (1 + (rms / tau)^2)``
for fitted samples (``rms`` the kept wheels' residual, for three wheels the deviation of
``w`` from the reference in units of ``kr_tolerance``), half of the kept fraction for
carried samples, a quarter without any reference nearby, 0 without travel.

Reverse travel is handled by sign (slip lowers the magnitude of every reading). Creep
common to all wheels is invisible to any odometer-only estimator: it shortens this
distance as much as the long counters.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from numbers import Real

import numpy as np

from .bends import running_median
from .distance import Distances, distances, truth_at
from .format import SessionHeader
from .truth import Truth

__all__ = [
    "RobustDistance",
    "RobustDistanceErrors",
    "RobustFit",
    "fit_samples",
    "robust_distance",
]

_TWO_PI = 2.0 * math.pi


@dataclass
class RobustFit:
    """Per-sample result of :func:`fit_samples` for M samples and N wheels.

    - ``s0`` (M,): centreline step (signed: negative in reverse), in the unit of the
      displacements.
    - ``kr`` (M,): ``K r`` (>= 0); ``phi`` (M,): direction of the centre of curvature in
      the tool frame, radians in [0, 2 pi) (NaN without travel).
    - ``confidence`` (M,) in [0, 1]; ``rejected`` (M, N) bool: wheels not used for s0.
    - ``carried`` (M,) bool: s0 from K and phi carried from the reference (step 3);
      ``limit_hit`` (M,) bool: some fit on the way exceeded ``max_kr``;
      ``no_reference`` (M,) bool: carried with no reference within the window (straight
      assumed).
    """

    s0: np.ndarray
    kr: np.ndarray
    phi: np.ndarray
    confidence: np.ndarray
    rejected: np.ndarray
    carried: np.ndarray
    limit_hit: np.ndarray
    no_reference: np.ndarray


def _number(name: str, value: object, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, not {value!r}")
    v = float(value)
    if v < 0 or (positive and v == 0):
        raise ValueError(f"{name} must be {'positive' if positive else 'non-negative'}, "
                         f"not {value!r}")
    return v


def _check(max_kr: object, tolerance_counts: object, tolerance_rel: object,
           kr_tolerance: object, window: object) -> tuple[float, float, float, float, int]:
    mk = _number("max_kr", max_kr)
    tc = _number("tolerance_counts", tolerance_counts, positive=False)
    tr = _number("tolerance_rel", tolerance_rel, positive=False)
    if tc == 0 and tr == 0:
        raise ValueError("tolerance_counts and tolerance_rel must not both be zero")
    kt = _number("kr_tolerance", kr_tolerance)
    if isinstance(window, bool) or not isinstance(window, int) or window < 1 \
            or window % 2 == 0:
        raise ValueError(f"window must be an odd positive integer, not {window!r}")
    return mk, tc, tr, kt, window


def _solve(g: np.ndarray, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, least squares of ``x`` (M, N) on the design ``g`` (N, 3) with 0/1 weights
    ``w`` (M, N). Returns (coefficients (M, 3), ok (M,)): rows whose kept wheels do not
    span three directions get ok False (coefficients 0)."""
    a = np.einsum("mi,ij,ik->mjk", w, g, g)
    b = np.einsum("mi,ij,mi->mj", w, g, x)
    det = np.linalg.det(a)
    ok = np.abs(det) > 1e-9 * np.maximum(w.sum(axis=1), 1.0) ** 3
    c = np.zeros((len(x), 3))
    if ok.any():
        c[ok] = np.linalg.solve(a[ok], b[ok][..., None])[..., 0]
    return c, ok


#: Rows of one block of :func:`fit_samples` (its temporaries are a few dozen arrays of
#: this many rows by N wheels); blocks overlap by twice the half window.
BLOCK = 1 << 15


def _dot_rows(c: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``c @ gt`` for a block of rows, row by row the same bits whatever the number of
    rows (a single row would go through the matrix-vector kernel, whose rounding can
    differ from the matrix-matrix one: it is computed as two)."""
    if len(c) == 1:
        return (np.concatenate([c, c]) @ gt)[:1]
    return c @ gt


def fit_samples(
    displacements: np.ndarray,
    angles_rad: np.ndarray,
    counts_per_m: np.ndarray | float,
    *,
    max_kr: float = 0.6,
    tolerance_counts: float = 3.0,
    tolerance_rel: float = 0.01,
    kr_tolerance: float = 0.05,
    window: int = 15,
    block: int = BLOCK,
) -> RobustFit:
    """The robust fit of the module docstring on raw per-sample displacements.

    Args:
        displacements: (M, N), N >= 3, metres each wheel rolled in each sample (rows in
            sample order: the reference curvature is a running median along them).
        angles_rad: (N,) wheel angles in the tool frame, at least three distinct.
        counts_per_m: (N,) or scalar, the wheels' calibration (quantisation tolerance).
        max_kr: largest physical ``K r``; tolerance_counts, tolerance_rel: tau;
        kr_tolerance: largest deviation of a three-wheel ``w`` from the reference;
        window: odd number of samples of the reference's running median.
        block: rows fitted at a time (memory: a few dozen (block, N) arrays); the result
            does not depend on it (blocks overlap by ``2 (window // 2)`` rows, all the
            running medians see).

    Raises:
        ValueError: on a bad shape, fewer than three distinct angles, or a bad setting.
    """
    settings = _check(max_kr, tolerance_counts, tolerance_rel, kr_tolerance, window)
    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise ValueError(f"block must be a positive integer, not {block!r}")
    d = np.asarray(displacements, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] < 3:
        raise ValueError(f"displacements must have shape (M, N) with N >= 3, got shape "
                         f"{d.shape}")
    g, cpm = _geometry(angles_rad, counts_per_m, d.shape[1])
    if not np.all(np.isfinite(d)):
        raise ValueError("displacements must be finite")
    return _fit_blocks(lambda a, b: d[a:b], d.shape[0], g, cpm, settings, block)


def _geometry(angles_rad: np.ndarray, counts_per_m: np.ndarray | float, n: int
              ) -> tuple[np.ndarray, np.ndarray]:
    theta = np.asarray(angles_rad, dtype=np.float64)
    if theta.shape != (n,) or not np.all(np.isfinite(theta)):
        raise ValueError(f"angles_rad must hold {n} finite angles, got shape {theta.shape}")
    g = np.stack([np.ones(n), np.cos(theta), np.sin(theta)], axis=1)
    if np.linalg.matrix_rank(g) < 3:
        raise ValueError("angles_rad must hold at least 3 distinct directions")
    cpm = np.broadcast_to(np.asarray(counts_per_m, dtype=np.float64), (n,))
    if not np.all(np.isfinite(cpm) & (cpm > 0)):
        raise ValueError("counts_per_m must be positive and finite")
    return g, cpm


def _fit_blocks(rows: Callable[[int, int], np.ndarray], m: int, g: np.ndarray,
                cpm: np.ndarray, settings: tuple[float, float, float, float, int],
                block: int) -> RobustFit:
    """:func:`fit_samples` over ``m`` rows fetched ``rows(a, b)`` block by block."""
    n = g.shape[0]
    out = RobustFit(s0=np.empty(m), kr=np.empty(m), phi=np.empty(m),
                    confidence=np.empty(m), rejected=np.empty((m, n), bool),
                    carried=np.empty(m, bool), limit_hit=np.empty(m, bool),
                    no_reference=np.empty(m, bool))
    over_lap = 2 * (settings[4] // 2)
    for a in range(0, m, block):
        b = min(a + block, m)
        lo, hi = max(a - over_lap, 0), min(b + over_lap, m)
        part = _fit(rows(lo, hi), g, cpm, *settings)
        inner = slice(a - lo, b - lo)
        for name in ("s0", "kr", "phi", "confidence", "rejected", "carried", "limit_hit",
                     "no_reference"):
            getattr(out, name)[a:b] = getattr(part, name)[inner]
    return out


def _fit(d: np.ndarray, g: np.ndarray, cpm: np.ndarray, mk: float, tc: float, tr: float,
         kt: float, win: int) -> RobustFit:
    """The fit of consecutive rows ``d`` (the running medians see only these rows)."""
    m, n = d.shape
    gt = g.T
    total = d.sum(axis=1)
    sign = np.where(total < 0, -1.0, 1.0)
    x = d * sign[:, None]
    moved = np.any(d != 0.0, axis=1)
    q = tc / cpm  # (N,) quantisation part of tau

    # ---- 1. trimmed fit: a row's fit changes only when it drops a wheel, so only the
    # rows that dropped one are fitted again
    active = np.ones((m, n), dtype=np.float64)
    limit = np.zeros(m, bool)
    c, ok = _solve(g, x, active)
    todo = np.arange(m)
    for _ in range(n - 2):
        ct = c[todo]
        resid = x[todo] - _dot_rows(ct, gt)
        tau = q[None, :] + tr * np.abs(ct[:, :1])
        kr = np.hypot(ct[:, 1], ct[:, 2]) / np.where(ct[:, 0] > 0, ct[:, 0], np.inf)
        over = (ct[:, 0] <= 0) | (kr > mk)
        limit[todo] |= over & moved[todo]
        score = np.where(active[todo] > 0, resid / tau, np.inf)
        low = score.min(axis=1) < -1.0
        drop = moved[todo] & ok[todo] & (active[todo].sum(axis=1) > 3) & (low | over)
        if not drop.any():
            break
        todo = todo[drop]
        active[todo, np.argmin(score[drop], axis=1)] = 0.0
        c[todo], ok[todo] = _solve(g, x[todo], active[todo])
    resid = x - _dot_rows(c, gt)
    tau = q[None, :] + tr * np.abs(c[:, :1])
    with np.errstate(divide="ignore", invalid="ignore"):
        w = c[:, 1:] / c[:, :1]
    kr = np.hypot(w[:, 0], w[:, 1])
    over = ~ok | (c[:, 0] <= 0) | ~(kr <= mk)
    limit |= over & moved
    n_active = active.sum(axis=1)

    # ---- 2. reference curvature from the samples fitted within the limit
    # a sample that lost most of its wheels may fit a wrong curvature exactly
    clean = moved & ~over & ((n_active > n / 2) | (n_active == n))
    med = np.column_stack([running_median(np.where(clean, w[:, j], np.nan), win)
                           for j in (0, 1)])
    # the centred median and its two halves' (the window ending and the window starting
    # at the sample): near a bend end the side of the sample carries the curvature
    h = win // 2
    pad = np.full((h, 2), np.nan)
    refs = [med, np.vstack([pad, med[: m - h]])[:m], np.vstack([med[h:], pad])[-m:]]
    known = np.stack([np.isfinite(r[:, 0]) for r in refs])  # (3, M)
    no_ref = ~known.any(axis=0)

    # ---- 3. carried model for fits off the limit or off the centred reference
    ref0 = np.where(known[0][:, None], med, 0.0)  # straight assumed without any
    dev = np.hypot(w[:, 0] - ref0[:, 0], w[:, 1] - ref0[:, 1])
    checked = (n_active <= 3) | (n_active < n)  # no redundancy left, or wheels dropped
    carried = moved & checked & (over | ~(dev <= kt))
    s0 = np.where(moved, c[:, 0], 0.0)
    rejected = (active == 0) & moved[:, None]
    confidence = np.zeros(m)
    rms = np.sqrt(np.sum(active * (resid / tau) ** 2, axis=1) / np.maximum(n_active, 1))
    fitted = moved & ~carried
    spread = np.where(n_active > 3, rms, dev / kt)
    confidence[fitted] = (n_active[fitted] / n) / (1.0 + spread[fitted] ** 2)
    if carried.any():
        rows = np.flatnonzero(carried)
        best_n = np.full(len(rows), -1)
        for r, k in zip(refs, known, strict=True):
            wr = np.where(k[rows, None] | no_ref[rows, None], np.nan_to_num(r[rows]), 0.0)
            p = 1.0 + _dot_rows(wr, g[:, 1:].T)  # (R, N) predicted ratio of each wheel
            est = x[rows] / p
            top = est.max(axis=1)
            keep = est >= top[:, None] - (q[None, :] + tr * np.abs(top)[:, None]) / p
            count = np.where(k[rows] | no_ref[rows], keep.sum(axis=1), -1)
            # a side replaces the centred reference only when it makes more wheels agree,
            # at least three of more than three (two wheels can agree under a wrong
            # curvature by chance; three of three agree with the sample's own fit)
            better = (count > best_n) & ((best_n < 0) | ((count >= 3) & (n > 3)))
            sel = rows[better]
            best_n[better] = count[better]
            s0[sel] = np.sum(est * keep, axis=1)[better] / count[better]
            rejected[sel] = ~keep[better]
            w[sel] = wr[better]
        confidence[rows] = np.where(no_ref[rows], 0.25, 0.5) * best_n / n
    kr = np.hypot(w[:, 0], w[:, 1])
    phi = np.mod(np.arctan2(-w[:, 1], -w[:, 0]), _TWO_PI)
    phi[kr == 0.0] = 0.0
    kr[~moved] = np.nan
    phi[~moved] = np.nan
    return RobustFit(s0=s0 * sign, kr=kr, phi=phi, confidence=np.clip(confidence, 0, 1),
                     rejected=rejected, carried=carried, limit_hit=limit,
                     no_reference=carried & no_ref)


@dataclass
class RobustDistanceErrors:
    """The robust distance against the truth (signed, measured minus true), with CntS's
    beside it.

    - ``truth_total_m``: true centreline distance of the whole run; ``error_pct`` and
      ``cnts_error_pct``: ``100 (total - truth_total) / truth_total``.
    - ``truth_last_m``: truth at the last sample's time; ``error_last_pct`` and
      ``cnts_error_last_pct`` against it.
    - ``error_m``, ``cnts_error_m`` (M,): error at every sample, metres.
    """

    truth_total_m: float
    error_pct: float
    cnts_error_pct: float
    truth_last_m: float
    error_last_pct: float
    cnts_error_last_pct: float
    error_m: np.ndarray
    cnts_error_m: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready summary (per-sample arrays reduced to their worst value)."""
        def worst(e: np.ndarray) -> float | None:
            return float(e[np.argmax(np.abs(e))]) if e.size else None

        return {
            "truth_total_m": self.truth_total_m,
            "error_pct": self.error_pct,
            "cnts_error_pct": self.cnts_error_pct,
            "truth_at_last_sample_m": self.truth_last_m,
            "error_at_last_sample_pct": self.error_last_pct,
            "cnts_error_at_last_sample_pct": self.cnts_error_last_pct,
            "worst_error_m": worst(self.error_m),
            "cnts_worst_error_m": worst(self.cnts_error_m),
        }


@dataclass
class RobustDistance:
    """Robust distance of M records and N odometers (records in ``sample_index`` order).

    - ``ds_m`` (M,): centreline step of each sample (metres, negative in reverse);
      ``distance_m`` (M,): its cumulative sum from arm (computed on access).
    - ``k`` (M,): curvature 1/m; ``phi`` (M,): tool-frame direction of the centre of
      curvature, radians in [0, 2 pi) (NaN where no wheel moved).
    - ``confidence`` (M,) in [0, 1]; ``rejected`` (M, N) bool (disabled odometers are never
      used and never marked); ``carried``, ``limit_hit`` (M,) bool, see :class:`RobustFit`;
      ``bridged`` (M,) bool: step taken from the speed (``bridge_speed_ratio``).
    - ``used`` (N,) bool: the enabled odometers; ``dist``: the
      :class:`~odoscope.host.distance.Distances` the fit was made from (CntS, times).
    """

    ds_m: np.ndarray
    k: np.ndarray
    phi: np.ndarray
    confidence: np.ndarray
    rejected: np.ndarray
    carried: np.ndarray
    limit_hit: np.ndarray
    bridged: np.ndarray
    used: np.ndarray
    dist: Distances

    def __post_init__(self) -> None:
        self._total = float(np.cumsum(self.ds_m)[-1]) if len(self.ds_m) else 0.0

    @property
    def n_samples(self) -> int:
        return len(self.ds_m)

    @property
    def distance_m(self) -> np.ndarray:
        return np.cumsum(self.ds_m)

    @property
    def total_m(self) -> float:
        """Distance at the last sample (0 without samples)."""
        return self._total

    @property
    def rejected_counts(self) -> np.ndarray:
        """Samples in which each odometer was rejected, (N,) int."""
        return self.rejected.sum(axis=0).astype(np.int64)

    def errors(self, truth: Truth) -> RobustDistanceErrors:
        """Errors against ``truth`` (its distance interpolated at each sample's time, as
        :func:`odoscope.host.distance.distances` does). Raises ValueError on an empty
        truth."""
        if not len(truth.time_s):
            raise ValueError("the truth has no steps")
        true = truth_at(truth, self.dist.time_s, truth.distance_m) - float(truth.distance_m[0])
        total = truth.total_distance_m
        last = float(true[-1]) if self.n_samples else 0.0
        cnts = self.dist.cnts_total_m

        def pct(v: float, ref: float) -> float:
            return 100.0 * (v - ref) / ref if ref else float("nan")

        return RobustDistanceErrors(
            truth_total_m=total, error_pct=pct(self.total_m, total),
            cnts_error_pct=pct(cnts, total), truth_last_m=last,
            error_last_pct=pct(self.total_m, last), cnts_error_last_pct=pct(cnts, last),
            error_m=self.distance_m - true, cnts_error_m=self.dist.cnts_m - true)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "samples": self.n_samples,
            "distance_m": self.total_m,
            "cnts_m": self.dist.cnts_total_m,
            "used_odometers": [int(i) for i in np.flatnonzero(self.used)],
            "rejected_samples": [int(v) for v in self.rejected_counts],
            "carried_samples": int(self.carried.sum()),
            "limit_hits": int(self.limit_hit.sum()),
            "bridged_samples": int(self.bridged.sum()),
            "mean_confidence": (float(self.confidence.mean()) if self.n_samples else None),
        }


def robust_distance(
    header: SessionHeader,
    records: np.ndarray,
    *,
    max_kr: float = 0.6,
    tolerance_counts: float = 3.0,
    tolerance_rel: float = 0.01,
    kr_tolerance: float = 0.05,
    window: int = 15,
    bridge_speed_ratio: float | None = None,
    max_bridge_m: float = 0.1,
    dist: Distances | None = None,
) -> RobustDistance:
    """The bend-corrected, slip-robust distance of ``records`` (sorted by
    ``sample_index`` without repeats, see :func:`odoscope.host.distance.unique_records`),
    from the enabled odometers' displacements (:func:`odoscope.host.distance.distances`),
    the header's angles, radius and calibration. Settings as :func:`fit_samples`.
    ``dist``: ``distances(header, records)`` when the caller has it already (the
    analysis does), so it is not computed twice.

    ``bridge_speed_ratio`` (None: off) bridges samples where every wheel slipped (a
    gate valve's slot: the tool moves, no wheel rolls), which no odometer can see: a
    sample whose speed ``|ds| / dt`` is below ``bridge_speed_ratio`` times the running
    median speed of its ``window`` and times the speed of both its neighbours (so never
    the first or the last sample) gets ``ds = median speed x dt`` when that adds at most
    ``max_bridge_m``; such samples are marked in :attr:`RobustDistance.bridged`. A real
    slow-down of the tool within one sample looks the same, hence off by default.

    Raises:
        ValueError: fewer than three enabled odometers, or a bad setting.
    """
    _check(max_kr, tolerance_counts, tolerance_rel, kr_tolerance, window)
    if bridge_speed_ratio is not None:
        ratio = _number("bridge_speed_ratio", bridge_speed_ratio)
        if ratio >= 1:
            raise ValueError(f"bridge_speed_ratio must be below 1, not {bridge_speed_ratio!r}")
    limit_m = _number("max_bridge_m", max_bridge_m)
    if dist is None:
        dist = distances(header, records)
    used = dist.enabled.copy()
    if used.sum() < 3:
        raise ValueError(f"the robust distance needs at least 3 enabled odometers, got "
                         f"{int(used.sum())}")
    m, n = dist.n_samples, dist.n_odometers
    angles = np.radians(np.asarray(header.angle_deg, dtype=np.float64)[used])
    settings = _check(max_kr, tolerance_counts, tolerance_rel, kr_tolerance, window)
    g, cpm = _geometry(angles, dist.counts_per_m[used], int(used.sum()))
    # the displacements block by block: never the whole (M, N) array
    fit = _fit_blocks(lambda a, b: dist.displacement(slice(a, b), used), m, g, cpm,
                      settings, BLOCK)
    rejected = np.zeros((m, n), bool)
    rejected[:, used] = fit.rejected
    ds = fit.s0  # the fit is this function's own: no copies
    confidence = fit.confidence
    bridged = np.zeros(m, bool)
    if bridge_speed_ratio is not None and m > 1:
        dt = np.diff(dist.time_s, prepend=0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            speed = np.where(dt > 0, np.abs(ds) / dt, np.nan)
        speed[0] = np.nan  # from arm: the tool starts from rest
        v_ref = running_median(speed, window)
        prev = np.concatenate([[np.nan], speed[:-1]])
        nxt = np.concatenate([speed[1:], [np.nan]])
        extra = v_ref * dt - np.abs(ds)
        with np.errstate(invalid="ignore"):
            slow = (speed < ratio * v_ref) & (speed < ratio * prev) & (speed < ratio * nxt)
        bridged = slow & (extra <= limit_m)
        ds[bridged] = np.where(ds[bridged] < 0, -1.0, 1.0) * v_ref[bridged] * dt[bridged]
        confidence[bridged] *= 0.25
    return RobustDistance(
        ds_m=ds, k=fit.kr / header.odometer_radius_m,
        phi=fit.phi, confidence=confidence, rejected=rejected, carried=fit.carried,
        limit_hit=fit.limit_hit, bridged=bridged, used=used, dist=dist)


def _main(argv: list[str] | None = None) -> None:  # pragma: no cover - docs/analysis.md
    """Errors of the robust distance next to CntS and the best CntL on simulated runs
    (the tables of docs/analysis.md)."""
    import argparse

    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run
    from odoscope.sim.slip import PAPER, SlipModel

    ap = argparse.ArgumentParser(description=_main.__doc__)
    ap.add_argument("--circuit", default="paper-test-circuit",
                    help="built-in pipeline, JSON path or random:SEED")
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--seeds", default="1,2,3,4,5", help="comma-separated seeds")
    ap.add_argument("--slip", default="paper,none,creep",
                    help="comma-separated: paper, none, creep (the paper preset's creep "
                         "alone)")
    ap.add_argument("--odometers", default="3,4,8", help="comma-separated N")
    ap.add_argument("--bridge", type=float, default=0.5,
                    help="bridge_speed_ratio of the second column")
    ap.add_argument("--window", type=int, default=15, help="window of the reference")
    a = ap.parse_args(argv)
    creep = SlipModel(name="creep", creep=PAPER.creep, creep_spread=PAPER.creep_spread,
                      creep_wavelength_m=PAPER.creep_wavelength_m)
    print("| slip | N | robust % | robust, bridged % | CntS % | best CntL % |")
    print("| --- | --- | --- | --- | --- | --- |")
    for slip in a.slip.split(","):
        for n in (int(x) for x in a.odometers.split(",")):
            rows = []
            for seed in (int(x) for x in a.seeds.split(",")):
                run = simulate_run(a.circuit, laps=a.laps, seed=seed,
                                   slip=creep if slip == "creep" else slip, n_odometers=n)
                rec = golden.run(run.header, run.counts, run.imu)
                plain = robust_distance(run.header, rec, window=a.window)
                bridged = robust_distance(run.header, rec, window=a.window,
                                          bridge_speed_ratio=a.bridge)
                e, eb = plain.errors(run.truth), bridged.errors(run.truth)
                best = float(plain.dist.cntl_total_m[plain.used].max())
                rows.append((e.error_pct, eb.error_pct, e.cnts_error_pct,
                             100.0 * (best - e.truth_total_m) / e.truth_total_m))
            r = np.array(rows)
            cells = [f"{c.mean():+.3f} ({c.min():+.3f} .. {c.max():+.3f})" for c in r.T]
            print(f"| {slip} | {n} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":  # pragma: no cover
    _main()
