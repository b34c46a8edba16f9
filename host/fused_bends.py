# Ref: docs/analysis.md ("Bends": the fused bend list and its ILI columns).
# Ref: docs/paper-models.md (curvature model d_i = s0 (1 - K r cos(theta_i - phi)), the
# Ref:   tool-frame direction phi) and docs/imu.md (MTi-30 Euler angles, ZYX, ENU: x
# Ref:   forward, y left, z up; errors 0.2 / 0.5 / 1.0 deg roll / pitch / yaw).
# Ref: paper sec. 3, Figs. 24-25 (elbows as clusters of steady curvature, slip peaks).
"""The fused bend list: odometer curvature for where a bend is, the IMU for how much it
turns and which way, and the ILI bend-report columns.

Conventions (used by every field below):

- *Direction* is the direction of the centre of curvature (the inside of the bend) as
  an angle about the pipe axis, **gravity referenced**: 0 = horizontal left, 90 = up,
  180 = right, 270 = down, looking downstream, in the plane normal to the tool axis
  (``g1 = z x t`` normalised, the horizontal left; ``g2 = t x g1``, the "up" of an
  inclined pipe). This is the analysis' ``direction_deg`` (tool-frame phi plus the IMU
  roll, which the MTi-30 measures from gravity). It equals the truth's
  ``Feature.direction_deg`` (pipeline frame carried by parallel transport) on level,
  untwisted lines; on lines with inclined straights and out-of-plane bends the two
  differ by the twist of the parallel-transported frame against gravity
  (:func:`gravity_referenced_elbows` converts the truth).
- *Clock position* of the inside of the bend looking downstream: 12:00 top (90 deg),
  3:00 right (180 deg), 6:00 bottom (270 deg), 9:00 left (0 deg).

Detection (:func:`detect_fused_bends`):

1. the curvature vector ``K (cos d, sin d)`` of every sample, ``d`` = phi + IMU roll
   (roll interpolated over stale records; tool frame when the run has no IMU data),
   samples with ``K r > max_kr`` left out (slip for certain), running median of both
   components over ``median_window`` samples: bursts shorter than half the window
   vanish, the edges of a bend stay where they are (a median keeps steps);
2. the straights' noise is the median of that vector's magnitude ``|k|`` over the run
   (most of a line is straight); candidates are samples with ``|k|`` above
   ``noise_factor`` times it (at least ``min_threshold``): 1/R of a 40 D field bend on
   a 10 in line is 0.1 1/m, the straights' noise about 0.01;
3. a run of candidates is cut where the direction of the summed median vector over the
   ``median_window`` samples before a sample and over those after it differ by more
   than ``split_deg`` (S-bends, two elbows in opposite directions without a spool,
   back-to-back elbows rolled out of plane; cuts at least ``split_samples`` apart and
   from the run's ends); neighbouring parts closer than ``merge_gap_m`` (not counting
   samples whose whole median window was slip) with directions within ``split_deg``
   are one bend (a contact loss inside an elbow); the
   outer edges are then put on the raw samples (:func:`_refine_edges`);
4. the IMU heading (unit tool axis from yaw and pitch) before and after each part: the
   mean of up to ``heading_samples`` valid samples on the straight beside the part
   (``heading_margin`` samples away from it; a window centred on the edge where fewer
   than 3 samples lie between the part and its neighbour); where two parts touch, the
   heading at their common edge from a fit of two parabolas (in the sample number)
   meeting there, the edge itself moved to where that fit is best when the kink stands
   out of the heading noise (the odometers' median can lag a direction change under
   slip);
   where the records start or end beside a part with fewer than
   ``heading_samples / 4`` samples beyond it, a straight-line fit to the part's own end
   up to the first or last record (a bend cut by the run's end is measured up to there).
   The angle is the angle between the two headings (so back-to-back bends each get
   their own), the IMU direction the direction of the heading change in the gravity
   frame of the mean heading; parts next to each other that the IMU sees turning the
   same way (within ``split_deg``) are joined and measured again;
5. a part is kept when the IMU confirms it: turn at least ``min_turn_deg``, at least
   ``turn_sigma`` times its own noise (from the measured heading noise and the samples
   averaged) and at least ``min_turn_ratio`` of the odometer angle (a partial slip of one
   wheel over several centimetres looks like a bend to the odometers, not to the IMU).
   Without IMU data parts are kept on the odometers alone (``source`` "odometers").

Description of a kept part: start and end on the caller's distance (default: the
bend-corrected centreline distance) at the part's edges, ``arc_length_m`` the distance
between them, angle from the IMU (the odometers' ``sum(k ds)`` without IMU data),
curvature the median of the part's plausible per-sample K and radius its inverse (the
ratio of the wheels' steps holds through the contact losses that move the edges, so
this beats ``arc / angle`` under slip, docs/ACCURACY.md), direction from the IMU
heading change, or from the odometers' circular mean of ``d`` over the part where the
IMU turn is too small to give a direction (``imu_direction_min_turn_deg``).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bends import Bend, circular_mean_deg, heading_vectors, plausible, running_median
from .truth import Feature, Truth

__all__ = [
    "BEND_REPORT_COLUMNS",
    "BendReport",
    "FusedBendParams",
    "bend_report",
    "bend_type",
    "clock_position",
    "detect_fused_bends",
    "gravity_referenced_elbows",
    "heading_vectors",
    "nominal_diameter_m",
]

_INCH = 0.0254
#: ASME B36.10M outside diameters (inches) of NPS 2-24: the OD -> nominal size table the
#: bend radius in D uses.
_NPS_OD_IN = {2: 2.375, 3: 3.5, 4: 4.5, 6: 6.625, 8: 8.625, 10: 10.75, 12: 12.75,
              14: 14.0, 16: 16.0, 18: 18.0, 20: 20.0, 24: 24.0}


def nominal_diameter_m(outer_diameter_m: float) -> float:
    """D for bend radii in D: NPS x 25.4 mm when the OD is an ASME B36.10M size of NPS
    2-24 (within 0.5 mm), else the OD itself; NaN when the OD is unknown (<= 0 or not
    finite)."""
    od = float(outer_diameter_m)
    if not (math.isfinite(od) and od > 0):
        return math.nan
    for nps, od_in in _NPS_OD_IN.items():
        if abs(od_in * _INCH - od) < 5e-4:
            return nps * _INCH
    return od


def clock_position(direction_deg: float) -> str:
    """The clock position ``"H:MM"`` of a direction (this module's convention: 90 deg up
    is 12:00, 180 deg right is 3:00, 0 deg left 9:00), to the nearest minute; ``""``
    for NaN."""
    if not math.isfinite(direction_deg):
        return ""
    minutes = round(((direction_deg - 90.0) % 360.0) * 2.0) % 720  # 360 deg = 720 min
    h, m = divmod(int(minutes), 60)
    return f"{12 if h == 0 else h}:{m:02d}"


def bend_type(direction_deg: float, tolerance_deg: float = 15.0) -> str:
    """``"horizontal left"`` (direction within ``tolerance_deg`` of 0), ``"horizontal
    right"`` (180), ``"sag"`` (inside of the bend up, 90: a valley, the line turns
    upwards), ``"overbend"`` (inside down, 270: a crest), else ``"combined"``; ``""``
    for NaN."""
    if not math.isfinite(direction_deg):
        return ""
    for centre, name in ((0.0, "horizontal left"), (180.0, "horizontal right"),
                         (90.0, "sag"), (270.0, "overbend")):
        if abs((direction_deg - centre + 180.0) % 360.0 - 180.0) <= tolerance_deg:
            return name
    return "combined"


def _gravity_direction_deg(t: np.ndarray, n: np.ndarray) -> float:
    """Direction (this module's convention) of vector ``n`` about unit axis ``t``."""
    left = np.cross([0.0, 0.0, 1.0], t)
    if np.linalg.norm(left) < 1e-9:
        return math.nan
    g1 = left / np.linalg.norm(left)
    g2 = np.cross(t, g1)
    a = math.degrees(math.atan2(float(np.dot(n, g2)), float(np.dot(n, g1)))) % 360.0
    return 0.0 if a >= 360.0 else a


@dataclass(frozen=True)
class FusedBendParams:
    """Settings of :func:`detect_fused_bends` (module doc, steps 1-5).

    ``median_window`` (odd, samples), ``max_kr`` (None: keep every sample),
    ``noise_factor`` and ``min_threshold`` (1/m) of the candidate threshold,
    ``split_deg`` (deg) and ``split_samples``, ``merge_gap_m`` (m), ``min_length_m``
    (m, shorter parts dropped), ``heading_samples`` / ``heading_margin`` /
    ``junction_samples`` (samples averaged each side of a part; margin from its edge;
    half-width of the window centred on the edge two parts share), ``min_turn_deg``,
    ``turn_sigma``, ``min_turn_ratio`` (IMU confirmation), ``imu_direction_min_turn_deg``
    (smallest IMU turn whose direction is used instead of the odometers').
    """

    median_window: int = 15
    max_kr: float | None = 0.6
    noise_factor: float = 6.0
    min_threshold: float = 0.04
    split_deg: float = 45.0
    split_samples: int = 6
    merge_gap_m: float = 0.10
    min_length_m: float = 0.05
    heading_samples: int = 40
    heading_margin: int = 3
    junction_samples: int = 8
    min_turn_deg: float = 3.0
    turn_sigma: float = 5.0
    min_turn_ratio: float = 0.5
    imu_direction_min_turn_deg: float = 3.0

    def __post_init__(self) -> None:
        if self.median_window < 1 or self.median_window % 2 == 0:
            raise ValueError(f"median_window must be odd and positive, not "
                             f"{self.median_window}")
        if self.max_kr is not None and not self.max_kr > 0:
            raise ValueError(f"max_kr must be positive or None, not {self.max_kr}")
        if not self.noise_factor > 0 or not self.min_threshold > 0:
            raise ValueError("noise_factor and min_threshold must be positive")
        if not 0 < self.split_deg <= 180:
            raise ValueError(f"split_deg must be in (0, 180], not {self.split_deg}")
        for name in ("split_samples", "heading_samples", "junction_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, not {getattr(self, name)}")
        if self.heading_margin < 0:
            raise ValueError(f"heading_margin must not be negative, not "
                             f"{self.heading_margin}")
        if self.merge_gap_m < 0 or self.min_length_m < 0:
            raise ValueError("merge_gap_m and min_length_m must not be negative")
        if not 0 <= self.min_turn_deg < 180:
            raise ValueError(f"min_turn_deg must be in [0, 180), not {self.min_turn_deg}")
        if self.turn_sigma < 0 or self.min_turn_ratio < 0:
            raise ValueError("turn_sigma and min_turn_ratio must not be negative")


def _fill_roll(roll_deg: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Roll at every sample (degrees): valid samples as they are, the others
    interpolated (unwrapped) between valid neighbours; zeros without any valid one."""
    m = len(roll_deg)
    ok = valid & np.isfinite(roll_deg)
    if not ok.any():
        return np.zeros(m)
    idx = np.flatnonzero(ok)
    r = np.degrees(np.unwrap(np.radians(roll_deg[ok])))
    return np.interp(np.arange(m), idx, r)


def _heading_noise_deg(u: np.ndarray, valid: np.ndarray) -> float:
    """Per-sample heading noise (deg, one axis) from the median absolute change between
    consecutive valid samples (bends change the heading far less per sample than the
    noise does on all but the tightest elbows, and are a minority of a line)."""
    ok = valid[1:] & valid[:-1]
    if not ok.any():
        return math.nan
    # the dot products of consecutive headings, a block of pairs at a time
    dots = np.empty(int(np.count_nonzero(ok)))
    n = 0
    for a in range(0, len(ok), _NOISE_ROWS):
        b = min(a + _NOISE_ROWS, len(ok))
        sel = ok[a:b]
        k = int(np.count_nonzero(sel))
        dots[n : n + k] = np.sum(u[a + 1 : b + 1][sel] * u[a:b][sel], axis=1)
        n += k
    np.clip(dots, -1.0, 1.0, out=dots)
    step = np.degrees(np.arccos(dots))
    # |step| of 2-D Gaussian differences of per-axis sigma s*sqrt(2): Rayleigh, median
    # s * sqrt(2) * sqrt(2 ln 2)
    return float(np.median(step) / (math.sqrt(2.0) * math.sqrt(2.0 * math.log(2.0))))


#: Pairs of headings multiplied at a time by :func:`_heading_noise_deg`.
_NOISE_ROWS = 1 << 16


def _mean_heading(u: np.ndarray, valid: np.ndarray, lo: int, hi: int
                  ) -> tuple[np.ndarray | None, int]:
    lo, hi = max(lo, 0), min(hi, len(u))
    if hi <= lo:
        return None, 0
    ok = valid[lo:hi]
    n = int(np.count_nonzero(ok))
    if n == 0:
        return None, 0
    v = u[lo:hi][ok].sum(axis=0)
    norm = float(np.linalg.norm(v))
    return (v / norm if norm > 0 else None), n


def _edge_heading(u: np.ndarray, valid: np.ndarray, lo: int, hi: int, at: int
                  ) -> tuple[np.ndarray | None, int]:
    """Heading at sample ``at`` from a straight-line fit (in the sample number) to the
    valid headings of samples ``[lo, hi)``: for a part that touches the run's first or
    last record, with no straight beside it to average."""
    lo, hi = max(lo, 0), min(hi, len(u))
    idx = np.arange(lo, hi)[valid[lo:hi]]
    if len(idx) < 3:
        return None, 0
    g = np.stack([np.ones(len(idx)), (idx - at).astype(np.float64)], axis=1)
    h = np.linalg.lstsq(g, u[idx], rcond=None)[0][0]
    norm = float(np.linalg.norm(h))
    return (h / norm if norm > 0 else None), len(idx)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    e = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(e == 1).tolist(), np.flatnonzero(e == -1).tolist(),
                    strict=True))


def _ang_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _split(a: int, b: int, xm: np.ndarray, ym: np.ndarray, p: FusedBendParams
           ) -> list[tuple[int, int]]:
    """Split run [a, b) where its direction changes (step 3): at each sample, the
    direction of the summed median vector over the ``median_window`` samples before it
    against the same after it (both clipped to the run); the largest changes above
    ``split_deg`` become cuts, at least ``split_samples`` from the run's ends and from
    each other."""
    n = b - a
    w, g = p.median_window, p.split_samples
    if n < 2 * g:
        return [(a, b)]
    cx = np.concatenate([[0.0], np.cumsum(xm[a:b])])
    cy = np.concatenate([[0.0], np.cumsum(ym[a:b])])
    i = np.arange(g, n - g + 1)
    lo, hi = np.maximum(i - w, 0), np.minimum(i + w, n)
    lx, ly = cx[i] - cx[lo], cy[i] - cy[lo]
    rx, ry = cx[hi] - cx[i], cy[hi] - cy[i]
    cos = (lx * rx + ly * ry) / np.maximum(np.hypot(lx, ly) * np.hypot(rx, ry), 1e-300)
    change = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    cuts: list[int] = []
    for j in np.argsort(-change, kind="stable"):
        if change[j] <= p.split_deg:
            break
        c = int(i[j])
        if all(abs(c - x) >= max(g, w // 2) for x in cuts):
            cuts.append(c)
    edges = [a, *sorted(a + c for c in cuts), b]
    return list(itertools.pairwise(edges))


def _junction(u: np.ndarray, valid: np.ndarray, c: int, lo: int, hi: int, fit: int,
              search: int) -> tuple[int, np.ndarray | None, float]:
    """Where two touching parts ``[lo, c)`` and ``[c, hi)`` meet: over the samples
    within ``fit`` of ``c`` (inside the parts), the sample ``j`` within ``search`` of
    ``c`` at which a heading quadratic in the sample number on either side of ``j``
    (one common value at ``j``; a parabola follows a bend's arc, a straight line would
    pull the value at ``j`` towards the chord) fits best. Returns ``(j, unit heading
    at j, change of the turn rate at j, radians per sample)``; ``(c, None, 0)`` without at least 3
    valid samples on each side."""
    a, b = max(c - fit, lo), min(c + fit, hi)
    idx = np.arange(a, b)
    ok = valid[a:b]
    y = u[a:b][ok]
    best = (math.inf, c, None, 0.0)
    for j in range(max(c - search, a + 3), min(c + search, b - 3) + 1):
        if np.count_nonzero(ok & (idx < j)) < 3 or np.count_nonzero(ok & (idx >= j)) < 3:
            continue
        x = (idx - j).astype(np.float64)
        xl, xr = np.where(idx < j, x, 0.0), np.where(idx >= j, x, 0.0)
        g = np.stack([np.ones_like(x), xl, xr, xl * xl, xr * xr], axis=1)[ok]
        sol = np.linalg.lstsq(g, y, rcond=None)[0]
        r = float(np.sum((g @ sol - y) ** 2))
        if r < best[0]:
            best = (r, j, sol[0], float(np.linalg.norm(sol[2] - sol[1])))
    _, j, h, kink = best
    if h is None or not np.linalg.norm(h) > 0:
        return c, None, 0.0
    return j, h / np.linalg.norm(h), kink


def _refine_edges(parts: list[tuple[int, int]], kp: np.ndarray, d: np.ndarray, w: int
                  ) -> list[tuple[int, int]]:
    """Edges of each part moved onto the raw samples (step 3): a sample is *bend-like*
    when its plausible K projected on the part's direction is at least half the part's
    median K and its K at most twice it, *straight-like* when its K is below half; slip
    samples (NaN, or K off the part's direction) are neither. A tool bounces where its
    wheels cross the welds at a fitting's ends, so slip starts at a bend's start and at
    its end, and lasts a few samples after each: the refined start is the first sample
    after the last straight-like one before the part (within ``w`` samples of the
    median's edge; the median leans towards the side with more valid samples), the
    refined end the last bend-like sample before the first one that is not. Edges two
    parts share are left alone."""
    out = []
    m = len(kp)
    for i, (a, b) in enumerate(parts):
        kk = kp[a:b][np.isfinite(kp[a:b])]
        if not kk.size:
            out.append((a, b))
            continue
        k0 = float(np.median(kk))
        ux = float(np.nansum(kp[a:b] * np.cos(d[a:b])))
        uy = float(np.nansum(kp[a:b] * np.sin(d[a:b])))
        norm = math.hypot(ux, uy)
        if not norm > 0:
            out.append((a, b))
            continue
        # only the samples within w of the part are read: the masks of that window
        # (the same values as over the whole run, at a cost that does not grow with M)
        off = max(a - w, 0)
        win = slice(off, min(b + w, m))
        with np.errstate(invalid="ignore"):
            kw, dw = kp[win], d[win]
            proj = kw * (np.cos(dw) * ux + np.sin(dw) * uy) / norm
            bend = (proj >= 0.5 * k0) & (kw <= 2.0 * k0)  # bend[j - off] is sample j's
            straight = kw < 0.5 * k0
        lo_lim = parts[i - 1][1] if i > 0 else 0
        hi_lim = parts[i + 1][0] if i + 1 < len(parts) else m
        na, nb = a, b
        if not (i > 0 and lo_lim >= a):
            j = a - 1
            while j >= max(a - w, lo_lim) and not straight[j - off]:
                na = j
                j -= 1
            if na == a:  # the median started early: past straight-like samples inside
                while na < min(a + w // 2, b - 1) and straight[na - off]:
                    na += 1
        if not (i + 1 < len(parts) and hi_lim <= b):
            j = b
            while j < min(b + w, hi_lim) and bend[j - off]:
                nb = j + 1
                j += 1
            if nb == b:  # back to the last bend-like sample
                while nb > max(b - w // 2, na + 1) and not bend[nb - 1 - off]:
                    nb -= 1
        out.append((na, nb) if nb > na else (a, b))
    return out


def detect_fused_bends(
    s_m: np.ndarray,
    k: np.ndarray,
    phi_deg: np.ndarray,
    *,
    roll_deg: np.ndarray | None = None,
    yaw_deg: np.ndarray | None = None,
    pitch_deg: np.ndarray | None = None,
    imu_valid: np.ndarray | None = None,
    step_m: np.ndarray | None = None,
    laps: np.ndarray | None = None,
    sample_index: np.ndarray | None = None,
    true_m: np.ndarray | None = None,
    odometer_radius_m: float | None = None,
    params: FusedBendParams | None = None,
) -> list[Bend]:
    """The fused bend list of M samples (module doc).

    Args:
        s_m: (M,) distance of each sample, metres, on which positions, lengths and
            arc lengths are given (the bend-corrected centreline distance in
            ``odoscope analyze``); each sample covers the interval from the previous
            sample's distance (from 0 before the first).
        k, phi_deg: (M,) raw curvature (1/m, NaN allowed) and its tool-frame direction
            (deg) from the odometers.
        roll_deg, yaw_deg, pitch_deg: (M,) IMU attitude (deg), with ``imu_valid`` (M,)
            bool (default: all valid); without them the list comes from the odometers
            alone (tool-frame directions, no confirmation).
        step_m: (M,) the distance each sample covers (default ``diff(s_m)``).
        laps, sample_index, true_m: (M,) lap, sample index and true centreline distance
            of each sample, copied into the bends (``lap`` 0, record index, None when
            not given).
        odometer_radius_m: enables the ``max_kr`` rejection.

    Returns:
        Bends numbered from 1 in sample order. Fields as :class:`~odoscope.host.bends.Bend`
        with this module's conventions: ``direction_deg`` gravity referenced (NaN when
        unknown), ``tool_direction_deg`` the circular mean of phi over the part,
        ``angle_deg`` from the IMU (``source`` "imu+odometers") or from the odometers
        (``source`` "odometers"), ``odometer_angle_deg`` the odometers' ``sum(k ds)``,
        ``imu_turn_deg`` the IMU heading change (NaN without IMU), ``mean_curvature``
        the median plausible K of the part and ``radius_m`` its inverse (``arc / angle``
        when the part has no plausible K), ``peak_curvature``
        the largest median curvature in the part, ``confidence`` in [0, 1] (IMU turn
        over its noise, saturating at 1 at twice ``turn_sigma``; 0.5 on odometers alone).

    Raises:
        ValueError: arrays of different lengths.
    """
    p = params or FusedBendParams()
    s = np.asarray(s_m, np.float64)
    k = np.asarray(k, np.float64)
    phi = np.asarray(phi_deg, np.float64)
    m = len(k)
    arrays = {"s_m": s, "phi_deg": phi}
    for name, arr in (("roll_deg", roll_deg), ("yaw_deg", yaw_deg), ("pitch_deg", pitch_deg),
                      ("imu_valid", imu_valid), ("step_m", step_m), ("laps", laps),
                      ("sample_index", sample_index), ("true_m", true_m)):
        if arr is not None:
            arrays[name] = np.asarray(arr)
    for name, arr in arrays.items():
        if len(arr) != m:
            raise ValueError(f"{name} has {len(arr)} samples, k has {m}")
    if m == 0:
        return []
    step = np.diff(s, prepend=0.0) if step_m is None else np.asarray(step_m, np.float64)
    before = s - step
    imu = yaw_deg is not None and pitch_deg is not None
    valid = np.ones(m, bool) if imu_valid is None else np.asarray(imu_valid, bool)
    if imu:
        u = heading_vectors(yaw_deg, pitch_deg)
        valid = valid & np.all(np.isfinite(u), axis=1)
        imu = bool(valid.any())
    roll = (_fill_roll(np.asarray(roll_deg, np.float64), valid) if roll_deg is not None
            else np.zeros(m))
    gravity = roll_deg is not None and bool(valid.any())
    kp = plausible(k, odometer_radius_m, p.max_kr)
    d = np.add(phi, roll)
    np.radians(d, out=d)
    del roll
    xm = running_median(kp * np.cos(d), p.median_window)
    known = np.isfinite(xm)  # False: every sample of the window was slip
    xm = np.nan_to_num(xm)
    ym = np.nan_to_num(running_median(kp * np.sin(d), p.median_window))
    # distance between two parts counted over samples that say something (a stretch
    # where every wheel bounces, inside an elbow, does not separate its two sides)
    seen = np.concatenate([[0.0], np.cumsum(np.where(known, np.abs(step), 0.0))])

    def gap_m(end: int, start: int) -> float:
        return float(seen[start] - seen[end]) if start > end else 0.0

    kv = np.hypot(xm, ym)
    noise = float(np.median(kv))
    thr = max(p.noise_factor * noise, p.min_threshold)

    # step 3: candidate runs, split by direction, merged across short same-direction gaps
    parts: list[tuple[int, int]] = []
    for a, b in _runs(kv > thr):
        parts += _split(a, b, xm, ym, p)

    def pdir(a: int, b: int) -> float:
        return math.degrees(math.atan2(float(ym[a:b].sum()), float(xm[a:b].sum())))

    merged: list[list[int]] = []
    for a, b in parts:
        if merged:
            pa, pb = merged[-1]
            if (gap_m(pb, a) <= p.merge_gap_m
                    and _ang_diff(pdir(pa, pb), pdir(a, b)) <= p.split_deg):
                merged[-1][1] = b
                continue
        merged.append([a, b])
    merged = [(a, b) for a, b in merged if abs(s[b - 1] - before[a]) >= p.min_length_m]
    merged = _refine_edges(merged, kp, d, p.median_window)

    # step 4: headings at the edges; parts the IMU sees turning the same way are one
    sigma = _heading_noise_deg(u, valid) if imu else math.nan

    def heading(parts: list[tuple[int, int]], i: int) -> tuple[float, float, int]:
        """(turn deg, IMU direction deg, samples averaged) of part i; NaNs without IMU."""
        if not imu:
            return math.nan, math.nan, 0
        a, b = parts[i]
        prev_end = parts[i - 1][1] if i > 0 else 0
        next_start = parts[i + 1][0] if i + 1 < len(parts) else m
        if i > 0 and prev_end >= a - 1 and a in junctions:
            h0, n0 = junctions[a], 2 * p.junction_samples
        elif i > 0 and prev_end >= a - 1:
            h0, n0 = _mean_heading(u, valid, a - p.junction_samples, a + p.junction_samples)
        else:
            lo = max(prev_end + p.heading_margin if i > 0 else 0,
                     a - p.heading_margin - p.heading_samples)
            h0, n0 = _mean_heading(u, valid, lo, a - p.heading_margin)
        if i + 1 < len(parts) and next_start <= b + 1 and next_start in junctions:
            h1, n1 = junctions[next_start], 2 * p.junction_samples
        elif i + 1 < len(parts) and next_start <= b + 1:
            h1, n1 = _mean_heading(u, valid, b - p.junction_samples, b + p.junction_samples)
        else:
            hi = min(next_start - p.heading_margin if i + 1 < len(parts) else m,
                     b + p.heading_margin + p.heading_samples)
            h1, n1 = _mean_heading(u, valid, b + p.heading_margin, hi)
        fit = 2 * p.junction_samples
        few = max(p.heading_samples // 4, 1)
        # squeezed between parts (no straight sample beside it): the heading at the edge
        # from a window centred on it, as where two parts touch
        if (h0 is None or n0 < 3) and i > 0:
            h0, n0 = _mean_heading(u, valid, a - p.junction_samples, a + p.junction_samples)
        if (h1 is None or n1 < 3) and i + 1 < len(parts):
            h1, n1 = _mean_heading(u, valid, b - p.junction_samples, b + p.junction_samples)
        # the records start or end beside the part: fit its own end, up to the first or
        # last record (a bend cut by the end of the run is measured up to there)
        if (i == 0 and (h0 is None or n0 < few)
                and a - p.heading_margin - p.heading_samples <= 0):
            h0, n0 = _edge_heading(u, valid, 0, min(a + fit, b), 0)
        if (i + 1 == len(parts) and (h1 is None or n1 < few)
                and b + p.heading_margin + p.heading_samples >= m):
            h1, n1 = _edge_heading(u, valid, max(b - fit, a), m, m - 1)
        if h0 is None or h1 is None:
            return math.nan, math.nan, 0
        turn = math.degrees(math.acos(float(np.clip(np.dot(h0, h1), -1.0, 1.0))))
        direction = math.nan
        mid = h0 + h1
        if np.linalg.norm(mid) > 0 and turn > 0:
            t = mid / np.linalg.norm(mid)
            n_vec = h1 - h0
            direction = _gravity_direction_deg(t, n_vec - np.dot(n_vec, t) * t)
        return turn, direction, min(n0, n1)

    def confirmed(parts: list[tuple[int, int]], i: int) -> tuple[bool, float, float, int]:
        turn, idir, n_avg = heading(parts, i)
        a, b = parts[i]
        odo = float(np.degrees(np.sum(kv[a:b] * np.abs(step[a:b]))))
        if not math.isfinite(turn):
            return True, turn, idir, n_avg
        noise = math.sqrt(2.0) * sigma / math.sqrt(max(n_avg, 1))
        ok = (turn >= p.min_turn_deg and turn >= p.turn_sigma * noise
              and turn >= p.min_turn_ratio * odo)
        return ok, turn, idir, n_avg

    junctions: dict[int, np.ndarray] = {}
    if imu:
        for i in range(len(merged) - 1):
            (a0, b0), (a1, b1) = merged[i], merged[i + 1]
            if a1 > b0 + 1:
                continue
            j, h, kink = _junction(u, valid, a1, a0, b1, p.junction_samples * 3,
                                   p.junction_samples * 2)
            if h is None:
                continue
            n_fit = 2 * p.junction_samples
            # move the edge only where the kink shows above the heading noise
            if kink * n_fit >= p.turn_sigma * math.radians(sigma) / math.sqrt(n_fit):
                merged[i], merged[i + 1] = (a0, j), (j, b1)
            else:
                j = a1
            junctions[j] = h
    parts = list(merged)
    while True:
        info = [confirmed(parts, i) for i in range(len(parts))]
        kept = [(ab, inf) for ab, inf in zip(parts, info, strict=True) if inf[0]]
        join = None
        for j in range(len(kept) - 1):
            (a0, b0), i0 = kept[j]
            (a1, b1), i1 = kept[j + 1]
            if (gap_m(b0, a1) <= p.merge_gap_m
                    and min(i0[1], i1[1]) >= p.imu_direction_min_turn_deg
                    and _ang_diff(i0[2], i1[2]) <= p.split_deg):
                join = j
                break
        if len(kept) == len(parts) and join is None:
            break
        parts = [ab for ab, _ in kept]
        if join is not None:
            parts[join:join + 2] = [(parts[join][0], parts[join + 1][1])]

    bends: list[Bend] = []
    sidx = np.arange(m) if sample_index is None else np.asarray(sample_index)
    for (a, b), (_, turn, imu_dir, n_avg) in zip(parts, info, strict=True):
        ds = np.abs(step[a:b])
        odo_angle = float(np.degrees(np.sum(kv[a:b] * ds)))
        if math.isfinite(turn):
            turn_noise = math.sqrt(2.0) * sigma / math.sqrt(max(n_avg, 1))
            confidence = (min(1.0, turn / (2.0 * p.turn_sigma * turn_noise))
                          if turn_noise > 0 else 1.0)
            angle = turn
            source = "imu+odometers"
        else:
            confidence = 0.5
            angle = odo_angle
            source = "odometers"
        wd = kv[a:b] * ds
        odo_dir = circular_mean_deg(np.degrees(d[a:b]) % 360.0, wd)
        tool_dir = circular_mean_deg(phi[a:b] % 360.0, wd)
        if math.isfinite(imu_dir) and turn >= p.imu_direction_min_turn_deg:
            direction = imu_dir
        elif gravity:
            direction = odo_dir
        else:
            direction = math.nan
        lo, hi = float(before[a]), float(s[b - 1])
        arc = abs(hi - lo)
        rad = math.radians(angle)
        kk = kp[a:b][np.isfinite(kp[a:b])]
        k_part = float(np.median(kk)) if kk.size else (rad / arc if arc > 0 else math.nan)
        mid_i = (a + b - 1) // 2
        bends.append(Bend(
            number=len(bends) + 1, lap=int(laps[mid_i]) if laps is not None else 0,
            start_m=min(lo, hi), end_m=max(lo, hi), length_m=arc, arc_length_m=arc,
            mean_curvature=k_part, angle_deg=angle,
            radius_m=1.0 / k_part if k_part > 0 else math.inf, direction_deg=direction,
            tool_direction_deg=tool_dir, peak_curvature=float(kv[a:b].max()),
            first=int(a), last=int(b - 1), first_sample=int(sidx[a]),
            last_sample=int(sidx[b - 1]), imu_turn_deg=turn,
            true_start_m=(float(true_m[a - 1]) if a > 0 else 0.0) if true_m is not None
            else None,
            true_end_m=float(true_m[b - 1]) if true_m is not None else None,
            odometer_angle_deg=odo_angle, imu_direction_deg=imu_dir,
            odometer_direction_deg=odo_dir if gravity else math.nan, source=source,
            confidence=float(confidence)))
    return bends


def gravity_referenced_elbows(truth: Truth) -> list[Feature]:
    """The truth's features with every elbow's ``direction_deg`` in this module's
    gravity-referenced convention: the truth's tool-frame bend direction plus its true
    IMU roll, at the truth step nearest the elbow's centre (equal to the pipeline-frame
    direction on level, untwisted lines). Other features are returned unchanged."""
    dist = np.asarray(truth.distance_m, np.float64)
    bdir = np.asarray(truth.bend_direction_deg, np.float64)
    roll = np.asarray(truth.roll_deg, np.float64)
    out = []
    for f in truth.features:
        if f.kind != "elbow" or not len(dist):
            out.append(f)
            continue
        c = 0.5 * (f.start_m + f.end_m)
        j = int(np.clip(np.searchsorted(dist, c), 0, len(dist) - 1))
        g = (bdir[j] + roll[j]) % 360.0 if np.isfinite(bdir[j]) else f.direction_deg
        out.append(Feature(f.kind, f.start_m, f.end_m, lap=f.lap, angle_deg=f.angle_deg,
                           radius_m=f.radius_m, direction_deg=float(g)))
    return out


#: Columns of the ILI bend list (:class:`BendReport`), units in the names.
BEND_REPORT_COLUMNS = (
    "number", "lap", "start_m", "end_m", "centre_m", "length_m", "angle_deg", "radius_m",
    "radius_d", "direction_deg", "clock", "bend_type", "strain_pct", "peak_curvature_1_m",
    "source", "confidence", "imu_turn_deg", "odometer_angle_deg", "first_sample",
    "last_sample", "first_record", "last_record", "true_start_m", "true_end_m",
    "elbow",
)


@dataclass(frozen=True)
class BendReport:
    """The ILI bend list: one row per bend, :data:`BEND_REPORT_COLUMNS`.

    ``start_m``/``end_m``/``centre_m``/``length_m`` on the distance the bends were
    detected on (metres); ``radius_d`` the radius in D (``diameter_m``, the nominal
    size from the OD, :func:`nominal_diameter_m`; None when unknown); ``clock`` and
    ``bend_type`` from ``direction_deg`` (gravity referenced, module doc);
    ``strain_pct`` the bending strain ``OD / (2 R)`` in percent (None without an OD);
    ``peak_curvature_1_m`` the largest median curvature; ``elbow``
    the index of the matched truth elbow (None without truth or match). None stands
    for unknown (NaN) in every column.
    """

    rows: tuple[dict, ...]
    outer_diameter_m: float | None
    diameter_m: float | None
    convention: str = ("direction: centre of curvature, gravity referenced, 0 = left, "
                       "90 = up, 180 = right, 270 = down looking downstream; clock 12:00 "
                       "top, 3:00 right")
    columns: tuple[str, ...] = field(default=BEND_REPORT_COLUMNS)

    def to_dict(self) -> dict:
        """JSON-ready: ``columns``, ``rows`` (lists of dicts), the diameters and the
        convention."""
        return {"columns": list(self.columns), "convention": self.convention,
                "outer_diameter_m": self.outer_diameter_m, "diameter_m": self.diameter_m,
                "rows": [dict(r) for r in self.rows]}

    def write_csv(self, path: str | Path) -> Path:
        """Header row, one row per bend; floats ``%.6g``, empty cells for None."""
        path = Path(path)
        with open(path, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow(["" if r[c] is None else
                            (f"{r[c]:.6g}" if isinstance(r[c], float) else str(r[c]))
                            for c in self.columns])
        return path

    def write_json(self, path: str | Path) -> Path:
        """:meth:`to_dict` as JSON (NaN never appears: unknowns are null)."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return path


def _num(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def bend_report(bends: Sequence[Bend], outer_diameter_m: float | None = None,
                matched: dict[int, int] | None = None) -> BendReport:
    """The ILI bend list of ``bends`` (:class:`BendReport`); ``outer_diameter_m`` the
    pipe OD (None or <= 0: unknown, no D and no strain); ``matched``: bend index (in
    ``bends``) -> truth elbow index."""
    od = _num(outer_diameter_m)
    od = od if od is not None and od > 0 else None
    dm = _num(nominal_diameter_m(od)) if od is not None else None
    matched = matched or {}
    rows = []
    for i, b in enumerate(bends):
        rad = _num(b.radius_m)
        angle = _num(b.angle_deg)
        arc = _num(b.arc_length_m)
        k_mean = 1.0 / rad if rad else None
        direction = _num(b.direction_deg)
        rows.append({
            "number": int(b.number), "lap": int(b.lap), "start_m": _num(b.start_m),
            "end_m": _num(b.end_m), "centre_m": _num(b.centre_m), "length_m": arc,
            "angle_deg": angle, "radius_m": rad,
            "radius_d": rad / dm if rad is not None and dm else None,
            "direction_deg": direction,
            "clock": clock_position(direction) if direction is not None else None,
            "bend_type": bend_type(direction) if direction is not None else None,
            "strain_pct": 100.0 * od / 2.0 * k_mean if od and k_mean is not None else None,
            "peak_curvature_1_m": _num(b.peak_curvature), "source": b.source,
            "confidence": _num(b.confidence), "imu_turn_deg": _num(b.imu_turn_deg),
            "odometer_angle_deg": _num(b.odometer_angle_deg),
            "first_sample": int(b.first_sample), "last_sample": int(b.last_sample),
            "first_record": int(b.first), "last_record": int(b.last),
            "true_start_m": _num(b.true_start_m), "true_end_m": _num(b.true_end_m),
            "elbow": matched.get(i),
        })
    return BendReport(rows=tuple(rows), outer_diameter_m=od, diameter_m=dm)
