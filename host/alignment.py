"""Alignment of a run's distance to reference positions (markers, welds, as-built bends).

A reference list (CSV, docs/alignment.md) gives the true or as-built chainage of points
on the line and how the run finds them: an above-ground marker by the time the tool
passed it (``time_s``, seconds since the session's arm, the time base of
:attr:`odoscope.host.distance.Distances.time_s`), any reference by the record that
saw it (``sample``, a ``sample_index``), and bends (or other kinds the run lists) by
matching them against the run's own list (:class:`RunEntry`, e.g. the bend list) by
position, angle and direction.

:func:`align` locates what it can, matches the rest and fits a monotone piecewise-linear
map from the run's distance (any per-sample distance: CntS, the bend-corrected
distance) to chainage through the anchors:

1. references with ``time_s`` (inside the run's time span) or ``sample`` (a record of
   the run) are located directly: the run's distance interpolated at that time, or at
   that record;
2. a coarse map: through the direct anchors when there are two or more, else a scale
   and offset found by voting (scales ``1 +- max_scale_error``, offsets from every
   compatible reference/entry pair of up to 200 references taken evenly, the pair
   count within a window of ``2 x coarse_tolerance_m`` maximised; with one direct
   anchor the offset is fixed by it);
3. matching (:func:`match_sequences`): a monotone dynamic-programming alignment of the
   references (by chainage) and the run entries (by mapped position), so that either
   side may have entries the other lacks; a pair must have the same kind, positions
   within the tolerance (``coarse_tolerance_m`` on the first pass, ``tolerance_m``
   after) and angles within ``angle_tolerance_deg`` when both have one; the cost
   ``(dpos / tol)^2 + (dangle / angle_tol)^2 + min((ddir / dir_tol)^2, 1)`` is
   minimised with 2 for every entry left unmatched on either side, so a feasible pair
   (cost below 3) is always preferred to two gaps;
4. anchors: direct and matched references whose chainage and run distance both
   increase (the largest such subset; the others are ``inconsistent``); then the
   anchor whose leave-one-out residual (its chainage against the map through the other
   anchors) is furthest beyond ``outlier_m + outlier_rel x L`` (:class:`AlignParams`)
   is dropped as an ``outlier``, until none is; the map is rebuilt through the anchors
   left, and steps 3-4 repeat (the outliers judged afresh) until the matches no longer
   change (at most 8 passes).

The map is exact at every anchor; between anchors it is linear, each span having its
own scale (chainage per run metre; a scale further than ``flag_scale`` from 1 is
flagged: slip, a wrong reference or a wrong match); before the first and after the last
anchor it is extended with the nearest span's scale, the span being taken at least
``min_extrapolation_m`` long (from the end anchor to the nearest anchor that far away:
a short end span, two bends 0.4 m apart, would magnify their position errors); with a
single anchor: scale 1, an offset only.
"""

# Ref: docs/alignment.md (reference CSV format, matching, correction, accuracy).
# Ref: docs/analysis.md (the distances aligned: CntS, bend-corrected; the bend list).

from __future__ import annotations

import csv
import itertools
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .analysis import AnalysisResult
    from .bends import Bend

__all__ = [
    "COLUMNS",
    "KINDS",
    "AlignParams",
    "Alignment",
    "Anchor",
    "Reference",
    "ReferenceFileError",
    "ReferenceList",
    "RunEntry",
    "Span",
    "align",
    "align_analysis",
    "analysis_distance",
    "bend_entries",
    "match_sequences",
    "parse_references",
    "read_references",
    "references_csv",
]

#: Reference kinds a CSV may name.
KINDS = ("marker", "weld", "bend", "valve", "flange", "tee", "launch", "receive", "other")
#: Columns a reference CSV may have (``kind`` and ``chainage_m`` are required).
COLUMNS = ("kind", "chainage_m", "end_chainage_m", "time_s", "sample", "angle_deg",
           "direction_deg", "name", "x_m", "y_m", "z_m")
#: The surveyed-position columns: all three or none in a row.
_XYZ = ("x_m", "y_m", "z_m")
_REQUIRED = ("kind", "chainage_m")
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_INTEGER = re.compile(r"\+?\d+")
_GAP = 2.0
#: References the coarse fit votes with (evenly chosen when there are more).
_VOTE_REFS = 200


#: The distances :func:`analysis_distance` knows.
DISTANCES = ("chainage", "robust", "cnts")


class ReferenceFileError(ValueError):
    """A reference CSV that cannot be read: ``source:line: what is wrong`` (one line)."""


@dataclass(frozen=True)
class Reference:
    """One reference position.

    ``kind``: one of :data:`KINDS`; ``chainage_m``: the true / as-built position, metres
    (for a bend its start, the tangent point where the pipe starts turning);
    ``end_chainage_m``: a bend's end (then the bend is matched by its centre, the mean
    of start and end, on both sides), else None; ``time_s``: passage time, seconds since
    the session's arm (above-ground markers); ``sample``: the ``sample_index`` of the
    record at the reference; ``angle_deg`` (0, 180] and ``direction_deg`` [0, 360)
    (bends only; direction of the centre of curvature in the pipeline frame, the bend
    list's convention); ``name``: free text; ``line``: line number in the CSV (0 when
    built in code); ``xyz_m``: the surveyed position (x east, y north, z up, metres from
    the launch point, the centreline's origin: docs/centreline.md), or None; a matched
    reference with one holds the centreline there (:meth:`Alignment.centreline_anchors`).
    """

    kind: str
    chainage_m: float
    end_chainage_m: float | None = None
    time_s: float | None = None
    sample: int | None = None
    angle_deg: float | None = None
    direction_deg: float | None = None
    name: str = ""
    line: int = 0
    xyz_m: tuple[float, float, float] | None = None

    @property
    def position_m(self) -> float:
        """The chainage matched: the centre when ``end_chainage_m`` is given, else
        ``chainage_m``."""
        if self.end_chainage_m is None:
            return self.chainage_m
        return 0.5 * (self.chainage_m + self.end_chainage_m)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "chainage_m": self.chainage_m,
                "end_chainage_m": self.end_chainage_m, "time_s": self.time_s,
                "sample": self.sample, "angle_deg": self.angle_deg,
                "direction_deg": self.direction_deg, "name": self.name, "line": self.line,
                "xyz_m": list(self.xyz_m) if self.xyz_m is not None else None}


@dataclass(frozen=True)
class ReferenceList:
    """What :func:`parse_references` read: the good ``references`` in file order, and
    (non-strict mode) one message per rejected row in ``errors`` (``source:line:
    ...``); ``rows``: data rows seen (good and rejected)."""

    references: tuple[Reference, ...]
    errors: tuple[str, ...] = ()
    rows: int = 0
    source: str = "<references>"

    @property
    def rejected(self) -> int:
        return len(self.errors)


def _cell_number(text: str, col: str, where: str) -> float | None:
    if text == "":
        return None
    if not _NUMBER.fullmatch(text):
        raise ReferenceFileError(f"{where}: {col} is not a number: {text!r}")
    v = float(text)
    if not math.isfinite(v):
        raise ReferenceFileError(f"{where}: {col} is out of range: {text!r}")
    return v


def _row(cells: list[str], cols: list[str], where: str, line: int) -> Reference:
    if len(cells) != len(cols):
        raise ReferenceFileError(f"{where}: {len(cells)} cells, the header has {len(cols)}")
    v = dict(zip(cols, (c.strip() for c in cells), strict=True))
    kind = v["kind"].lower()
    if kind not in KINDS:
        raise ReferenceFileError(f"{where}: unknown kind {v['kind']!r} (kinds: "
                                 f"{', '.join(KINDS)})")
    chain = _cell_number(v["chainage_m"], "chainage_m", where)
    if chain is None:
        raise ReferenceFileError(f"{where}: chainage_m is empty")
    end = _cell_number(v.get("end_chainage_m", ""), "end_chainage_m", where)
    t = _cell_number(v.get("time_s", ""), "time_s", where)
    if t is not None and t < 0:
        raise ReferenceFileError(f"{where}: time_s must not be negative, not {t:g}")
    sample = None
    if v.get("sample", ""):
        if not _INTEGER.fullmatch(v["sample"]):
            raise ReferenceFileError(f"{where}: sample is not a non-negative integer: "
                                     f"{v['sample']!r}")
        sample = int(v["sample"])
    angle = _cell_number(v.get("angle_deg", ""), "angle_deg", where)
    direction = _cell_number(v.get("direction_deg", ""), "direction_deg", where)
    if kind != "bend" and (angle is not None or direction is not None or end is not None):
        raise ReferenceFileError(f"{where}: angle_deg, direction_deg and end_chainage_m are "
                                 f"for bends only, not for a {kind}")
    if end is not None and not end > chain:
        raise ReferenceFileError(f"{where}: end_chainage_m {end:g} is not after chainage_m "
                                 f"{chain:g}")
    if angle is not None and not 0 < angle <= 180:
        raise ReferenceFileError(f"{where}: angle_deg must be in (0, 180], not {angle:g}")
    if direction is not None and not 0 <= direction < 360:
        raise ReferenceFileError(f"{where}: direction_deg must be in [0, 360), not "
                                 f"{direction:g}")
    xyz = [_cell_number(v.get(c, ""), c, where) for c in _XYZ]
    if any(x is None for x in xyz) and not all(x is None for x in xyz):
        raise ReferenceFileError(f"{where}: x_m, y_m and z_m go together (a surveyed "
                                 "position), not one without the others")
    return Reference(kind=kind, chainage_m=chain, end_chainage_m=end, time_s=t,
                     sample=sample, angle_deg=angle, direction_deg=direction,
                     name=v.get("name", ""), line=line,
                     xyz_m=None if xyz[0] is None else (xyz[0], xyz[1], xyz[2]))


def _cells(text: str, where: str) -> list[str]:
    try:
        rows = list(csv.reader([text], strict=True))
    except csv.Error as e:
        raise ReferenceFileError(f"{where}: bad CSV quoting ({e})") from None
    return rows[0] if rows else []


def parse_references(text: str, source: str = "<references>", *, strict: bool = True
                     ) -> ReferenceList:
    """Read a reference CSV (docs/alignment.md) from ``text``.

    Blank lines and lines starting with ``#`` are skipped; the first other line is the
    header (column names from :data:`COLUMNS`, any order, ``kind`` and ``chainage_m``
    required); every later line is one reference. Numbers are plain decimals (no NaN,
    no infinity). ``strict``: the first bad row raises; otherwise bad rows are skipped
    and their messages listed in :attr:`ReferenceList.errors`, the good rows being kept
    exactly as read. A bad header always raises.

    Raises:
        ReferenceFileError: ``source:line: message``.
    """
    refs: list[Reference] = []
    errors: list[str] = []
    cols: list[str] | None = None
    rows = 0
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{source}:{n}"
        if cols is None:
            names = [c.strip() for c in _cells(line, where)]
            for c in names:
                if c not in COLUMNS:
                    raise ReferenceFileError(f"{where}: unknown column {c!r} (columns: "
                                             f"{', '.join(COLUMNS)})")
            dup = sorted({c for c in names if names.count(c) > 1})
            if dup:
                raise ReferenceFileError(f"{where}: column {dup[0]!r} appears twice")
            missing = [c for c in _REQUIRED if c not in names]
            if missing:
                raise ReferenceFileError(f"{where}: the header has no {missing[0]!r} column")
            cols = names
            continue
        rows += 1
        try:
            refs.append(_row(_cells(line, where), cols, where, n))
        except ReferenceFileError as e:
            if strict:
                raise
            errors.append(str(e))
    if cols is None:
        raise ReferenceFileError(f"{source}: no header row (columns: {', '.join(COLUMNS)})")
    return ReferenceList(references=tuple(refs), errors=tuple(errors), rows=rows,
                         source=source)


def read_references(path: str | Path, *, strict: bool = True) -> ReferenceList:
    """:func:`parse_references` of a file (UTF-8). Raises :class:`ReferenceFileError`
    (also for an unreadable or non-UTF-8 file, naming it)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ReferenceFileError(f"{p}: not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise ReferenceFileError(f"{p}: {e.strerror or e}") from None
    return parse_references(text, str(p), strict=strict)


def _fmt(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def references_csv(references: Iterable[Reference]) -> str:
    """The CSV text of ``references`` (all :data:`COLUMNS`; floats written exactly, so
    :func:`parse_references` gives the same references back, line numbers aside)."""
    out = [",".join(COLUMNS)]
    for r in references:
        name = r.name
        if any(c in name for c in ',"\r\n') or name != name.strip():
            name = '"' + name.replace('"', '""') + '"'
        xyz = r.xyz_m if r.xyz_m is not None else (None, None, None)
        out.append(",".join([r.kind, _fmt(r.chainage_m), _fmt(r.end_chainage_m),
                             _fmt(r.time_s), _fmt(r.sample), _fmt(r.angle_deg),
                             _fmt(r.direction_deg), name, *(_fmt(x) for x in xyz)]))
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- matching


@dataclass(frozen=True)
class RunEntry:
    """Something the run found that a reference may name: ``kind`` (as in
    :data:`KINDS`), ``start_m``/``end_m`` on the run's distance (equal for a point),
    ``angle_deg``/``direction_deg`` (None if unknown), ``index`` (in the run's own list,
    e.g. the bend list), ``label`` (free text)."""

    kind: str
    start_m: float
    end_m: float
    angle_deg: float | None = None
    direction_deg: float | None = None
    index: int = -1
    label: str = ""

    @property
    def centre_m(self) -> float:
        return 0.5 * (self.start_m + self.end_m)


def _finite_or_none(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def bend_entries(bends: Sequence[Bend], distance_m: np.ndarray | None = None, *,
                 angle: str = "imu") -> list[RunEntry]:
    """The bend list as :class:`RunEntry` objects of kind ``bend``.

    ``distance_m`` (M,): the per-record distance the positions are taken on (the start
    is the distance before the bend's first record, ``distance_m[first - 1]`` or 0, the
    end that of its last record); None: the bend's own ``start_m``/``end_m`` (on the
    distance the bend list was made on).
    ``angle``: ``"imu"`` uses the IMU heading change (``imu_turn_deg``) where it is
    known, else the odometer angle; ``"odometer"`` always ``angle_deg``.

    Raises:
        ValueError: an unknown ``angle`` or a bend outside ``distance_m``.
    """
    if angle not in ("imu", "odometer"):
        raise ValueError(f"angle must be 'imu' or 'odometer', not {angle!r}")
    d = None if distance_m is None else np.asarray(distance_m, dtype=np.float64)
    out = []
    for i, b in enumerate(bends):
        if d is None:
            a, e = float(b.start_m), float(b.end_m)
        else:
            if not 0 <= b.first <= b.last < len(d):
                raise ValueError(f"bend {b.number} (records {b.first}..{b.last}) is outside "
                                 f"the {len(d)} distances given")
            a = float(d[b.first - 1]) if b.first > 0 else 0.0
            e = float(d[b.last])
        ang = b.imu_turn_deg if angle == "imu" and math.isfinite(b.imu_turn_deg) \
            else b.angle_deg
        out.append(RunEntry(kind="bend", start_m=a, end_m=e, angle_deg=_finite_or_none(ang),
                            direction_deg=_finite_or_none(b.direction_deg), index=i,
                            label=str(b.number)))
    return out


def _wrap180(x: np.ndarray) -> np.ndarray:
    return (x + 180.0) % 360.0 - 180.0


def match_sequences(ref_m: np.ndarray, entry_m: np.ndarray, *, tolerance_m: float,
                    ref_kind: Sequence[str] | None = None,
                    entry_kind: Sequence[str] | None = None,
                    ref_angle: np.ndarray | None = None,
                    entry_angle: np.ndarray | None = None,
                    ref_direction: np.ndarray | None = None,
                    entry_direction: np.ndarray | None = None,
                    angle_tolerance_deg: float = 20.0,
                    direction_tolerance_deg: float = 45.0,
                    entry_start_m: np.ndarray | None = None,
                    ref_uses_start: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Monotone one-to-one matching of two position lists (both in increasing order).

    Pairs ``(i, j)`` are strictly increasing in both indices. A pair is feasible when
    the kinds are equal (when given), ``|ref_m[i] - entry_m[j]| <= tolerance_m`` and,
    where both angles are finite, they differ by at most ``angle_tolerance_deg``. The
    total cost (module doc, step 3) is minimised by dynamic programming over the
    (R + 1) x (E + 1) grid, each row vectorised; entries left unmatched cost 2 each.
    NaN angles/directions mean unknown (no constraint, no cost). With
    ``entry_start_m`` and ``ref_uses_start`` (R,) bool, the references so marked
    compare with ``entry_start_m`` instead of ``entry_m`` (bend starts against centres).
    """
    r = np.asarray(ref_m, dtype=np.float64)
    e = np.asarray(entry_m, dtype=np.float64)
    nr, ne = len(r), len(e)
    if nr == 0 or ne == 0:
        return []
    es = e if entry_start_m is None else np.asarray(entry_start_m, dtype=np.float64)
    use_s = np.zeros(nr, bool) if ref_uses_start is None else np.asarray(ref_uses_start,
                                                                          bool)
    codes: dict[str, int] = {}
    rk = np.array([codes.setdefault(k, len(codes)) for k in ref_kind] if ref_kind is not None
                  else np.zeros(nr, int))
    ek = np.array([codes.setdefault(k, len(codes)) for k in entry_kind]
                  if entry_kind is not None else np.zeros(ne, int))
    ra = np.full(nr, np.nan) if ref_angle is None else np.asarray(ref_angle, float)
    ea = np.full(ne, np.nan) if entry_angle is None else np.asarray(entry_angle, float)
    rd = np.full(nr, np.nan) if ref_direction is None else np.asarray(ref_direction, float)
    ed = np.full(ne, np.nan) if entry_direction is None else np.asarray(entry_direction,
                                                                          float)
    g = _GAP
    jj = np.arange(ne + 1, dtype=np.float64)
    prev = g * jj
    horiz = np.zeros((nr + 1, ne + 1), dtype=bool)
    diag = np.zeros((nr + 1, ne + 1), dtype=bool)
    horiz[0, 1:] = True
    with np.errstate(invalid="ignore"):
        for i in range(nr):
            dp = np.abs(r[i] - (es if use_s[i] else e))
            ok = (dp <= tolerance_m) & (ek == rk[i])
            cost = (dp / tolerance_m) ** 2
            da = np.abs(ra[i] - ea)
            known = np.isfinite(da)
            ok &= ~known | (da <= angle_tolerance_deg)
            cost = cost + np.where(known, (np.nan_to_num(da) / angle_tolerance_deg) ** 2,
                                   0.0)
            dd = np.abs(_wrap180(rd[i] - ed))
            cost = cost + np.where(np.isfinite(dd), np.minimum(
                (np.nan_to_num(dd) / direction_tolerance_deg) ** 2, 1.0), 0.0)
            cost = np.where(ok, cost, np.inf)
            via_diag = prev[:-1] + cost
            via_vert = prev[1:] + g
            best = np.minimum(via_diag, via_vert)
            row_e = np.concatenate([[prev[0] + g], best])
            row = np.minimum.accumulate(row_e - g * jj) + g * jj
            # a horizontal step only where it is better by more than the rounding of
            # the shifted accumulate
            horiz[i + 1] = row < row_e - 1e-9 * (1.0 + np.abs(row_e))
            row = np.where(horiz[i + 1], row, row_e)
            diag[i + 1, 1:] = via_diag <= via_vert
            prev = row
    pairs = []
    i, j = nr, ne
    while i > 0 and j > 0:
        if horiz[i, j]:
            j -= 1
        elif diag[i, j]:
            pairs.append((i - 1, j - 1))
            i -= 1
            j -= 1
        else:
            i -= 1
    pairs.reverse()
    return pairs


# --------------------------------------------------------------------------- the map


def _check_positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value) or not value > 0:
        raise ValueError(f"{name} must be a positive number, not {value!r}")
    return float(value)


@dataclass(frozen=True)
class AlignParams:
    """Alignment settings (module doc for their use).

    - ``tolerance_m`` (0.5 m): position gate of a match once the map is through anchors.
    - ``coarse_tolerance_m`` (2.0 m): the gate after the coarse fit.
    - ``max_scale_error`` (0.1): the coarse fit searches scales within ``1 +-`` it.
    - ``angle_tolerance_deg`` (20 deg): angle gate (both angles known).
    - ``direction_tolerance_deg`` (45 deg): scale of the direction's (capped) cost.
    - ``outlier_m`` (0.2 m), ``outlier_rel`` (0.05): an anchor is an outlier when its
      leave-one-out residual exceeds ``outlier_m + outlier_rel x L``, ``L = L1 L2 /
      (L1 + L2)`` for spans L1, L2 on either side (an end anchor: its one span), so
      that a change of scale at the anchor by less than ``outlier_rel`` never makes
      it one.
    - ``flag_scale`` (0.03): spans with ``|scale - 1|`` above it are flagged.
    - ``min_extrapolation_m`` (10 m): beyond the first (last) anchor the map goes on
      with the scale from that anchor to the nearest anchor at least this much chainage
      away (the other end anchor when none is), not with the scale of a short end span
      whose few centimetres of position error would be magnified; 0: the end span's.
    """

    tolerance_m: float = 0.5
    coarse_tolerance_m: float = 2.0
    max_scale_error: float = 0.1
    angle_tolerance_deg: float = 20.0
    direction_tolerance_deg: float = 45.0
    outlier_m: float = 0.2
    outlier_rel: float = 0.05
    flag_scale: float = 0.03
    min_extrapolation_m: float = 10.0

    def __post_init__(self) -> None:
        for name in ("tolerance_m", "coarse_tolerance_m", "angle_tolerance_deg",
                     "direction_tolerance_deg", "outlier_m", "flag_scale"):
            _check_positive(name, getattr(self, name))
        if isinstance(self.min_extrapolation_m, bool) or not isinstance(
                self.min_extrapolation_m, int | float) or not self.min_extrapolation_m >= 0 \
                or not math.isfinite(self.min_extrapolation_m):
            raise ValueError(f"min_extrapolation_m must be a non-negative number, not "
                             f"{self.min_extrapolation_m!r}")
        for name in ("max_scale_error", "outlier_rel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < 1:
                raise ValueError(f"{name} must be in [0, 1), not {v!r}")
        if self.coarse_tolerance_m < self.tolerance_m:
            raise ValueError(f"coarse_tolerance_m ({self.coarse_tolerance_m:g}) must not be "
                             f"below tolerance_m ({self.tolerance_m:g})")


@dataclass(frozen=True)
class Anchor:
    """A point of the map: ``reference`` (index into :attr:`Alignment.references`),
    its ``kind``, ``run_m`` (run distance), ``chainage_m`` (the reference's matched
    chainage, :attr:`Reference.position_m`), ``via`` (``"time"``, ``"sample"`` or
    ``"match"``), ``entry`` (index into :attr:`Alignment.entries` for a match, else
    None) and ``loo_m``: the leave-one-out residual, the map through the other
    anchors at ``run_m`` minus ``chainage_m`` (None with fewer than 3 anchors)."""

    reference: int
    kind: str
    run_m: float
    chainage_m: float
    via: str
    entry: int | None = None
    loo_m: float | None = None


@dataclass(frozen=True)
class Span:
    """The map between two consecutive anchors: chainage ``start_chainage_m`` ..
    ``end_chainage_m`` for run distance ``start_run_m`` .. ``end_run_m``; ``scale``:
    chainage per run metre; ``flagged``: ``|scale - 1|`` above ``flag_scale``."""

    start_chainage_m: float
    end_chainage_m: float
    start_run_m: float
    end_run_m: float
    scale: float
    flagged: bool

    @property
    def length_m(self) -> float:
        return self.end_chainage_m - self.start_chainage_m


def _map(x: np.ndarray, xa: np.ndarray, ya: np.ndarray, min_span_m: float = 0.0
         ) -> np.ndarray:
    """Piecewise-linear through (xa, ya) (xa, ya strictly increasing, >= 1 point),
    extended beyond each end with the scale from that end anchor to the nearest anchor
    at least ``min_span_m`` of chainage away (the other end anchor if none is; scale 1
    for a single point)."""
    x = np.asarray(x, dtype=np.float64)
    n = len(xa)
    if n == 1:
        return x + (ya[0] - xa[0])
    y = np.interp(x, xa, ya)
    lo = min(int(np.searchsorted(ya, ya[0] + min_span_m, side="left")), n - 1)
    hi = max(int(np.searchsorted(ya, ya[-1] - min_span_m, side="right")) - 1, 0)
    lo, hi = max(lo, 1), min(hi, n - 2)
    s0 = (ya[lo] - ya[0]) / (xa[lo] - xa[0])
    s1 = (ya[-1] - ya[hi]) / (xa[-1] - xa[hi])
    with np.errstate(invalid="ignore"):
        y = np.where(x < xa[0], ya[0] + (x - xa[0]) * s0, y)
        return np.where(x > xa[-1], ya[-1] + (x - xa[-1]) * s1, y)


def _increasing_subset(x: np.ndarray, y: np.ndarray, weight: np.ndarray | None = None
                       ) -> np.ndarray:
    """Indices, in increasing ``y``, of the subset strictly increasing in both ``x`` and
    ``y`` of largest total ``weight`` (default 1 each; ties: the earliest found)."""
    n = len(x)
    if n == 0:
        return np.zeros(0, int)
    w = np.ones(n) if weight is None else np.asarray(weight, dtype=np.float64)
    order = np.lexsort((x, y))
    xs, ys, ws = x[order], y[order], w[order]
    best = np.zeros(n)
    parent = np.full(n, -1)
    for k in range(n):
        prior = (xs[:k] < xs[k]) & (ys[:k] < ys[k])
        if prior.any():
            j = int(np.argmax(np.where(prior, best[:k], -np.inf)))
            best[k] = best[j] + ws[k]
            parent[k] = j
        else:
            best[k] = ws[k]
    k = int(np.argmax(best))
    out = []
    while k >= 0:
        out.append(order[k])
        k = parent[k]
    return np.array(out[::-1], dtype=int)


def _loo(xa: np.ndarray, ya: np.ndarray, min_span_m: float) -> np.ndarray:
    """Leave-one-out residuals: the map through the other anchors at xa[k] minus ya[k]
    (NaN with fewer than 3 anchors)."""
    n = len(xa)
    out = np.full(n, np.nan)
    if n < 3:
        return out
    for k in range(n):
        keep = np.arange(n) != k
        out[k] = float(_map(np.array([xa[k]]), xa[keep], ya[keep], min_span_m)[0]) - ya[k]
    return out


def _vote(c: np.ndarray, x: np.ndarray, params: AlignParams,
          fixed: tuple[float, float] | None) -> tuple[float, float]:
    """Coarse ``chainage ~ scale x run + offset`` from candidate pairs (chainage ``c``,
    run position ``x``, both (P,), P >= 1): the scale in ``1 +- max_scale_error`` (steps
    of ``coarse_tolerance_m`` over the run's extent) and offset with the most pairs in a
    window of two ``coarse_tolerance_m`` bins of ``c - scale x``; ties go to the scale
    nearest 1; the offset is the median of the pairs in the window. ``fixed`` (run,
    chainage): a direct anchor the line passes through (the offset follows the scale;
    pairs within ``coarse_tolerance_m`` counted)."""
    tol = params.coarse_tolerance_m
    pts = np.concatenate([x, [fixed[0]]]) if fixed is not None else x
    ext = float(np.ptp(pts))
    if params.max_scale_error == 0 or ext == 0:
        scales = np.array([1.0])
    else:
        n = min(math.ceil(params.max_scale_error * ext / tol), 2000)
        scales = 1.0 + np.linspace(-params.max_scale_error, params.max_scale_error,
                                   2 * n + 1)
    best: tuple[int, float, float] | None = None  # (count, scale, offset or bin origin)
    best_bin = 0
    for s in scales[np.argsort(np.abs(scales - 1.0), kind="stable")]:
        if fixed is not None:
            off = fixed[1] - s * fixed[0]
            count = int(np.count_nonzero(np.abs(c - (s * x + off)) <= tol))
            if best is None or count > best[0]:
                best = (count, float(s), float(off))
            continue
        v = c - s * x
        lo = float(v.min())
        h = np.bincount(((v - lo) / tol).astype(np.int64))
        w = h[:-1] + h[1:] if len(h) > 1 else h
        k = int(np.argmax(w))
        if best is None or int(w[k]) > best[0]:
            best, best_bin = (int(w[k]), float(s), lo), k
    assert best is not None
    if fixed is not None:
        return best[1], best[2]
    v = c - best[1] * x
    b = ((v - best[2]) / tol).astype(np.int64)
    return best[1], float(np.median(v[(b == best_bin) | (b == best_bin + 1)]))


@dataclass(frozen=True)
class Alignment:
    """The result of :func:`align`.

    - ``references``: as given (file order); per reference (same order):
      ``status`` (``"anchor"``; ``"unmatched"``: no locator, or none of the run's
      entries matched; ``"outside"``: ``time_s`` outside the run's time span;
      ``"not_in_run"``: ``sample`` is no record of the run; ``"inconsistent"``:
      located, but out of order with the other anchors; ``"outlier"``: dropped by
      the leave-one-out test), ``run_m`` (run distance where it was located or
      matched, NaN if not), ``before_m`` (``run_m - chainage``; NaN if not located),
      ``after_m`` (``apply(run_m) - chainage``: 0 at anchors up to rounding; NaN if not
      located), ``loo_m`` (leave-one-out residual of anchors, NaN otherwise), ``entry``
      (matched entry index or -1). Chainage means :attr:`Reference.position_m`.
    - ``entries``: the run entries offered; ``unmatched_entries``: their indices left
      without a reference.
    - ``anchors`` (by chainage), ``spans`` (between consecutive anchors).
    - ``iterations``: passes of steps 3-4; ``params``.
    """

    references: tuple[Reference, ...]
    entries: tuple[RunEntry, ...]
    anchors: tuple[Anchor, ...]
    spans: tuple[Span, ...]
    status: tuple[str, ...]
    run_m: np.ndarray
    before_m: np.ndarray
    after_m: np.ndarray
    loo_m: np.ndarray
    entry: np.ndarray
    unmatched_entries: tuple[int, ...]
    iterations: int
    params: AlignParams = field(default_factory=AlignParams)

    @property
    def anchor_run_m(self) -> np.ndarray:
        return np.array([a.run_m for a in self.anchors], dtype=np.float64)

    @property
    def anchor_chainage_m(self) -> np.ndarray:
        return np.array([a.chainage_m for a in self.anchors], dtype=np.float64)

    @property
    def matched(self) -> list[tuple[int, int]]:
        """(reference, entry) index pairs of the matched anchors."""
        return [(a.reference, a.entry) for a in self.anchors if a.entry is not None]

    def centreline_anchors(self) -> list[tuple[float, float, float, float]]:
        """(chainage, x, y, z) of every anchor whose reference has a surveyed position
        (``xyz_m``), in chainage order: the points the centreline is held at, on the
        aligned distance (where the map puts the reference at its chainage)."""
        out = []
        for a in self.anchors:
            xyz = self.references[a.reference].xyz_m
            if xyz is not None:
                out.append((float(a.chainage_m), *map(float, xyz)))
        return sorted(out)

    @property
    def unmatched_references(self) -> list[int]:
        """References that are not anchors."""
        return [i for i, s in enumerate(self.status) if s != "anchor"]

    @property
    def flagged_spans(self) -> list[int]:
        return [k for k, s in enumerate(self.spans) if s.flagged]

    def apply(self, distance_m: np.ndarray | float) -> np.ndarray:
        """Chainage of any run distances (same distance the alignment was made on):
        the monotone piecewise-linear map through the anchors, extended beyond the
        first and last anchor with the nearest span's scale (one anchor: offset only).
        NaN stays NaN."""
        return _map(np.asarray(distance_m, dtype=np.float64), self.anchor_run_m,
                    self.anchor_chainage_m, self.params.min_extrapolation_m)

    def to_dict(self) -> dict:
        """JSON-ready summary: counts, anchors, spans, per-reference rows, unmatched
        entries (None for NaN)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        counts: dict[str, int] = {}
        for s in self.status:
            counts[s] = counts.get(s, 0) + 1
        scales = [s.scale for s in self.spans]
        return {
            "references": len(self.references),
            "anchors": len(self.anchors),
            "status_counts": dict(sorted(counts.items())),
            "entries": len(self.entries),
            "matched_entries": len(self.matched),
            "unmatched_entries": [int(j) for j in self.unmatched_entries],
            "unmatched_references": self.unmatched_references,
            "extrapolation": ("offset only (one anchor)" if len(self.anchors) == 1 else
                              "nearest span's scale beyond the first and last anchor"),
            "scale_min": min(scales) if scales else None,
            "scale_max": max(scales) if scales else None,
            "flagged_spans": self.flagged_spans,
            "max_abs_loo_m": (float(np.nanmax(np.abs(self.loo_m)))
                              if np.isfinite(self.loo_m).any() else None),
            "iterations": self.iterations,
            "params": dict(self.params.__dict__),
            "anchor_list": [{"reference": a.reference, "kind": a.kind, "run_m": a.run_m,
                             "chainage_m": a.chainage_m, "via": a.via, "entry": a.entry,
                             "loo_m": a.loo_m} for a in self.anchors],
            "spans": [{"start_chainage_m": s.start_chainage_m,
                       "end_chainage_m": s.end_chainage_m, "start_run_m": s.start_run_m,
                       "end_run_m": s.end_run_m, "scale": s.scale, "flagged": s.flagged}
                      for s in self.spans],
            "reference_rows": [
                {**r.to_dict(), "status": self.status[i], "run_m": num(self.run_m[i]),
                 "before_m": num(self.before_m[i]), "after_m": num(self.after_m[i]),
                 "loo_m": num(self.loo_m[i]),
                 "entry": int(self.entry[i]) if self.entry[i] >= 0 else None}
                for i, r in enumerate(self.references)],
        }

    #: Columns of :meth:`write_csv`.
    CSV_COLUMNS = ("reference", "line", "kind", "name", "chainage_m", "end_chainage_m",
                   "time_s", "sample", "status", "via", "entry", "run_m", "before_m",
                   "after_m", "loo_m")

    def write_csv(self, path: str | Path) -> Path:
        """One row per reference (columns :attr:`CSV_COLUMNS`; metres; empty cells for
        None/NaN; ``via`` of anchors only)."""
        via = {a.reference: a.via for a in self.anchors}
        rows = []
        for i, r in enumerate(self.references):
            rows.append([i, r.line, r.kind, r.name, r.chainage_m, r.end_chainage_m,
                         r.time_s, r.sample, self.status[i], via.get(i),
                         int(self.entry[i]) if self.entry[i] >= 0 else None,
                         self.run_m[i], self.before_m[i], self.after_m[i], self.loo_m[i]])
        return _write_table(path, self.CSV_COLUMNS, rows)

    SPAN_COLUMNS = ("span", "start_chainage_m", "end_chainage_m", "start_run_m",
                    "end_run_m", "scale", "flagged")

    def write_spans_csv(self, path: str | Path) -> Path:
        """One row per span (columns :attr:`SPAN_COLUMNS`; ``flagged`` 0/1)."""
        rows = [[k, s.start_chainage_m, s.end_chainage_m, s.start_run_m, s.end_run_m,
                 s.scale, int(s.flagged)] for k, s in enumerate(self.spans)]
        return _write_table(path, self.SPAN_COLUMNS, rows)

    def write_json(self, path: str | Path) -> Path:
        """:meth:`to_dict` as JSON."""
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return p


def _cell(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float | np.floating):
        return f"{float(v):.9g}" if math.isfinite(v) else ""
    if isinstance(v, str):
        if any(c in v for c in ',"\r\n'):
            return '"' + v.replace('"', '""') + '"'
        return v
    return str(v)


def _write_table(path: str | Path, columns: Sequence[str], rows: Iterable[Sequence]) -> Path:
    p = Path(path)
    lines = [",".join(columns)] + [",".join(_cell(v) for v in row) for row in rows]
    p.write_text("\n".join(lines) + "\n")
    return p


def _opt(values: Iterable[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def _located(refs: Sequence[Reference], t: np.ndarray | None, d: np.ndarray | None,
             sidx: np.ndarray | None) -> tuple[list[str], np.ndarray, dict[int, str]]:
    """Status, run position and locator of every reference located by time or sample."""
    n = len(refs)
    status = ["unmatched"] * n
    run_m = np.full(n, np.nan)
    via: dict[int, str] = {}
    for i, r in enumerate(refs):
        if r.time_s is not None:
            if t is None or d is None:
                raise ValueError(f"reference {i} ({r.kind}, line {r.line}) is located by "
                                 "time_s: pass time_s and distance_m")
            if t[0] <= r.time_s <= t[-1]:
                run_m[i] = float(np.interp(r.time_s, t, d))
                via[i] = "time"
            else:
                status[i] = "outside"
        elif r.sample is not None:
            if sidx is None or d is None:
                raise ValueError(f"reference {i} ({r.kind}, line {r.line}) is located by "
                                 "sample: pass time_s, distance_m and sample_index")
            k = int(np.searchsorted(sidx, r.sample))
            if k < len(sidx) and sidx[k] == r.sample:
                run_m[i] = float(d[k])
                via[i] = "sample"
            else:
                status[i] = "not_in_run"
    return status, run_m, via


def _check_arrays(time_s: np.ndarray | None, distance_m: np.ndarray | None,
                  sample_index: np.ndarray | None
                  ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    if time_s is None and distance_m is None:
        if sample_index is not None:
            raise ValueError("sample_index needs time_s and distance_m")
        return None, None, None
    if time_s is None or distance_m is None:
        raise ValueError("time_s and distance_m must be given together")
    t = np.asarray(time_s, dtype=np.float64)
    d = np.asarray(distance_m, dtype=np.float64)
    if t.ndim != 1 or t.shape != d.shape or not len(t):
        raise ValueError(f"time_s and distance_m must be non-empty and of one length, not "
                         f"shapes {t.shape} and {d.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(d))):
        raise ValueError("time_s and distance_m must be finite")
    if np.any(np.diff(t) < 0):
        raise ValueError("time_s must not decrease")
    sidx = None
    if sample_index is not None:
        sidx = np.asarray(sample_index, dtype=np.int64)
        if sidx.shape != t.shape or np.any(np.diff(sidx) <= 0):
            raise ValueError("sample_index must be increasing, one per distance")
    return t, d, sidx


def align(
    references: Sequence[Reference] | ReferenceList,
    *,
    time_s: np.ndarray | None = None,
    distance_m: np.ndarray | None = None,
    sample_index: np.ndarray | None = None,
    entries: Sequence[RunEntry] = (),
    params: AlignParams | None = None,
) -> Alignment:
    """Align a run to ``references`` (module doc).

    Args:
        references: the reference list (any order).
        time_s, distance_m: (M,) per-record time since arm (non-decreasing) and the run
            distance to align; needed for references with ``time_s`` or ``sample``.
        sample_index: (M,) increasing ``sample_index`` of the records (for ``sample``).
        entries: what the run found (:func:`bend_entries`), positions on the same
            distance as ``distance_m``.
        params: :class:`AlignParams`.

    Raises:
        ValueError: bad arrays, a reference whose locator has no data, or no reference
        could be used (the message counts why).
    """
    p = params or AlignParams()
    refs = tuple(references.references if isinstance(references, ReferenceList)
                 else references)
    ents = tuple(entries)
    n = len(refs)
    if n == 0:
        raise ValueError("no reference given")
    t, d, sidx = _check_arrays(time_s, distance_m, sample_index)
    status, run_m, via = _located(refs, t, d, sidx)
    chain = np.array([r.position_m for r in refs], dtype=np.float64)
    # direct anchors in a consistent order
    di = np.array(sorted(via), dtype=int)
    direct = set(di[_increasing_subset(run_m[di], chain[di])].tolist()) if len(di) else set()
    # references matched against the run's entries, in chainage order
    mi = np.array(sorted((i for i, r in enumerate(refs) if r.time_s is None
                          and r.sample is None), key=lambda i: (chain[i], i)), dtype=int)
    row_of = {int(i): k for k, i in enumerate(mi)}
    uses_start = np.array([refs[i].end_chainage_m is None for i in mi], dtype=bool)
    e_order = np.argsort([e.centre_m for e in ents], kind="stable")
    e_centre = np.array([ents[j].centre_m for j in e_order], dtype=np.float64)
    e_start = np.array([ents[j].start_m for j in e_order], dtype=np.float64)
    e_angle = _opt(ents[j].angle_deg for j in e_order)
    e_dir = _opt(ents[j].direction_deg for j in e_order)
    e_kind = [ents[j].kind for j in e_order]
    r_angle = _opt(refs[i].angle_deg for i in mi)
    r_dir = _opt(refs[i].direction_deg for i in mi)
    r_kind = [refs[i].kind for i in mi]

    def entry_run(i: int, j_sorted: int) -> float:
        """Run position of sorted entry ``j_sorted`` as reference ``i`` names it."""
        return float(e_start[j_sorted] if uses_start[row_of[i]] else e_centre[j_sorted])

    # coarse map: chainage of run positions
    dx = np.sort(run_m[sorted(direct)]) if direct else np.zeros(0)
    dy = np.sort(chain[sorted(direct)]) if direct else np.zeros(0)
    fn = None
    if len(dx) >= 2:
        fn = (dx, dy)
    elif len(mi) and len(ents):
        kind_ok = np.array(r_kind, dtype=object)[:, None] == np.array(e_kind, dtype=object)
        with np.errstate(invalid="ignore"):
            da = np.abs(r_angle[:, None] - e_angle[None, :])
        feasible = kind_ok & ~(da > p.angle_tolerance_deg)
        # the coarse fit needs no more than a few hundred references: take them evenly
        if len(mi) > _VOTE_REFS:
            sub = np.zeros(len(mi), bool)
            sub[np.linspace(0, len(mi) - 1, _VOTE_REFS).round().astype(int)] = True
            feasible &= sub[:, None]
        ii, jj = np.nonzero(feasible)
        if len(ii):
            x = np.where(uses_start[ii], e_start[jj], e_centre[jj])
            s, o = _vote(chain[mi][ii], x, p,
                         (float(dx[0]), float(dy[0])) if len(dx) else None)
            fn = (np.array([0.0, 1.0]), np.array([o, s + o]))
    if fn is None and len(dx) == 1:
        fn = (dx, dy)
    matched: dict[int, int] = {}  # reference -> sorted entry
    outliers: set[int] = set()
    inconsistent: set[int] = set()
    ids: list[int] = sorted(direct, key=lambda i: chain[i])
    ax, ay = run_m[ids], chain[ids]
    iterations = 0
    while fn is not None and iterations < 8:
        iterations += 1
        tol = p.coarse_tolerance_m if iterations == 1 else p.tolerance_m
        outliers = set()  # judged afresh on every pass, against the new map
        rows = np.arange(len(mi))
        new: dict[int, int] = {}
        if len(rows) and len(ents):
            pairs = match_sequences(
                chain[mi[rows]], _map(e_centre, *fn, p.min_extrapolation_m),
                tolerance_m=tol, entry_start_m=_map(e_start, *fn, p.min_extrapolation_m),
                ref_uses_start=uses_start[rows],
                ref_kind=[r_kind[k] for k in rows], entry_kind=e_kind,
                ref_angle=r_angle[rows], entry_angle=e_angle, ref_direction=r_dir[rows],
                entry_direction=e_dir, angle_tolerance_deg=p.angle_tolerance_deg,
                direction_tolerance_deg=p.direction_tolerance_deg)
            new = {int(mi[rows[a]]): b for a, b in pairs}
        cand = sorted(direct - outliers) + sorted(new)
        cx = np.array([run_m[i] if i in direct else entry_run(i, new[i]) for i in cand])
        cy = chain[cand]
        wt = np.array([len(cand) + 1.0 if i in direct else 1.0 for i in cand])
        keep = _increasing_subset(cx, cy, wt) if cand else np.zeros(0, int)
        inconsistent = set(cand) - {cand[k] for k in keep}
        ids = [cand[k] for k in keep]
        ax, ay = cx[keep], cy[keep]
        while len(ids) >= 3:
            loo = _loo(ax, ay, p.min_extrapolation_m)
            # the residual a scale change of outlier_rel at the anchor would give
            gaps = np.diff(ay)
            span = np.empty(len(ids))
            span[1:-1] = gaps[:-1] * gaps[1:] / (gaps[:-1] + gaps[1:])
            span[0], span[-1] = gaps[0], gaps[-1]
            excess = np.abs(loo) - (p.outlier_m + p.outlier_rel * span)
            k = int(np.argmax(excess))
            if not excess[k] > 0:
                break
            outliers.add(ids[k])
            del ids[k]
            ax, ay = np.delete(ax, k), np.delete(ay, k)
        new = {i: j for i, j in new.items() if i in set(ids)}
        if not ids:
            break
        fn = (ax, ay)
        if iterations > 1 and new == matched:
            break
        matched = new
    if not ids:
        counts = {s: status.count(s) for s in ("outside", "not_in_run")}
        raise ValueError(
            f"none of the {n} references could be used: {counts['outside']} outside the "
            f"run's time span, {counts['not_in_run']} not among its records, "
            f"{len(outliers) + len(inconsistent) + len(di) - len(direct)} inconsistent or "
            f"outliers, the others unmatched by the run's {len(ents)} entries")
    loo = _loo(ax, ay, p.min_extrapolation_m)
    entry_of = np.full(n, -1)
    anchors = []
    for k, i in enumerate(ids):
        j = int(e_order[matched[i]]) if i in matched else None
        if j is not None:
            run_m[i] = ax[k]
            entry_of[i] = j
        status[i] = "anchor"
        anchors.append(Anchor(reference=i, kind=refs[i].kind, run_m=float(ax[k]),
                              chainage_m=float(ay[k]), via=via.get(i, "match"), entry=j,
                              loo_m=float(loo[k]) if math.isfinite(loo[k]) else None))
    for i in outliers:
        status[i] = "outlier"
    for i in (set(via) - direct) | (inconsistent - set(ids) - outliers):
        status[i] = "inconsistent"
    spans = []
    for a, b in itertools.pairwise(anchors):
        s = (b.chainage_m - a.chainage_m) / (b.run_m - a.run_m)
        spans.append(Span(a.chainage_m, b.chainage_m, a.run_m, b.run_m, float(s),
                          abs(s - 1.0) > p.flag_scale))
    loo_all = np.full(n, np.nan)
    for a in anchors:
        if a.loo_m is not None:
            loo_all[a.reference] = a.loo_m
    used = {a.entry for a in anchors if a.entry is not None}
    return Alignment(
        references=refs, entries=ents, anchors=tuple(anchors), spans=tuple(spans),
        status=tuple(status), run_m=run_m, before_m=run_m - chain,
        after_m=_map(run_m, ax, ay, p.min_extrapolation_m) - chain, loo_m=loo_all,
        entry=entry_of,
        unmatched_entries=tuple(j for j in range(len(ents)) if j not in used),
        iterations=iterations, params=p)


def align_analysis(result: AnalysisResult, references: Sequence[Reference] | ReferenceList,
                   *, distance: str = "robust", params: AlignParams | None = None
                   ) -> Alignment:
    """:func:`align` on an analysis: the records' times and sample indices, its bend list
    (:func:`bend_entries`) and ``distance``: ``"robust"`` (the bend-corrected
    ``result.robust.distance_m``; CntS when the analysis has none) or ``"cnts"``.
    :meth:`Alignment.apply` then takes positions on that distance
    (:func:`analysis_distance`)."""
    d = analysis_distance(result, distance)
    return align(references, time_s=result.distance.time_s, distance_m=d,
                 sample_index=result.distance.sample_index,
                 entries=bend_entries(result.bends, d), params=params)


def analysis_distance(result: AnalysisResult, distance: str = "robust") -> np.ndarray:
    """The per-record distance of ``result`` that :func:`align_analysis` aligns:
    ``"robust"`` (CntS without a robust distance), ``"cnts"`` or ``"chainage"`` (the
    analysis' distance of record, ``result.chainage_m``: creep-corrected where the creep
    scale was measured; the robust distance when the analysis has none). Raises
    ValueError for another name."""
    if distance not in DISTANCES:
        raise ValueError(f"distance must be 'robust', 'cnts' or 'chainage', not {distance!r}")
    if distance == "chainage" and getattr(result, "chainage_m", None) is not None:
        return np.asarray(result.chainage_m, dtype=np.float64)
    if distance in ("robust", "chainage") and result.robust is not None:
        return np.asarray(result.robust.distance_m, dtype=np.float64)
    return np.asarray(result.distance.cnts_m, dtype=np.float64)
