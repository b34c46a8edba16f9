# Ref: paper sec. 3 (slip and loss of contact at bends, flanges, gates and 4-6 in branches;
# Ref:   branches show K ~ 5 1/m: one odometer partly slipping over the opening) and
# Ref:   sec. 2.3.1 (equal-distance sampling: the leading odometer triggers every sample).
# Ref: docs/features.md (this module's method, measured rates and limits);
# Ref:   docs/analysis.md ("Bend-corrected, slip-robust distance": the per-wheel model);
# Ref:   docs/paper-models.md (curvature model d_i = s0 (1 - K r cos(theta_i - phi))).
"""The feature list: fittings seen in the odometer signatures besides bends.

Two signatures are read, per sample, from every enabled wheel's displacement against the
per-wheel model of the robust distance (:mod:`odoscope.host.robust_distance`): the
expected displacement of wheel ``i`` is ``e_i = s0 (1 - K r cos(theta_i - phi))`` with
the sample's centreline step ``s0``, curvature ``K`` and direction ``phi``.

1. **One-side events** (a branch opening under one wheel). A wheel *reads low* in a
   sample when it rolled less than ``1 - deficit_ratio`` of ``e_i`` and at least
   ``tolerance_counts`` counts less. Consecutive samples with some wheel reading low
   (gaps of up to ``merge_samples`` samples bridged) form one event; the wheels
   involved are every wheel that read low in it. The event is a **branch** when

   - not every wheel is involved and the involved wheels span at most
     ``max_opening_deg`` around the pipe (an opening is on one side of the pipe;
     ``asin(branch OD / pipe ID)`` either side of its axis: 27 deg for a 4 in branch,
     41 deg for 6 in, in a 10 in line), and
   - the involved wheels kept some traction: in every sample each rolled at least
     ``lifted_ratio`` of ``e_i``. A wheel that rolled less lost contact: the tool was
     knocked off centre (a bounce), which lifts the far side of the tool, not the wall
     under one wheel. Such events are counted (``contact_losses``), not listed.

   Its position is the caller's distance before its first sample, its length the
   distance it spans, its clock position the involved wheels' circular mean angle
   (weighted by the distance each lost) plus the IMU roll, as :func:`clock_deg` turns a
   pipe angle into a clock position. Confidence ``a b c`` in [0, 1]: ``a`` how clean the
   other wheels stayed (``1 - their largest shortfall / deficit_ratio``, clipped), ``b``
   how clearly the traction was partial (``(min ratio - lifted_ratio) /
   lifted_ratio``, clipped), ``c`` 1 for two samples or more, 0.5 for one.
2. **All-wheel gaps** (every wheel off the wall at once: a gate valve's slot or cavity,
   a flange gap). No wheel rolls, so no sample is triggered while the tool moves on:
   the sample spanning the gap takes longer than its neighbours for a normal
   displacement. With ``v`` the sample's speed (the leading wheel's displacement over
   the time since the previous record) and ``v_ref`` the running median speed over
   ``window`` samples, a sample is a gap when ``v < gap_speed_ratio v_ref``, ``v`` is
   below ``gap_speed_ratio`` times both neighbours' speeds too (a real slow-down is
   smooth) and the missing travel ``v_ref dt - ds`` is at least ``min_gap_m``. The
   missing travel is the gap's length: a **valve** at ``valve_min_m`` or longer, else a
   **flange** gap. Its confidence is ``1 - v / (gap_speed_ratio v_ref)``; its clock
   position is None (all wheels). Neither the first sample (from rest at arm) nor the
   last is tested.

Samples in reverse (a negative step) are not examined.

Bends are never features: a one-side event that comes within ``bend_margin_m`` (on the
caller's distance) of a bend of the bend list (:mod:`odoscope.host.bends`) is dropped
and counted (``excluded_in_bends``): slip inside bends is the bend's (and the elbow
bounces of a tight bend are exactly such events). An all-wheel gap there is kept with
``in_bend`` set and half its confidence. Welds are never reported: the odometers carry
no weld signature the detector can tell from slip (docs/features.md).

**Recurrence** (runs of several laps, ``lap`` given): a fitting is fixed in the pipe,
slip is not. Each row's position within its lap is scaled to the median lap length
(``(position - lap start) / (lap end - lap start)``, lap ends on the caller's distance,
so the odometry's scale error per lap cancels); its ``recurrence`` is the number of laps
holding a row of the same kind within ``recurrence_tolerance_m`` of that (circularly,
across the lap seam) and, when both have one, a clock position within
``recurrence_clock_deg``; its own lap included. None for a single lap.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from numbers import Real
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .bends import running_median
from .format import Status
from .robust_distance import fit_samples

if TYPE_CHECKING:
    from .analysis import AnalysisResult

__all__ = [
    "FEATURE_COLUMNS",
    "FEATURE_KINDS",
    "DetectedFeature",
    "FeatureParams",
    "Features",
    "clock_deg",
    "clock_text",
    "detect_features",
    "find_features",
]

#: Kinds the detector reports (``weld`` is a known kind it never reports).
FEATURE_KINDS = ("flange", "branch", "valve")

#: Columns of :meth:`Features.write_csv`, in order.
FEATURE_COLUMNS = ("number", "kind", "position_m", "length_m", "clock", "clock_deg",
                   "wheels", "confidence", "lost_m", "in_bend", "recurrence", "first", "last",
                   "first_sample", "last_sample")

_LETTERS = "ABCDEFGHIJKLMNOP"


def _real(name: str, value: object, lo: float, hi: float, *, lo_open: bool = False,
          hi_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"FeatureParams.{name} must be a finite number, not {value!r}")
    v = float(value)
    if v < lo or (lo_open and v == lo) or v > hi or (hi_open and v == hi):
        left, right = "(" if lo_open else "[", ")" if hi_open else "]"
        raise ValueError(f"FeatureParams.{name} must be in {left}{lo:g}, {hi:g}{right}, "
                         f"not {value!r}")
    return v


@dataclass(frozen=True)
class FeatureParams:
    """Detector settings (see the module docstring; defaults for Sd = 10 mm).

    - ``deficit_ratio`` (0.25): a wheel reads low below ``1 - deficit_ratio`` of its
      expected displacement; in (0, 1).
    - ``tolerance_counts`` (3): and at least this many counts below it; >= 0.
    - ``lifted_ratio`` (0.1): below this share of its path a wheel lost contact; in
      [0, 1 - deficit_ratio).
    - ``max_opening_deg`` (90): widest angular span of the wheels under one opening; in
      [0, 180).
    - ``merge_samples`` (1): samples without a low wheel bridged inside one event; >= 0.
    - ``gap_speed_ratio`` (0.75): in (0, 1); ``window`` (15): odd, >= 3, samples of the
      running median speed.
    - ``min_gap_m`` (0.005), ``valve_min_m`` (0.02): metres, ``0 < min_gap_m <=
      valve_min_m``.
    - ``bend_margin_m`` (0.1): metres, >= 0.
    - ``recurrence_tolerance_m`` (0.1): metres, >= 0; ``recurrence_clock_deg`` (90):
      in [0, 180] (three wheels 120 deg apart each read a branch up to its opening's
      half-angle, 41 deg for 6 in, off its axis).
    """

    deficit_ratio: float = 0.25
    tolerance_counts: float = 3.0
    lifted_ratio: float = 0.1
    max_opening_deg: float = 90.0
    merge_samples: int = 1
    gap_speed_ratio: float = 0.75
    window: int = 15
    min_gap_m: float = 0.005
    valve_min_m: float = 0.02
    bend_margin_m: float = 0.1
    recurrence_tolerance_m: float = 0.1
    recurrence_clock_deg: float = 90.0

    def __post_init__(self) -> None:
        _real("deficit_ratio", self.deficit_ratio, 0.0, 1.0, lo_open=True, hi_open=True)
        _real("tolerance_counts", self.tolerance_counts, 0.0, math.inf)
        _real("lifted_ratio", self.lifted_ratio, 0.0, 1.0 - self.deficit_ratio, hi_open=True)
        _real("max_opening_deg", self.max_opening_deg, 0.0, 180.0, hi_open=True)
        _real("gap_speed_ratio", self.gap_speed_ratio, 0.0, 1.0, lo_open=True, hi_open=True)
        _real("min_gap_m", self.min_gap_m, 0.0, math.inf, lo_open=True)
        _real("valve_min_m", self.valve_min_m, self.min_gap_m, math.inf)
        _real("bend_margin_m", self.bend_margin_m, 0.0, math.inf)
        _real("recurrence_tolerance_m", self.recurrence_tolerance_m, 0.0, math.inf)
        _real("recurrence_clock_deg", self.recurrence_clock_deg, 0.0, 180.0)
        for name, least in (("merge_samples", 0), ("window", 3)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ValueError(f"FeatureParams.{name} must be an integer >= {least}, "
                                 f"not {v!r}")
        if self.window % 2 == 0:
            raise ValueError(f"FeatureParams.window must be odd, not {self.window}")


def clock_deg(pipe_angle_deg: float) -> float:
    """Clock position in degrees (0 = 12:00 at the top, 90 = 3:00, clockwise looking
    downstream) of an angle about the axis counted, as the IMU roll and the pipeline
    frame count it, from the left side (9:00) towards the top: ``(angle - 90) mod 360``."""
    c = (float(pipe_angle_deg) - 90.0) % 360.0
    return 0.0 if c >= 360.0 else c


def clock_text(clock: float | None) -> str | None:
    """``"h:mm"`` of a clock position in degrees (``12:00`` for 0; None for None/NaN)."""
    if clock is None or not math.isfinite(clock):
        return None
    minutes = round((clock % 360.0) * 2.0) % 720  # 720 minutes per turn
    h, m = divmod(minutes, 60)
    return f"{12 if h == 0 else h}:{m:02d}"


@dataclass(frozen=True)
class DetectedFeature:
    """One row of the feature list.

    - ``number`` from 1; ``kind`` in :data:`FEATURE_KINDS`.
    - ``position_m``: the caller's distance before the first sample; ``length_m``:
      branches: the distance the event spans; gaps: the missing travel (metres).
    - ``clock_deg`` (0 = 12:00, clockwise looking downstream) and ``clock`` (``h:mm``):
      None for all-wheel gaps and without valid IMU roll.
    - ``wheels``: the odometers involved (header indices; every enabled one for gaps).
    - ``confidence`` in [0, 1]; ``lost_m``: the distance the involved wheels lost
      (summed over them; gaps: the missing travel).
    - ``in_bend``: within ``bend_margin_m`` of a bend (gaps only; branches there are
      dropped).
    - ``first``, ``last``: record indices (inclusive); ``first_sample``, ``last_sample``
      their ``sample_index``.
    - ``recurrence``: laps with this feature (module docstring), None for one lap.
    """

    number: int
    kind: str
    position_m: float
    length_m: float
    clock_deg: float | None
    wheels: tuple[int, ...]
    confidence: float
    lost_m: float
    in_bend: bool
    first: int
    last: int
    first_sample: int
    last_sample: int
    recurrence: int | None = None

    @property
    def clock(self) -> str | None:
        return clock_text(self.clock_deg)

    def to_dict(self) -> dict:
        """JSON-ready row (NaN as None, wheels as a list)."""
        d = asdict(self)
        d["wheels"] = list(self.wheels)
        d["clock"] = self.clock
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


@dataclass(frozen=True)
class Features:
    """The feature list of a run.

    ``rows`` in position order; ``contact_losses``: one-side events left out because a
    wheel lost contact (bounces, or every wheel reading low); ``excluded_in_bends``:
    one-side events left out near bends; ``contact_ranges``: the record ranges (first,
    last, inclusive) of those contact losses; ``samples``: records examined; ``params``.
    """

    rows: tuple[DetectedFeature, ...]
    contact_losses: int
    excluded_in_bends: int
    samples: int
    params: FeatureParams = field(default_factory=FeatureParams)
    contact_ranges: tuple[tuple[int, int], ...] = ()

    def __len__(self) -> int:
        return len(self.rows)

    def of_kind(self, kind: str) -> list[DetectedFeature]:
        return [r for r in self.rows if r.kind == kind]

    def counts(self) -> dict[str, int]:
        """Rows per kind (every kind of :data:`FEATURE_KINDS`, zero included)."""
        return {k: len(self.of_kind(k)) for k in FEATURE_KINDS}

    def to_dict(self) -> dict:
        """JSON-ready: ``count``, ``per_kind``, ``contact_losses``, ``excluded_in_bends``,
        ``samples``, ``params`` and ``features`` (the rows)."""
        return {"count": len(self.rows), "per_kind": self.counts(),
                "contact_losses": self.contact_losses,
                "excluded_in_bends": self.excluded_in_bends, "samples": self.samples,
                "params": asdict(self.params), "features": [r.to_dict() for r in self.rows]}

    def write_json(self, path: str | Path) -> Path:
        """:meth:`to_dict` as JSON; returns the path."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return path

    def write_csv(self, path: str | Path) -> Path:
        """One row per feature, columns :data:`FEATURE_COLUMNS`: metres and degrees,
        ``%.6g`` floats, wheels as odometer letters separated by spaces (A = odometer 0),
        ``in_bend`` 0/1, empty cells for None. Returns the path."""
        path = Path(path)
        lines = [",".join(FEATURE_COLUMNS)]
        for r in self.rows:
            d = r.to_dict()
            d["wheels"] = " ".join(_LETTERS[i] for i in r.wheels)
            d["in_bend"] = int(r.in_bend)
            cells = []
            for c in FEATURE_COLUMNS:
                v = d[c]
                cells.append("" if v is None else f"{v:.6g}" if isinstance(v, float)
                             else str(v))
            lines.append(",".join(cells))
        path.write_text("\n".join(lines) + "\n")
        return path


def _span_deg(angles_deg: np.ndarray) -> float:
    """Smallest arc (degrees) holding every angle: 360 minus the largest gap."""
    a = np.sort(np.mod(angles_deg, 360.0))
    if len(a) <= 1:
        return 0.0
    gaps = np.diff(np.concatenate([a, [a[0] + 360.0]]))
    return float(360.0 - gaps.max())


def _bend_zone(bend_ranges: Sequence[tuple[int, int]], before: np.ndarray, pos: np.ndarray,
               margin_m: float) -> np.ndarray:
    """(M,) bool: samples whose interval ``[before, pos]`` meets a bend's, widened by
    ``margin_m`` (a bend's interval from the distance before its first record to that of
    its last; an index outside the records leaves that side open). On a distance that
    never decreases each bend's samples are one run found by bisection; otherwise every
    bend is compared with every sample."""
    m = len(pos)
    zone = np.zeros(m, bool)
    if not len(bend_ranges) or not m:
        return zone
    limits = [((before[a] if 0 <= a < m else -np.inf) - margin_m,
               (pos[b] if 0 <= b < m else np.inf) + margin_m) for a, b in bend_ranges]
    if bool(np.all(np.diff(pos) >= 0)) and bool(np.all(np.diff(before) >= 0)):
        lo, hi = np.array(limits, dtype=np.float64).T
        first = np.searchsorted(pos, lo, side="left")  # pos >= lo from here
        end = np.searchsorted(before, hi, side="right")  # before <= hi up to here
        keep = first < end
        edges = np.zeros(m + 1, np.int64)
        np.add.at(edges, first[keep], 1)
        np.add.at(edges, end[keep], -1)
        return np.cumsum(edges[:m]) > 0
    for lo, hi in limits:
        zone |= (pos >= lo) & (before <= hi)
    return zone


def _runs(mask: np.ndarray, bridge: int) -> list[tuple[int, int]]:
    """(first, last) inclusive of the runs of True, runs at most ``bridge`` apart merged."""
    idx = np.flatnonzero(mask)
    if not len(idx):
        return []
    cut = np.flatnonzero(np.diff(idx) > bridge + 1)
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    ends = np.concatenate([idx[cut], [idx[-1]]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def find_features(
    displacement_m: np.ndarray,
    time_s: np.ndarray,
    angles_deg: Sequence[float] | np.ndarray,
    *,
    odometer_radius_m: float,
    counts_per_m: float | Sequence[float] | np.ndarray,
    distance_m: np.ndarray | None = None,
    ds_m: np.ndarray | None = None,
    k: np.ndarray | None = None,
    phi_rad: np.ndarray | None = None,
    roll_deg: np.ndarray | None = None,
    roll_valid: np.ndarray | None = None,
    bend_ranges: Sequence[tuple[int, int]] = (),
    sample_index: np.ndarray | None = None,
    wheel_ids: Sequence[int] | None = None,
    lap: np.ndarray | None = None,
    params: FeatureParams | None = None,
) -> Features:
    """The feature list of the module docstring from per-wheel displacements.

    Args:
        displacement_m: (M, N), N >= 3: metres each wheel rolled since the previous
            record, rows in sample order.
        time_s: (M,) seconds since arm of each record.
        angles_deg: (N,) wheel angles in the tool frame; odometer_radius_m: r (m);
            counts_per_m: (N,) or scalar calibration (for ``tolerance_counts``).
        distance_m: (M,) positions for the list (default: the cumulative ``ds_m``).
        ds_m, k, phi_rad: (M,) the per-wheel model: centreline step (m), curvature (1/m),
            tool-frame direction (rad); all three or none (then
            :func:`odoscope.host.robust_distance.fit_samples` with its defaults).
        roll_deg, roll_valid: (M,) IMU roll and where it is valid (default: all valid
            where finite); None: no clock positions.
        bend_ranges: (first, last) record ranges (inclusive) of the bends.
        sample_index: (M,) for the rows (default: the record indices).
        wheel_ids: (N,) odometer numbers to report (default 0..N-1).
        lap: (M,) lap of every record (laps contiguous), for the recurrence.

    Raises:
        ValueError: bad shapes, non-finite displacements or times, fewer than 3 wheels.
    """
    d = np.asarray(displacement_m, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] < 3:
        raise ValueError(f"displacement_m must have shape (M, N) with N >= 3, got shape "
                         f"{d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("displacement_m must be finite")
    return _find_features(
        lambda a, b: d[a:b], d.shape[0], d.shape[1], time_s, angles_deg,
        odometer_radius_m=odometer_radius_m, counts_per_m=counts_per_m,
        distance_m=distance_m, ds_m=ds_m, k=k, phi_rad=phi_rad, roll_deg=roll_deg,
        roll_valid=roll_valid, bend_ranges=bend_ranges, sample_index=sample_index,
        wheel_ids=wheel_ids, lap=lap, params=params)


#: Rows of displacements read at a time (nothing of size (M, N) is built).
ROWS = 1 << 16


def _find_features(
    rows: Callable[[int, int], np.ndarray],
    m: int,
    n: int,
    time_s: np.ndarray,
    angles_deg: Sequence[float] | np.ndarray,
    *,
    odometer_radius_m: float,
    counts_per_m: float | Sequence[float] | np.ndarray,
    distance_m: np.ndarray | None,
    ds_m: np.ndarray | None,
    k: np.ndarray | None,
    phi_rad: np.ndarray | None,
    roll_deg: np.ndarray | None,
    roll_valid: np.ndarray | None,
    bend_ranges: Sequence[tuple[int, int]],
    sample_index: np.ndarray | None,
    wheel_ids: Sequence[int] | None,
    lap: np.ndarray | None,
    params: FeatureParams | None,
) -> Features:
    """:func:`find_features` of the (M, N) displacements ``rows(a, b)`` gives rows
    ``a:b`` of, read :data:`ROWS` rows at a time (the runs of step 1 read again)."""
    p = params or FeatureParams()
    t = np.asarray(time_s, dtype=np.float64)
    if t.shape != (m,) or not np.all(np.isfinite(t)):
        raise ValueError(f"time_s must hold {m} finite times, got shape {t.shape}")
    theta = np.radians(np.asarray(angles_deg, dtype=np.float64))
    if theta.shape != (n,):
        raise ValueError(f"angles_deg must hold {n} angles, got shape {theta.shape}")
    cpm = np.broadcast_to(np.asarray(counts_per_m, dtype=np.float64), (n,))
    if not (isinstance(odometer_radius_m, Real) and odometer_radius_m > 0):
        raise ValueError(f"odometer_radius_m must be positive, not {odometer_radius_m!r}")
    model = (ds_m, k, phi_rad)
    if any(x is None for x in model) and not all(x is None for x in model):
        raise ValueError("ds_m, k and phi_rad must be given together")
    if ds_m is None:
        fit = fit_samples(rows(0, m), theta, cpm)
        s0, kr, phi = fit.s0, fit.kr, fit.phi
    else:
        s0 = np.asarray(ds_m, dtype=np.float64)
        kr = np.asarray(k, dtype=np.float64) * float(odometer_radius_m)
        phi = np.asarray(phi_rad, dtype=np.float64)
        for name, x in (("ds_m", s0), ("k", kr), ("phi_rad", phi)):
            if x.shape != (m,):
                raise ValueError(f"{name} must have shape ({m},), got {x.shape}")
    pos = np.cumsum(s0) if distance_m is None else np.asarray(distance_m, dtype=np.float64)
    if pos.shape != (m,):
        raise ValueError(f"distance_m must have shape ({m},), got {pos.shape}")
    before = np.concatenate([[0.0], pos[:-1]]) if m else pos
    sidx = np.arange(m) if sample_index is None else np.asarray(sample_index, np.int64)
    ids = list(range(n)) if wheel_ids is None else [int(i) for i in wheel_ids]
    roll = None
    if roll_deg is not None:
        roll = np.asarray(roll_deg, dtype=np.float64)
        ok = np.isfinite(roll) if roll_valid is None else (np.asarray(roll_valid, bool)
                                                            & np.isfinite(roll))
        roll = np.where(ok, roll, np.nan)

    zone = _bend_zone(bend_ranges, before, pos, p.bend_margin_m)

    rows_out: list[dict] = []
    contact: list[tuple[int, int]] = []
    excluded = 0

    # ---- 1. one-side events against the per-wheel model, block by block: the rows
    # with a low wheel, and the leading wheel's step of every row (for step 2)

    def model(a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(ratio, short, low, displacements) of rows a:b, each row from itself."""
        d = rows(a, b)
        if not np.all(np.isfinite(d)):
            raise ValueError("displacement_m must be finite")
        with np.errstate(invalid="ignore"):
            expected = s0[a:b, None] * (1.0 - np.nan_to_num(kr[a:b])[:, None]
                                        * np.cos(theta[None, :] - np.nan_to_num(phi[a:b])[:, None]))
            forward = (s0[a:b] > 0) & np.all(expected > 0, axis=1)
            ratio = np.where(forward[:, None], d / np.where(expected > 0, expected, 1.0),
                             1.0)
            short = np.where(forward[:, None], expected - d, 0.0)
        low = (ratio < 1.0 - p.deficit_ratio) & (short > p.tolerance_counts / cpm[None, :])
        return ratio, short, low, d

    # rows within ``merge_samples`` of a low row (every row of a run of step 1 is),
    # with their model values, kept as they are computed; blocks overlap by that margin
    g = p.merge_samples
    any_low = np.zeros(m, bool)
    step = np.empty(m)
    kept_rows, kept_ratio, kept_short, kept_low = [], [], [], []
    for a in range(0, m, ROWS):
        b = min(a + ROWS, m)
        lo, hi = max(a - g, 0), min(b + g, m)
        ratio_b, short_b, low_b, d = model(lo, hi)
        row_low = low_b.any(axis=1)
        any_low[a:b] = row_low[a - lo : b - lo]
        step[a:b] = d[a - lo : b - lo].max(axis=1)  # the leading wheel triggers the sample
        if row_low.any():
            c = np.concatenate([[0], np.cumsum(row_low)])
            j = np.arange(a - lo, b - lo)
            near = np.flatnonzero(c[np.minimum(j + g + 1, hi - lo)] - c[np.maximum(j - g, 0)]
                                  > 0) + (a - lo)
            kept_rows.append(near + lo)
            kept_ratio.append(ratio_b[near])
            kept_short.append(short_b[near])
            kept_low.append(low_b[near])
        del ratio_b, short_b, low_b, d
    kept = np.concatenate(kept_rows) if kept_rows else np.zeros(0, np.int64)
    if kept_rows:
        all_ratio, all_short = np.concatenate(kept_ratio), np.concatenate(kept_short)
        all_low = np.concatenate(kept_low)
        del kept_ratio, kept_short, kept_low
    for a, b in _runs(any_low, p.merge_samples):
        seg = slice(a, b + 1)
        sel = slice(int(np.searchsorted(kept, a)), int(np.searchsorted(kept, b + 1)))
        if sel.stop - sel.start != b + 1 - a:  # every row of a run is within g of a low one
            raise AssertionError(f"rows {a}..{b} of a run were not kept")
        ratio_s, short_s, low_s = all_ratio[sel], all_short[sel], all_low[sel]
        inv = low_s.any(axis=0)
        wheels = np.flatnonzero(inv)
        rmin = float(ratio_s[:, wheels].min())
        if (len(wheels) == n or _span_deg(np.degrees(theta[wheels])) > p.max_opening_deg
                or rmin < p.lifted_ratio):
            contact.append((a, b))
            continue
        if zone[seg].any():
            excluded += 1
            continue
        lost_w = np.clip(short_s[:, wheels], 0.0, None).sum(axis=0)
        others = ~inv
        worst_other = float(np.clip(1.0 - ratio_s[:, others], 0.0, None).max())
        conf = (float(np.clip(1.0 - worst_other / p.deficit_ratio, 0.0, 1.0))
                * float(np.clip((rmin - p.lifted_ratio) / max(p.lifted_ratio, 1e-9), 0, 1))
                * (1.0 if b > a else 0.5))
        clock = None
        if roll is not None and np.isfinite(roll[seg]).any():
            r = roll[seg][np.isfinite(roll[seg])]
            roll_mean = math.atan2(np.sin(np.radians(r)).mean(), np.cos(np.radians(r)).mean())
            wsum = lost_w if lost_w.sum() > 0 else np.ones(len(wheels))
            ang = math.atan2(float(np.sum(wsum * np.sin(theta[wheels]))),
                             float(np.sum(wsum * np.cos(theta[wheels]))))
            clock = clock_deg(math.degrees(ang + roll_mean))
        rows_out.append({"kind": "branch", "position_m": float(before[a]),
                     "length_m": float(pos[b] - before[a]), "clock_deg": clock,
                     "wheels": tuple(ids[i] for i in wheels), "confidence": conf,
                     "lost_m": float(lost_w.sum()), "in_bend": False, "first": a, "last": b})

    # ---- 2. all-wheel gaps from the time each sample took
    if m >= 3:
        dt = np.diff(t, prepend=t[0])
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(dt > 0, step / dt, np.nan)
        v[0] = np.nan  # from rest at arm
        v_ref = running_median(v, p.window)
        missing = v_ref * dt - step
        r = p.gap_speed_ratio
        with np.errstate(invalid="ignore"):
            # slower than both neighbours (none before the first, none after the last)
            gap = (v < r * v_ref) & (missing >= p.min_gap_m) & (step > 0)
            gap[0] = False
            gap[1:] &= v[1:] < r * v[:-1]
            gap[-1] = False
            gap[:-1] &= v[:-1] < r * v[1:]
        for j in np.flatnonzero(gap):
            conf = float(np.clip(1.0 - v[j] / (r * v_ref[j]), 0.0, 1.0))
            inb = bool(zone[j])
            rows_out.append({"kind": "valve" if missing[j] >= p.valve_min_m else "flange",
                         "position_m": float(before[j]), "length_m": float(missing[j]),
                         "clock_deg": None, "wheels": tuple(ids),
                         "confidence": conf * (0.5 if inb else 1.0),
                         "lost_m": float(missing[j]), "in_bend": inb, "first": int(j),
                         "last": int(j)})

    rows_out.sort(key=lambda x: (x["first"], x["kind"]))
    if lap is not None:
        lp = np.asarray(lap, dtype=np.int64)
        if lp.shape != (m,):
            raise ValueError(f"lap must have shape ({m},), got {lp.shape}")
        _recurrence(rows_out, lp, before, pos, p)
    out = tuple(DetectedFeature(number=i + 1, first_sample=int(sidx[x["first"]]),
                                last_sample=int(sidx[x["last"]]), **x)
                for i, x in enumerate(rows_out))
    return Features(rows=out, contact_losses=len(contact), excluded_in_bends=excluded,
                    samples=m, params=p, contact_ranges=tuple(contact))


def _recurrence(rows: list[dict], lap: np.ndarray, before: np.ndarray, pos: np.ndarray,
                p: FeatureParams) -> None:
    """Set every row's ``recurrence`` (module docstring) when ``lap`` holds two laps or
    more."""
    laps = np.unique(lap)
    if len(laps) < 2 or not rows:
        return
    start = {int(v): float(before[np.argmax(lap == v)]) for v in laps}
    end = {int(v): float(pos[len(lap) - 1 - np.argmax(lap[::-1] == v)]) for v in laps}
    length = float(np.median([end[v] - start[v] for v in start]))
    if not length > 0:
        return
    u = np.array([(x["position_m"] - start[int(lap[x["first"]])])
                  / max(end[int(lap[x["first"]])] - start[int(lap[x["first"]])], 1e-12)
                  * length for x in rows])
    own = np.array([int(lap[x["first"]]) for x in rows])
    kind = np.array([x["kind"] for x in rows])
    clock = np.array([np.nan if x["clock_deg"] is None else x["clock_deg"] for x in rows])
    for i, x in enumerate(rows):
        du = np.abs(u - u[i]) % length
        near = (np.minimum(du, length - du) <= p.recurrence_tolerance_m) & (kind == kind[i])
        dc = np.abs((clock - clock[i] + 180.0) % 360.0 - 180.0)
        near &= ~(dc > p.recurrence_clock_deg)  # NaN (no clock) agrees
        x["recurrence"] = len(np.unique(own[near]))


def detect_features(result: AnalysisResult, distance_m: np.ndarray | None = None, *,
                    params: FeatureParams | None = None) -> Features:
    """The feature list of an analysis (:func:`odoscope.host.analysis.analyze`).

    Per-wheel displacements of the enabled odometers (``result.distance``), the per-wheel
    model of ``result.robust`` (its ``ds_m``, ``k`` and ``phi``), the IMU roll of
    ``result.records`` (valid where the record is not flagged IMU-stale), the bend list
    ``result.bends``, the laps ``result.lap`` (for the recurrence); positions on
    ``distance_m`` (M,) (default the bend-corrected distance ``result.robust.distance_m``).
    Wheels are reported by header index.

    Raises:
        ValueError: the analysis has no robust distance (fewer than 3 enabled odometers
        or no sample), or ``distance_m`` has the wrong shape.
    """
    rob = result.robust
    if rob is None:
        raise ValueError("the feature list needs the robust distance (at least 3 enabled "
                         "odometers and one sample)")
    dist = result.distance
    used = np.flatnonzero(rob.used)
    rec = result.records
    valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    hdr = result.header
    m = dist.n_samples
    if len(used) < 3:
        raise ValueError(f"displacement_m must have shape (M, N) with N >= 3, got shape "
                         f"({m}, {len(used)})")
    return _find_features(
        lambda a, b: dist.displacement(slice(a, b), used), m, len(used), dist.time_s,
        np.asarray(hdr.angle_deg, dtype=np.float64)[used],
        odometer_radius_m=hdr.odometer_radius_m, counts_per_m=dist.counts_per_m[used],
        distance_m=rob.distance_m if distance_m is None else distance_m,
        ds_m=rob.ds_m, k=rob.k, phi_rad=rob.phi,
        roll_deg=np.asarray(rec["imu_roll"], dtype=np.float64), roll_valid=valid,
        bend_ranges=[(b.first, b.last) for b in result.bends],
        sample_index=dist.sample_index, wheel_ids=used.tolist(), lap=result.lap,
        params=params)
