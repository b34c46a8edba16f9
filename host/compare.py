"""Run-to-run comparison: two analyses of the same line, their bend lists matched.

Run A's bends are taken as references (start and end on A's distance, angle,
direction) and run B's as run entries, and :func:`odoscope.host.alignment.align`
matches them exactly as it matches an as-built bend list: a coarse scale and offset
found by voting (B's distance may be several percent off A's), a monotone
dynamic-programming match that lets either side have bends the other lacks, the
leave-one-out test against wrong pairs. Its map (B's distance to A's) gives the
distance offsets along the line; per matched pair the comparison lists both positions
(bend centres), the offset ``b_m - a_m``, the leave-one-out residual (B's bend mapped
through the *other* pairs, minus A's: how well the two runs agree locally once the
slow drift between their distances is taken out), and the angle and direction
differences (B minus A; directions wrapped to [-180, 180)).

:func:`compare_command` is the ``odoscope compare A B`` handler: it decodes and
analyses both images and returns an exit code and the text to print.
"""

# Ref: docs/alignment.md ("Run-to-run comparison"; the matcher it shares).
# Ref: docs/analysis.md (the bend list, the bend-corrected distance).

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .alignment import (
    DISTANCES,
    Alignment,
    AlignParams,
    Reference,
    _write_table,
    align,
    analysis_distance,
    bend_entries,
)

if TYPE_CHECKING:
    from .analysis import AnalysisResult
    from .bends import Bend

__all__ = ["BendPair", "Comparison", "add_arguments", "compare", "compare_bends",
           "compare_command"]


@dataclass(frozen=True)
class BendPair:
    """One bend found in both runs: indices ``a``/``b`` into the two bend lists and the
    bends' ``a_number``/``b_number``; ``a_m``/``b_m``: bend centres on each run's
    distance, metres; ``offset_m = b_m - a_m``; ``residual_m``: leave-one-out residual
    (None with fewer than 3 pairs); ``a_angle_deg``/``b_angle_deg`` and
    ``angle_diff_deg`` (B - A); ``a_direction_deg``/``b_direction_deg`` and
    ``direction_diff_deg`` (B - A wrapped to [-180, 180); None where either is
    unknown)."""

    a: int
    b: int
    a_number: int
    b_number: int
    a_m: float
    b_m: float
    offset_m: float
    residual_m: float | None
    a_angle_deg: float | None
    b_angle_deg: float | None
    angle_diff_deg: float | None
    a_direction_deg: float | None
    b_direction_deg: float | None
    direction_diff_deg: float | None


CSV_COLUMNS = ("status", "a_bend", "b_bend", "a_m", "b_m", "offset_m", "residual_m",
               "a_angle_deg", "b_angle_deg", "angle_diff_deg", "a_direction_deg",
               "b_direction_deg", "direction_diff_deg")


def _stats(x: list[float | None]) -> dict | None:
    v = np.array([e for e in x if e is not None], dtype=np.float64)
    if not v.size:
        return None
    return {"mean": float(v.mean()), "mean_abs": float(np.abs(v).mean()),
            "max_abs": float(np.abs(v).max())}


@dataclass(frozen=True)
class Comparison:
    """The comparison of runs A and B.

    ``pairs`` (in A's order), ``only_a``/``only_b``: indices of bends without a partner
    in the other run; ``n_a``/``n_b``: bends in each list; ``alignment``: B's distance
    onto A's (:class:`~odoscope.host.alignment.Alignment`, references = A's bends;
    None when no pair was found); ``a_entries``/``b_entries`` positions as compared
    (start, end, angle, direction of each bend); ``distance``: the distance compared
    (``"robust"``, ``"cnts"`` or ``"given"``)."""

    pairs: tuple[BendPair, ...]
    only_a: tuple[int, ...]
    only_b: tuple[int, ...]
    n_a: int
    n_b: int
    alignment: Alignment | None
    a_bends: tuple[dict, ...]
    b_bends: tuple[dict, ...]
    distance: str = "given"

    def to_dict(self) -> dict:
        """JSON-ready: counts, statistics of offsets and differences, the spans of the
        B-to-A map, every pair and the unmatched bends of each side."""
        def clean(v: object) -> object:
            return None if isinstance(v, float) and not math.isfinite(v) else v

        spans = ([{"start_a_m": s.start_chainage_m, "end_a_m": s.end_chainage_m,
                   "start_b_m": s.start_run_m, "end_b_m": s.end_run_m, "scale": s.scale,
                   "flagged": s.flagged} for s in self.alignment.spans]
                 if self.alignment is not None else [])
        return {
            "distance": self.distance,
            "bends_a": self.n_a, "bends_b": self.n_b, "matched": len(self.pairs),
            "only_a": len(self.only_a), "only_b": len(self.only_b),
            "offset_m": _stats([p.offset_m for p in self.pairs]),
            "residual_m": _stats([p.residual_m for p in self.pairs]),
            "angle_diff_deg": _stats([p.angle_diff_deg for p in self.pairs]),
            "direction_diff_deg": _stats([p.direction_diff_deg for p in self.pairs]),
            "spans": spans,
            "pairs": [{k: clean(v) for k, v in p.__dict__.items()} for p in self.pairs],
            "only_a_bends": [{k: clean(v) for k, v in self.a_bends[i].items()}
                             for i in self.only_a],
            "only_b_bends": [{k: clean(v) for k, v in self.b_bends[j].items()}
                             for j in self.only_b],
        }

    def write_csv(self, path: str | Path) -> Path:
        """One row per matched pair (``status`` ``matched``), then one per bend of A
        only (``only_a``) and of B only (``only_b``); columns :data:`CSV_COLUMNS`
        (bend numbers, metres, degrees; empty cells for None)."""
        rows = []
        for p in self.pairs:
            rows.append(["matched", p.a_number, p.b_number, p.a_m, p.b_m, p.offset_m,
                         p.residual_m, p.a_angle_deg, p.b_angle_deg, p.angle_diff_deg,
                         p.a_direction_deg, p.b_direction_deg, p.direction_diff_deg])
        for i in self.only_a:
            a = self.a_bends[i]
            rows.append(["only_a", a["number"], None, a["centre_m"], None, None, None,
                         a["angle_deg"], None, None, a["direction_deg"], None, None])
        for j in self.only_b:
            b = self.b_bends[j]
            rows.append(["only_b", None, b["number"], None, b["centre_m"], None, None,
                         None, b["angle_deg"], None, None, b["direction_deg"], None])
        return _write_table(path, CSV_COLUMNS, rows)

    def write_json(self, path: str | Path) -> Path:
        """:meth:`to_dict` as JSON."""
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return p

    def text(self) -> str:
        """A few lines for the terminal."""
        d = self.to_dict()
        lines = [f"bends: A {self.n_a}, B {self.n_b}; matched {len(self.pairs)}, only in A "
                 f"{len(self.only_a)}, only in B {len(self.only_b)} ({self.distance} "
                 "distance)"]
        if self.pairs:
            first, last = self.pairs[0], self.pairs[-1]
            lines.append(f"offset B - A: {first.offset_m:+.3f} m at A {first.a_m:.2f} m, "
                         f"{last.offset_m:+.3f} m at A {last.a_m:.2f} m")
            for key, unit, name in (("residual_m", "m", "leave-one-out residual"),
                                    ("angle_diff_deg", "deg", "angle B - A"),
                                    ("direction_diff_deg", "deg", "direction B - A")):
                s = d[key]
                if s is not None:
                    lines.append(f"{name}: mean {s['mean']:+.3f} {unit}, largest "
                                 f"{s['max_abs']:.3f} {unit}")
            flagged = self.alignment.flagged_spans if self.alignment is not None else []
            if flagged:
                lines.append(f"{len(flagged)} span(s) where B's distance runs more than "
                             f"{self.alignment.params.flag_scale:.0%} off A's")
        return "\n".join(lines)


def _bend_rows(bends: Sequence[Bend], entries: Sequence) -> tuple[dict, ...]:
    return tuple({"number": int(b.number), "start_m": e.start_m, "end_m": e.end_m,
                  "centre_m": e.centre_m, "angle_deg": e.angle_deg,
                  "direction_deg": e.direction_deg} for b, e in zip(bends, entries,
                                                                    strict=True))


def compare_bends(bends_a: Sequence[Bend], bends_b: Sequence[Bend], *,
                  distance_a: np.ndarray | None = None, distance_b: np.ndarray | None = None,
                  angle: str = "imu", params: AlignParams | None = None,
                  distance: str = "given") -> Comparison:
    """Compare two bend lists (module doc). ``distance_a``/``distance_b``: per-record
    distances the bends are placed on (None: their own ``start_m``/``end_m``, see
    :func:`odoscope.host.alignment.bend_entries`); ``angle`` as there; ``params``: the
    matcher's settings. Raises ValueError on bad arguments (as ``bend_entries``)."""
    ea = bend_entries(bends_a, distance_a, angle=angle)
    eb = bend_entries(bends_b, distance_b, angle=angle)
    refs = [Reference("bend", e.start_m, end_chainage_m=e.end_m if e.end_m > e.start_m
                      else None, angle_deg=e.angle_deg if e.angle_deg is not None
                      and 0 < e.angle_deg <= 180 else None,
                      direction_deg=e.direction_deg, name=e.label) for e in ea]
    al = None
    if refs and eb:
        try:
            al = align(refs, entries=eb, params=params)
        except ValueError:
            al = None  # nothing in common: every bend is unmatched
    pairs = []
    if al is not None:
        for i, j in sorted(al.matched):
            a, b = ea[i], eb[j]
            ra = al.loo_m[i]
            da = (b.angle_deg - a.angle_deg if a.angle_deg is not None
                  and b.angle_deg is not None else None)
            dd = (float((b.direction_deg - a.direction_deg + 180.0) % 360.0 - 180.0)
                  if a.direction_deg is not None and b.direction_deg is not None else None)
            pairs.append(BendPair(
                a=i, b=j, a_number=int(bends_a[i].number), b_number=int(bends_b[j].number),
                a_m=a.centre_m, b_m=b.centre_m, offset_m=b.centre_m - a.centre_m,
                residual_m=float(ra) if math.isfinite(ra) else None,
                a_angle_deg=a.angle_deg, b_angle_deg=b.angle_deg, angle_diff_deg=da,
                a_direction_deg=a.direction_deg, b_direction_deg=b.direction_deg,
                direction_diff_deg=dd))
    hit_a = {p.a for p in pairs}
    hit_b = {p.b for p in pairs}
    return Comparison(
        pairs=tuple(pairs), only_a=tuple(i for i in range(len(ea)) if i not in hit_a),
        only_b=tuple(j for j in range(len(eb)) if j not in hit_b), n_a=len(ea), n_b=len(eb),
        alignment=al, a_bends=_bend_rows(bends_a, ea), b_bends=_bend_rows(bends_b, eb),
        distance=distance)


def compare(result_a: AnalysisResult, result_b: AnalysisResult, *,
            distance: str = "chainage", params: AlignParams | None = None) -> Comparison:
    """Compare two analyses' bend lists on ``distance`` (``"chainage"``: each analysis'
    distance of record, creep-corrected where it could be; ``"robust"``: the
    bend-corrected distance, CntS where an analysis has none; ``"cnts"``), see
    :func:`compare_bends`."""
    da = analysis_distance(result_a, distance)
    db = analysis_distance(result_b, distance)
    return compare_bends(result_a.bends, result_b.bends, distance_a=da, distance_b=db,
                         params=params, distance=distance)


def _analyse(path: Path):
    from .analysis import analyze
    from .reader import read_image

    image = read_image(path)
    if image.header is None:
        raise ValueError(f"{path}: the session has no intact session header, so the "
                         "calibration is unknown")
    if len(image.records) == 0:
        raise ValueError(f"{path}: no record to analyse")
    return analyze(image, None, None, plots=False)


def compare_command(a: str | Path, b: str | Path, out_dir: str | Path | None = None, *,
                    distance: str = "chainage") -> tuple[int, str]:
    """``odoscope compare A B [-o DIR] [--distance chainage|robust|cnts]``: decode and analyse
    both images (no truth), compare their bend lists, write ``compare.csv`` and
    ``compare.json`` to ``out_dir`` (created) when given.

    Returns (exit code, text): 0 and the summary when at least one bend matched; 1 and
    the summary when none did; 2 and a one-line ``odoscope: error: ...`` for a missing
    or unreadable image or a bad option.
    """
    from .format import FormatError

    try:
        if distance not in DISTANCES:
            raise ValueError(f"--distance must be chainage, robust or cnts, not {distance!r}")
        pa, pb = Path(a), Path(b)
        for p in (pa, pb):
            if not p.is_file():
                raise ValueError(f"{p}: no such image")
        ra, rb = _analyse(pa), _analyse(pb)
        cmp = compare(ra, rb, distance=distance)
        lines = [f"A: {pa}", f"B: {pb}", cmp.text()]
        if out_dir is not None:
            out = Path(out_dir)
            out.mkdir(parents=True, exist_ok=True)
            files = [cmp.write_csv(out / "compare.csv"), cmp.write_json(out / "compare.json")]
            lines.append(f"wrote {out}/: " + ", ".join(f.name for f in files))
    except (FormatError, ValueError) as e:
        return 2, f"odoscope: error: {e}"
    except OSError as e:
        return 2, f"odoscope: error: {e.filename or ''}: {e.strerror or e}"
    return (0 if cmp.pairs else 1), "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of ``odoscope compare`` (``a``, ``b``, ``-o/--output``,
    ``--distance``), added to ``parser``, which is returned."""
    parser.add_argument("a", type=Path, help="image of run A (its bends are the reference)")
    parser.add_argument("b", type=Path, help="image of run B")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="folder for compare.csv and compare.json (default: none)")
    parser.add_argument("--distance", choices=DISTANCES, default="chainage",
                        help="distance the bends are placed on: chainage (each analysis' "
                             "distance of record, creep-corrected; default), robust "
                             "(bend-corrected) or cnts")
    return parser


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m odoscope.host.compare A B [-o DIR] [--distance chainage|robust|cnts]``."""
    a = add_arguments(argparse.ArgumentParser(
        prog="odoscope compare",
        description="compare the bend lists of two runs of one line")).parse_args(argv)
    code, text = compare_command(a.a, a.b, a.output, distance=a.distance)
    print(text, file=sys.stderr if code == 2 else sys.stdout)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
