"""Bend detection on the curvature trace, and matching of detected bends to known elbows.

The per-sample curvature of a three-odometer tool is dominated, where it is wrong, by
slip: one wheel losing contact for a few samples gives spikes up to 2/r (14.65 1/m at
r = 0.1365 m) on straights, at flanges, branches and inside bends. A bend, in
contrast, is a run of consecutive samples of moderate, steady curvature (2.62 1/m over
~0.3 m for the test circuit's 45 deg, R 0.381 m elbows). The detector therefore works
on a running median of K, which ignores any burst shorter than half its window:

1. samples whose K is physically impossible for a pipe bend, ``K r > max_kr`` (r the
   odometer radius; a 1D bend has K r ~ 0.5, the 1.5D elbows 0.36, while a stopped
   wheel gives K r = 1 and two stopped wheels K r = 2 with three odometers), are slip
   for certain and set aside (NaN); ``k_med`` = running median of the remaining K
   over ``median_window`` samples (centred), NaNs ignored;
2. samples with ``k_med > threshold`` are bend candidates; runs of candidates closer
   than ``merge_gap_m`` are merged; runs shorter than ``min_length_m`` are dropped;
3. with IMU attitude, a run is kept only if the tool's heading (from yaw and pitch)
   turned by at least ``min_turn_deg`` between just before and just after it: the
   odometers alone cannot tell a bend from a sustained partial slip of one wheel over
   several centimetres (flanges, valves, branches), the IMU can;
4. each remaining run is one bend, described by :class:`Bend`.

Mean curvature and angle come from ``k_med`` (not from the raw K, whose spikes would
bias them). CntS overstates the centreline length inside a bend: the sample is
triggered by the fastest odometer, the one on the outer side, which travels
``1 + K r c`` times the centreline (``c = max_i -cos(theta_i - phi)``, from
``d_i = s0 (1 - K r cos(theta_i - phi))``). Given the odometer geometry, the
centreline arc length is recovered per sample as ``ds / (1 + k_med r c)``, with ``phi``
the bend's robust tool-frame direction; the angle is ``sum(k_med ds_centre)`` and the
mean curvature ``angle / arc_length``. Directions are circular means over the bend's
samples whose raw K is within ``spike_factor`` of ``k_med`` (the slip spikes, whose
direction points away from the slipping wheel, are left out).
"""

# Ref: paper sec. 3, Figs. 24-25 (every elbow is a cluster of high curvature ~0.3 m long;
#      slip peaks of 14.65 1/m; branches ~5 1/m; flanges), and sec. 3.1 (peaks from
#      mechanical slip, not from the model).
# Ref: paper eqs. 16-17 and Table 4 (elbows of 45 deg, R = 0.381 m, K = 2.6246 1/m).

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from .truth import Feature

__all__ = [
    "Bend",
    "BendMatch",
    "BendParams",
    "circular_mean_deg",
    "detect_bends",
    "detector_median",
    "heading_vectors",
    "match_bends",
    "plausible",
    "running_median",
]

_CHUNK = 1 << 20


@dataclass(frozen=True)
class BendParams:
    """Bend detector settings (defaults chosen for Sd = 10 mm and 1.5D elbows).

    - ``median_window`` (15 samples, 0.15 m at Sd 10 mm): bursts of up to 7 spiky
      samples vanish; must be odd and >= 1.
    - ``threshold`` (1.0 1/m): on ``k_med``; between the straights' noise (~0.05) and
      the elbows' 2.62.
    - ``min_length_m`` (0.10 m, CntS): shorter runs are dropped.
    - ``merge_gap_m`` (0.10 m, CntS): runs separated by less are one bend.
    - ``spike_factor`` (2.0): samples with raw K outside ``[k_med / f, f k_med]`` are
      left out of the direction estimates.
    - ``max_kr`` (0.6): samples with ``K r`` above it are slip, not curvature (None:
      keep every sample; needs the odometer radius).
    - ``min_turn_deg`` (10 deg): smallest heading change the IMU must confirm (0: no
      IMU check). The heading before and after a run is the mean heading unit vector
      of ``turn_samples`` samples, ``turn_margin`` samples outside it (default
      ``median_window``: the running median can move an edge by half a window).
      Runs without valid IMU data at both ends are kept unchecked.
    """

    median_window: int = 15
    threshold: float = 1.0
    min_length_m: float = 0.10
    merge_gap_m: float = 0.10
    spike_factor: float = 2.0
    min_turn_deg: float = 10.0
    turn_margin: int | None = None
    turn_samples: int = 5
    max_kr: float | None = 0.6

    def __post_init__(self) -> None:
        if self.median_window < 1 or self.median_window % 2 == 0:
            raise ValueError(f"median_window must be odd and positive, not "
                             f"{self.median_window}")
        if not self.threshold > 0:
            raise ValueError(f"threshold must be positive, not {self.threshold}")
        if self.min_length_m < 0 or self.merge_gap_m < 0:
            raise ValueError("min_length_m and merge_gap_m must not be negative")
        if not self.spike_factor >= 1:
            raise ValueError(f"spike_factor must be at least 1, not {self.spike_factor}")
        if not 0 <= self.min_turn_deg < 180:
            raise ValueError(f"min_turn_deg must be in [0, 180), not {self.min_turn_deg}")
        if self.turn_margin is not None and self.turn_margin < 0:
            raise ValueError(f"turn_margin must not be negative, not {self.turn_margin}")
        if self.max_kr is not None and not self.max_kr > 0:
            raise ValueError(f"max_kr must be positive or None, not {self.max_kr}")
        if self.turn_samples < 1:
            raise ValueError(f"turn_samples must be at least 1, not {self.turn_samples}")

    @property
    def margin(self) -> int:
        """``turn_margin``, or ``median_window`` when it is None."""
        return self.median_window if self.turn_margin is None else self.turn_margin


@dataclass
class Bend:
    """One detected bend (an ILI bend-list row).

    Positions are CntS metres: ``start_m`` is the CntS before the bend's first sample
    interval, ``end_m`` the CntS of its last sample, ``length_m = end_m - start_m``.
    ``arc_length_m`` is the centreline length estimate (see the module doc), on which
    ``angle_deg = mean_curvature x arc_length_m`` (in degrees) and ``radius_m =
    1 / mean_curvature`` rest. ``direction_deg`` is the absolute direction of the
    centre of curvature (tool-frame phi plus IMU roll, [0, 360), NaN without IMU data);
    ``tool_direction_deg`` the tool-frame phi. ``peak_curvature`` is the largest raw K.
    ``first``/``last`` are record indices (inclusive), ``first_sample``/``last_sample``
    their ``sample_index``. ``imu_turn_deg``: the tool's heading change across the
    bend from the IMU (NaN without IMU data); ``true_start_m``/``true_end_m``: the
    truth's centreline distance at the same points, when known.

    The fused detector (:mod:`odoscope.host.fused_bends`) gives the positions on the
    distance its caller passes (``odoscope analyze``: the bend-corrected distance, not
    CntS), with its own conventions for each field (see there), and also fills
    ``odometer_angle_deg`` (the odometers' angle, ``angle_deg`` being the IMU's there),
    ``imu_direction_deg`` / ``odometer_direction_deg`` (the two direction estimates,
    gravity referenced), ``source`` (``"imu+odometers"`` or ``"odometers"``) and
    ``confidence`` in [0, 1]; this module's detector leaves them NaN / "odometers".
    """

    number: int
    lap: int
    start_m: float
    end_m: float
    length_m: float
    arc_length_m: float
    mean_curvature: float
    angle_deg: float
    radius_m: float
    direction_deg: float
    tool_direction_deg: float
    peak_curvature: float
    first: int
    last: int
    first_sample: int
    last_sample: int
    imu_turn_deg: float = float("nan")
    true_start_m: float | None = None
    true_end_m: float | None = None
    odometer_angle_deg: float = float("nan")
    imu_direction_deg: float = float("nan")
    odometer_direction_deg: float = float("nan")
    source: str = "odometers"
    confidence: float = float("nan")

    @property
    def centre_m(self) -> float:
        return 0.5 * (self.start_m + self.end_m)

    @property
    def true_centre_m(self) -> float | None:
        if self.true_start_m is None or self.true_end_m is None:
            return None
        return 0.5 * (self.true_start_m + self.true_end_m)

    def to_dict(self) -> dict:
        return asdict(self)


def running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Centred running median of ``x`` over ``window`` (odd) samples; near the ends the
    window shrinks to the samples that exist. NaNs are ignored (a window of only NaNs
    gives NaN). Memory is bounded: the input is processed in chunks.

    The value is the one :func:`numpy.median` (:func:`numpy.nanmedian` for a window
    holding a NaN) gives for the window, except that a median of zeros may carry either
    sign (``-0.0 == 0.0``). Windows of up to :data:`_NETWORK_MAX` samples without a NaN
    take a selection network of element-wise minima and maxima (the median is one of
    the window's values, picked exactly), the others numpy's median."""
    x = np.asarray(x, dtype=np.float64)
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be odd and positive, not {window}")
    if window == 1 or len(x) == 0:
        return x.copy()
    h = window // 2
    padded = np.concatenate([np.full(h, np.nan), x, np.full(h, np.nan)])
    out = np.empty_like(x)
    # NaNs in each window, from a running count (no (M, window) mask)
    nans = np.concatenate([[0], np.cumsum(np.isnan(padded), dtype=np.int64)])
    nans = nans[window:] - nans[:-window]
    network = window <= _NETWORK_MAX
    chunk = _NETWORK_CHUNK if network else _CHUNK
    for a in range(0, len(x), chunk):
        b = min(a + chunk, len(x))
        has_nan = nans[a:b] > 0
        if network:
            out[a:b] = _network_median(padded, a, b, window)
        else:
            view = np.lib.stride_tricks.sliding_window_view(padded[a : b + 2 * h], window)
            out[a:b] = np.median(view, axis=1)  # NaN where a window holds a NaN
        if has_nan.any():
            rows = np.flatnonzero(has_nan) + a
            view = np.lib.stride_tricks.sliding_window_view(padded, window)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                out[rows] = np.nanmedian(view[rows], axis=1)
    return out


#: Largest window the running median takes through a selection network (84 minima and
#: maxima of whole chunks for 15 samples; a window of 51 would need 620).
_NETWORK_MAX = 31
#: Rows of a chunk of the network median (its wires stay in the processor's cache).
_NETWORK_CHUNK = 1 << 14


@functools.cache
def _median_network(n: int) -> tuple[tuple[int, int, bool, bool], ...]:
    """Comparators ``(i, j, low, high)`` (i < j) of Batcher's odd-even merge sorting
    network on ``n`` wires (built for the next power of two; comparators reaching a wire
    ``>= n``, which would hold +inf, dropped), keeping only those wire ``n // 2`` depends
    on; ``low`` / ``high``: the minimum (to wire i) / the maximum (to wire j) is used."""
    p = 1
    while p < n:
        p *= 2
    comps = []
    t = 1
    while t < p:
        k = t
        while k >= 1:
            for j in range(k % t, p - k, 2 * k):
                for i in range(min(k, p - j - k)):
                    if (i + j) // (2 * t) == (i + j + k) // (2 * t):
                        comps.append((i + j, i + j + k))
            k //= 2
        t *= 2
    need = {n // 2}
    kept = []
    for i, j in reversed([c for c in comps if c[1] < n]):
        low, high = i in need, j in need
        if low or high:
            kept.append((i, j, low, high))
            need |= {i, j}
    return tuple(reversed(kept))


def _network_median(padded: np.ndarray, a: int, b: int, window: int) -> np.ndarray:
    """Median of the windows ``padded[r : r + window]`` for r in ``a:b`` by
    :func:`_median_network` (meaningless where a window holds a NaN)."""
    wires: list[np.ndarray] = [padded[a + i : b + i] for i in range(window)]
    for i, j, low, high in _median_network(window):
        u, v = wires[i], wires[j]
        if low:
            wires[i] = np.minimum(u, v)
        if high:
            wires[j] = np.maximum(u, v)
    return wires[window // 2]


def plausible(k: np.ndarray, odometer_radius_m: float | None, max_kr: float | None
              ) -> np.ndarray:
    """``k`` with the samples whose ``K r`` exceeds ``max_kr`` set to NaN (unchanged
    when either is None)."""
    k = np.asarray(k, dtype=np.float64)
    if max_kr is None or odometer_radius_m is None:
        return k
    with np.errstate(invalid="ignore"):
        return np.where(k * odometer_radius_m > max_kr, np.nan, k)


def detector_median(k: np.ndarray, odometer_radius_m: float | None,
                    params: BendParams | None = None) -> np.ndarray:
    """The detector's input: the running median of the plausible K (step 1 of the
    module doc)."""
    p = params or BendParams()
    return running_median(plausible(k, odometer_radius_m, p.max_kr), p.median_window)


def circular_mean_deg(angles_deg: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Circular mean of angles in degrees, in [0, 360); NaN if there is no finite angle
    (or the resultant vanishes)."""
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    w = np.ones_like(a) if weights is None else np.asarray(weights, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(w)
    if not ok.any():
        return float("nan")
    c = float(np.sum(w[ok] * np.cos(a[ok])))
    s = float(np.sum(w[ok] * np.sin(a[ok])))
    if np.hypot(c, s) < 1e-12 * max(float(np.sum(np.abs(w[ok]))), 1e-300):
        return float("nan")
    mean = float(np.degrees(np.arctan2(s, c)) % 360.0)
    return 0.0 if mean >= 360.0 else mean


def heading_vectors(yaw_deg: np.ndarray, pitch_deg: np.ndarray) -> np.ndarray:
    """Unit tool axis (M, 3) in the ENU frame from MTi-30 yaw and pitch (degrees; ZYX
    Euler, pitch positive nose down, so the axis' z is ``-sin(pitch)``); other shapes of
    equal yaw and pitch give the axis along a last dimension of 3."""
    y = np.radians(np.asarray(yaw_deg, np.float64))
    p = np.radians(np.asarray(pitch_deg, np.float64))
    if y.ndim != 1 or p.shape != y.shape:
        return np.stack([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), -np.sin(p)], axis=-1)
    # the same values, each column written in place (no stack of whole-run temporaries)
    out = np.empty((len(y), 3))
    cp = np.cos(p)
    np.multiply(cp, np.cos(y), out=out[:, 0])
    np.multiply(cp, np.sin(y), out=out[:, 1])
    del cp
    np.negative(np.sin(p), out=out[:, 2])
    return out


def _turn_deg(u: np.ndarray, valid: np.ndarray, a: int, b: int, params: BendParams
              ) -> float:
    """Heading change (degrees) from before sample ``a`` to after sample ``b - 1``:
    mean unit heading of ``turn_samples`` valid samples ending ``margin`` before ``a``
    and starting ``margin`` after ``b - 1``; NaN if either side has no valid sample."""
    m, n, g = len(u), params.turn_samples, params.margin
    lo = slice(max(a - g - n, 0), max(a - g, 1))
    hi = slice(min(b - 1 + g, m - 1), min(b - 1 + g + n, m))
    ends = []
    for sl in (lo, hi):
        ok = valid[sl]
        if not ok.any():
            return float("nan")
        v = u[sl][ok].sum(axis=0)
        ends.append(v / np.linalg.norm(v))
    return float(np.degrees(np.arccos(np.clip(np.dot(ends[0], ends[1]), -1.0, 1.0))))


def _segments(above: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, end exclusive) of every run of True."""
    e = np.diff(np.concatenate([[0], above.astype(np.int8), [0]]))
    return np.flatnonzero(e == 1), np.flatnonzero(e == -1)


def detect_bends(
    s_m: np.ndarray,
    k: np.ndarray,
    *,
    phi_deg: np.ndarray | None = None,
    direction_deg: np.ndarray | None = None,
    laps: np.ndarray | None = None,
    sample_index: np.ndarray | None = None,
    true_m: np.ndarray | None = None,
    odometer_angles_deg: Sequence[float] | None = None,
    odometer_radius_m: float | None = None,
    yaw_deg: np.ndarray | None = None,
    pitch_deg: np.ndarray | None = None,
    imu_valid: np.ndarray | None = None,
    k_median: np.ndarray | None = None,
    params: BendParams | None = None,
) -> list[Bend]:
    """Detect bends in a curvature trace of M samples.

    ``s_m`` (M,): CntS of each sample (arm at 0: each sample covers the interval from
    the previous sample's CntS); ``k`` (M,): raw curvature, 1/m (NaN allowed);
    ``phi_deg`` (M,): tool-frame direction; ``direction_deg`` (M,): absolute direction;
    ``laps`` (M,): lap of each sample;
    ``sample_index`` (M,); ``true_m`` (M,): true centreline distance of each sample;
    ``odometer_angles_deg``/``odometer_radius_m``: geometry of the odometers used for K
    (the radius enables the ``max_kr`` rejection, both the centreline correction);
    ``yaw_deg``/``pitch_deg`` (M,): IMU attitude,
    with ``imu_valid`` (M,) bool marking the valid samples (default all), enables the
    heading check (``params.min_turn_deg``); ``k_median``: the precomputed
    :func:`detector_median` of ``k`` for the same radius and params. Bends are
    numbered from 1 in sample order.
    """
    p = params or BendParams()
    s = np.asarray(s_m, dtype=np.float64)
    k = np.asarray(k, dtype=np.float64)
    m = len(k)
    if len(s) != m:
        raise ValueError("s_m and k must have the same length")
    step = np.diff(s, prepend=0.0)
    ds = np.abs(step)
    kmed = (detector_median(k, odometer_radius_m, p) if k_median is None
            else np.asarray(k_median, dtype=np.float64))
    above = np.nan_to_num(kmed, nan=0.0) > p.threshold
    first, end = _segments(above)
    if len(first) == 0:
        return []
    if len(first) > 1:
        separate = np.abs(s[first[1:]] - step[first[1:]] - s[end[:-1] - 1]) > p.merge_gap_m
        first = first[np.concatenate([[True], separate])]
        end = end[np.concatenate([separate, [True]])]
    before = s[first] - step[first]
    sidx = np.arange(m) if sample_index is None else np.asarray(sample_index)
    imu = yaw_deg is not None and pitch_deg is not None
    if imu:
        u = heading_vectors(yaw_deg, pitch_deg)
        valid = np.all(np.isfinite(u), axis=1)
        if imu_valid is not None:
            valid &= np.asarray(imu_valid, bool)
    geometry = (odometer_angles_deg is not None and odometer_radius_m is not None
                and len(odometer_angles_deg) > 0)
    theta = np.radians(np.asarray(odometer_angles_deg, dtype=np.float64)) if geometry else None
    bends: list[Bend] = []
    for a, b, s0 in zip(first, end, before, strict=True):
        lo, hi = min(s0, s[b - 1]), max(s0, s[b - 1])
        if hi - lo < p.min_length_m:
            continue
        turn = _turn_deg(u, valid, a, b, p) if imu else float("nan")
        if p.min_turn_deg > 0 and turn < p.min_turn_deg:  # NaN (no IMU) passes
            continue
        kk, km, dd = k[a:b], kmed[a:b], ds[a:b]
        km = np.nan_to_num(km, nan=0.0)
        steady = np.isfinite(kk) & (kk <= p.spike_factor * km) & (kk * p.spike_factor >= km)
        if not steady.any():
            steady = np.isfinite(kk)
        tool_dir = (circular_mean_deg(np.asarray(phi_deg)[a:b][steady], dd[steady])
                    if phi_deg is not None else float("nan"))
        abs_dir = (circular_mean_deg(np.asarray(direction_deg)[a:b][steady], dd[steady])
                   if direction_deg is not None else float("nan"))
        if geometry and np.isfinite(tool_dir):
            c = float(np.max(-np.cos(theta - np.radians(tool_dir))))
            dc = dd / (1.0 + km * float(odometer_radius_m) * c)
        else:
            dc = dd
        arc = float(dc.sum())
        angle = float(np.sum(km * dc))
        mean_k = angle / arc if arc > 0 else float("nan")
        mid = (a + b - 1) // 2
        true_start = true_end = None
        if true_m is not None:
            true_start = float(true_m[a - 1]) if a > 0 else 0.0
            true_end = float(true_m[b - 1])
        bends.append(Bend(
            number=len(bends) + 1,
            lap=int(laps[mid]) if laps is not None else 0,
            start_m=float(lo), end_m=float(hi), length_m=float(hi - lo),
            arc_length_m=arc, mean_curvature=mean_k,
            angle_deg=float(np.degrees(angle)),
            radius_m=1.0 / mean_k if mean_k > 0 else float("inf"),
            direction_deg=abs_dir, tool_direction_deg=tool_dir,
            peak_curvature=float(np.nanmax(kk)) if np.isfinite(kk).any() else float("nan"),
            first=int(a), last=int(b - 1),
            first_sample=int(sidx[a]), last_sample=int(sidx[b - 1]), imu_turn_deg=turn,
            true_start_m=true_start, true_end_m=true_end))
    return bends


@dataclass
class BendMatch:
    """Detected bends against the known elbows.

    ``pairs``: (index into ``bends``, index into ``elbows``) of each hit; ``misses``:
    elbows with no detected bend; ``false_positives``: bends with no elbow (each with
    the nearest non-elbow feature within the tolerance in ``false_positive_at``, kind
    or None). ``centre_errors_m``, ``start_errors_m``, ``end_errors_m`` (per pair):
    detected minus true, metres, on the truth positions of the bends when known
    (else on CntS); ``angle_errors_deg``: detected minus true angle;
    ``direction_errors_deg``: detected minus true direction wrapped to [-180, 180)
    (NaN where the bend's direction is unknown).
    """

    elbows: list[Feature]
    bends: list[Bend]
    pairs: list[tuple[int, int]]
    misses: list[int]
    false_positives: list[int]
    false_positive_at: list[str | None]
    centre_errors_m: np.ndarray
    start_errors_m: np.ndarray
    end_errors_m: np.ndarray
    angle_errors_deg: np.ndarray
    direction_errors_deg: np.ndarray
    tolerance_m: float
    on_truth_positions: bool = field(default=True)

    @property
    def hits(self) -> int:
        return len(self.pairs)

    @property
    def n_misses(self) -> int:
        return len(self.misses)

    @property
    def n_false_positives(self) -> int:
        return len(self.false_positives)

    def per_lap(self) -> dict[int, dict[str, int]]:
        """{lap: {"elbows", "hits", "misses", "false_positives"}}, laps of the elbows
        (for hits and misses) and of the bends (for false positives)."""
        laps: dict[int, dict[str, int]] = {}

        def row(lap: int) -> dict[str, int]:
            return laps.setdefault(int(lap), {"elbows": 0, "hits": 0, "misses": 0,
                                              "false_positives": 0})
        for e in self.elbows:
            row(e.lap)["elbows"] += 1
        for _, j in self.pairs:
            row(self.elbows[j].lap)["hits"] += 1
        for j in self.misses:
            row(self.elbows[j].lap)["misses"] += 1
        for i in self.false_positives:
            row(self.bends[i].lap)["false_positives"] += 1
        return dict(sorted(laps.items()))

    def to_dict(self) -> dict:
        def stats(e: np.ndarray) -> dict | None:
            if not e.size:
                return None
            return {"mean": float(np.mean(e)), "max_abs": float(np.max(np.abs(e))),
                    "rms": float(np.sqrt(np.mean(e**2)))}

        return {
            "elbows": len(self.elbows), "detected": len(self.bends), "hits": self.hits,
            "misses": self.n_misses, "false_positives": self.n_false_positives,
            "tolerance_m": self.tolerance_m, "on_truth_positions": self.on_truth_positions,
            "centre_error_m": stats(self.centre_errors_m),
            "start_error_m": stats(self.start_errors_m),
            "end_error_m": stats(self.end_errors_m),
            "angle_error_deg": stats(self.angle_errors_deg),
            "direction_error_deg": stats(self.direction_errors_deg[
                np.isfinite(self.direction_errors_deg)]),
            "missed": [asdict(self.elbows[j]) for j in self.misses],
            "false_positive_bends": [
                {"number": self.bends[i].number, "lap": self.bends[i].lap,
                 "start_m": self.bends[i].start_m, "near_feature": at}
                for i, at in zip(self.false_positives, self.false_positive_at, strict=True)],
            "per_lap": {str(k): v for k, v in self.per_lap().items()},
        }


def match_bends(bends: Sequence[Bend], features: Sequence[Feature], *,
                tolerance_m: float = 0.5) -> BendMatch:
    """Pair detected bends with the ``elbow`` features one to one.

    A bend and an elbow can pair when their intervals overlap or their centres are
    within ``tolerance_m``; pairs are taken greedily, closest centres first. Bend
    positions are the truth positions (``true_start_m``/``true_end_m``) when every bend
    has them, else CntS (then a CntS drift of more than the tolerance shows as misses).
    """
    bends = list(bends)
    feats = list(features)
    elbows = [f for f in feats if f.kind == "elbow"]
    others = [f for f in feats if f.kind != "elbow"]
    on_truth = all(b.true_start_m is not None for b in bends)
    if on_truth and bends:
        bs = np.array([b.true_start_m for b in bends])
        be = np.array([b.true_end_m for b in bends])
    else:
        bs = np.array([b.start_m for b in bends])
        be = np.array([b.end_m for b in bends])
    es = np.array([f.start_m for f in elbows])
    ee = np.array([f.end_m for f in elbows])
    bc, ec = 0.5 * (bs + be), 0.5 * (es + ee)
    pairs: list[tuple[int, int]] = []
    if bends and elbows:
        dist = np.abs(bc[:, None] - ec[None, :])
        overlap = (bs[:, None] <= ee[None, :]) & (es[None, :] <= be[:, None])
        ok = overlap | (dist <= tolerance_m)
        order = np.argsort(dist, axis=None, kind="stable")
        used_b, used_e = set(), set()
        for flat in order[ok.ravel()[order]]:
            i, j = divmod(int(flat), len(elbows))
            if i not in used_b and j not in used_e:
                used_b.add(i)
                used_e.add(j)
                pairs.append((i, j))
        pairs.sort()
    hit_b = {i for i, _ in pairs}
    hit_e = {j for _, j in pairs}
    misses = [j for j in range(len(elbows)) if j not in hit_e]
    fps = [i for i in range(len(bends)) if i not in hit_b]
    oc = np.array([0.5 * (f.start_m + f.end_m) for f in others])
    fp_at: list[str | None] = []
    for i in fps:
        if len(oc):
            j = int(np.argmin(np.abs(oc - bc[i])))
            fp_at.append(others[j].kind if abs(oc[j] - bc[i]) <= tolerance_m else None)
        else:
            fp_at.append(None)
    pi = np.array([i for i, _ in pairs], dtype=int)
    pj = np.array([j for _, j in pairs], dtype=int)
    return BendMatch(
        elbows=elbows, bends=bends, pairs=pairs, misses=misses, false_positives=fps,
        false_positive_at=fp_at,
        centre_errors_m=bc[pi] - ec[pj] if len(pi) else np.zeros(0),
        start_errors_m=bs[pi] - es[pj] if len(pi) else np.zeros(0),
        end_errors_m=be[pi] - ee[pj] if len(pi) else np.zeros(0),
        angle_errors_deg=(np.array([bends[i].angle_deg - elbows[j].angle_deg
                                    for i, j in pairs]) if pairs else np.zeros(0)),
        direction_errors_deg=np.array(
            [(bends[i].direction_deg - elbows[j].direction_deg + 180.0) % 360.0 - 180.0
             for i, j in pairs], dtype=np.float64),
        tolerance_m=tolerance_m, on_truth_positions=on_truth and bool(bends))
