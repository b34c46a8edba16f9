# Ref: paper sec. 2.3.3 "Pipeline Test Circuit" and Table 4 (16 sections: 8 straights and
# Ref:   8 elbows of 45 deg, R = 1.5 x 10 in = 0.381 m; 10 in schedule 40 pipe, OD 273.05 mm,
# Ref:   wall 9.27 mm; mean lap 22.46 m; travelled counter-clockwise from (0, 0)).
# Ref: paper sec. 2.1 eqs. (3)-(6) (elbow centreline as an arc of radius Re) and
# Ref:   eqs. (11)-(12) (the frame carried along the centreline).
# Ref: paper sec. 2.3.3 and sec. 3 (10 in gate valves, 4-6 in branches, flanges).
# Ref: ASME B16.10 (face-to-face of a 10 in class 150 gate valve: 330 mm).
"""Pipelines as sequences of straights and elbows in 3D, with features along them.

A :class:`Pipeline` is a centreline built from straight sections and circular elbows.
Each elbow has an angle, a radius and a bend direction: the direction of its centre of
curvature, as an angle about the pipe axis in the pipeline frame. Features (flanges,
branches, valves, welds) sit at arc-length positions on the centreline.

The pipeline frame ``(T, e1, e2)`` is carried along the centreline by parallel transport
(a rotation-minimising, "Bishop" frame): it does not turn on straights, and in an elbow
it turns about the elbow's binormal only, so it never twists about the axis. At the
start, ``T`` is the start direction, ``e1`` the horizontal left (``z x T``, normalised;
``+y`` if ``T`` is vertical) and ``e2 = T x e1`` (up for a horizontal start). Angles
about the axis (elbow ``direction_deg``, branch ``azimuth_deg``) are counted from ``e1``
towards ``e2``: 0 = left, 90 = up, 180 = right, 270 = down for a horizontal, untwisted
pipe. An elbow with direction 0 on a horizontal pipe is a left turn in plan view.

All geometry functions are vectorised: an array of arc lengths ``s`` (metres from the
start) in, arrays out. On a closed pipeline ``s`` wraps modulo the length (lap after
lap); on an open one, ``s`` outside ``[0, length]`` is an error.

Pipelines load from JSON (schema in ``docs/simulator.md``) with :func:`load_pipeline`,
which also knows the built-in circuits by name (``paper-test-circuit``) and makes random
open lines from ``random:SEED`` or ``random:SEED:LENGTH_M``
(:mod:`odoscope.sim.random_pipeline`). Every mistake
in a pipeline file raises :class:`PipelineError` (a ``ValueError``) with a one-line
message naming the file and the offending entry.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BUILTIN",
    "FEATURE_KINDS",
    "PipeFeature",
    "Pipeline",
    "PipelineError",
    "Section",
    "derive_paper_straights",
    "load_pipeline",
    "paper_test_circuit",
]

SCHEMA = "odoscope-pipeline"
SCHEMA_VERSION = 1
FEATURE_KINDS = ("flange", "branch", "valve", "weld")
CIRCUITS_DIR = Path(__file__).parent / "circuits"
BUILTIN = ("paper-test-circuit",)

#: Table 4 of the paper: mean distance (m) of the 8 straight sections, in travel order.
PAPER_TABLE4_STRAIGHTS = (2.24, 2.10, 4.51, 1.58, 1.62, 2.72, 4.21, 1.13)
PAPER_LAP_M = 22.46
PAPER_ELBOW_RADIUS_M = 1.5 * 10 * 0.0254
PAPER_OD_M = 0.27305
PAPER_WALL_M = 0.00927


class PipelineError(ValueError):
    """A pipeline description that cannot be used. The message is one line, meant to be
    shown to the user as it is."""


@dataclass(frozen=True)
class Section:
    """One section of the centreline: ``kind`` is ``"straight"`` (``length_m``) or
    ``"elbow"`` (``angle_deg``, ``radius_m``, ``direction_deg``: direction of the centre of
    curvature about the axis, pipeline frame). ``name`` is free text."""

    kind: str
    length_m: float = 0.0
    angle_deg: float = 0.0
    radius_m: float = 0.0
    direction_deg: float = 0.0
    name: str = ""

    @property
    def arc_length_m(self) -> float:
        """Centreline length of the section, metres."""
        if self.kind == "elbow":
            return math.radians(self.angle_deg) * self.radius_m
        return self.length_m

    @property
    def curvature(self) -> float:
        """1/R for an elbow, 0 for a straight."""
        return 1.0 / self.radius_m if self.kind == "elbow" else 0.0

    def to_dict(self) -> dict:
        if self.kind == "straight":
            d: dict[str, Any] = {"type": "straight", "length_m": self.length_m}
        else:
            d = {"type": "elbow", "angle_deg": self.angle_deg, "radius_m": self.radius_m,
                 "direction_deg": self.direction_deg}
        if self.name:
            d["name"] = self.name
        return d


@dataclass(frozen=True)
class PipeFeature:
    """A feature on the centreline from ``s_m`` to ``s_m + length_m`` (metres from the
    pipeline start). ``kind`` is one of :data:`FEATURE_KINDS`; ``size_in`` the nominal
    size (branch or valve bore, inches; 0 if unknown); ``azimuth_deg`` the side of the
    pipe it is on (branches: the opening), same convention as elbow directions."""

    kind: str
    s_m: float
    length_m: float = 0.0
    size_in: float = 0.0
    azimuth_deg: float = 0.0
    name: str = ""

    @property
    def end_m(self) -> float:
        return self.s_m + self.length_m

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"kind": self.kind, "s_m": self.s_m}
        if self.length_m:
            d["length_m"] = self.length_m
        if self.size_in:
            d["size_in"] = self.size_in
        if self.azimuth_deg:
            d["azimuth_deg"] = self.azimuth_deg
        if self.name:
            d["name"] = self.name
        return d


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _start_frame(heading_deg: float, elevation_deg: float) -> np.ndarray:
    h, e = math.radians(heading_deg), math.radians(elevation_deg)
    t = np.array([math.cos(e) * math.cos(h), math.cos(e) * math.sin(h), math.sin(e)])
    left = np.cross([0.0, 0.0, 1.0], t)
    e1 = _unit(left) if np.linalg.norm(left) > 1e-12 else np.array([0.0, 1.0, 0.0])
    e2 = np.cross(t, e1)
    return np.vstack([t, e1, e2])


def _rotate(v: np.ndarray, axis: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray
            ) -> np.ndarray:
    """Rodrigues rotation of vectors ``v`` (..., 3) about unit ``axis`` (..., 3)."""
    dot = np.sum(axis * v, axis=-1, keepdims=True)
    return (v * cos_a[..., None] + np.cross(axis, v) * sin_a[..., None]
            + axis * dot * (1.0 - cos_a[..., None]))


@dataclass(eq=False)
class Pipeline:
    """A centreline of straights and elbows with features. See the module docstring for
    the frame conventions. Construct directly or with :meth:`from_dict` /
    :func:`load_pipeline`; the constructor validates and raises :class:`PipelineError`."""

    name: str
    sections: tuple[Section, ...]
    features: tuple[PipeFeature, ...] = ()
    closed: bool = False
    outer_diameter_m: float = 0.0
    wall_thickness_m: float = 0.0
    start_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_heading_deg: float = 0.0
    start_elevation_deg: float = 0.0
    description: str = ""
    closure_tolerance_m: float = 1e-3
    _starts: np.ndarray = field(init=False, repr=False)
    _pos: np.ndarray = field(init=False, repr=False)
    _frames: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.sections = tuple(self.sections)
        self.features = tuple(sorted(self.features, key=lambda f: f.s_m))
        if not self.sections:
            raise PipelineError(f"pipeline {self.name!r}: no sections")
        for i, sec in enumerate(self.sections):
            where = f"pipeline {self.name!r}: sections[{i}]"
            if sec.kind == "straight":
                if not (math.isfinite(sec.length_m) and sec.length_m > 0):
                    raise PipelineError(f"{where}: straight length_m must be > 0, "
                                        f"not {sec.length_m!r}")
            elif sec.kind == "elbow":
                if not (math.isfinite(sec.angle_deg) and 0 < sec.angle_deg <= 180):
                    raise PipelineError(f"{where}: elbow angle_deg must be in (0, 180], "
                                        f"not {sec.angle_deg!r}")
                if not (math.isfinite(sec.radius_m) and sec.radius_m > 0):
                    raise PipelineError(f"{where}: elbow radius_m must be > 0, "
                                        f"not {sec.radius_m!r}")
                if not math.isfinite(sec.direction_deg):
                    raise PipelineError(f"{where}: elbow direction_deg must be finite")
            else:
                raise PipelineError(f"{where}: unknown section type {sec.kind!r} "
                                    "(straight or elbow)")
        if not (self.outer_diameter_m >= 0 and self.wall_thickness_m >= 0):
            raise PipelineError(f"pipeline {self.name!r}: pipe dimensions must not be "
                                "negative")
        if self.outer_diameter_m and 2 * self.wall_thickness_m >= self.outer_diameter_m:
            raise PipelineError(f"pipeline {self.name!r}: wall_thickness_m must be less "
                                "than half the outer diameter")
        self._build()
        length = self.length_m
        for i, f in enumerate(self.features):
            where = f"pipeline {self.name!r}: feature {f.name or i!s} ({f.kind})"
            if f.kind not in FEATURE_KINDS:
                raise PipelineError(f"{where}: unknown kind (one of "
                                    f"{', '.join(FEATURE_KINDS)})")
            if not (math.isfinite(f.s_m) and math.isfinite(f.length_m) and f.length_m >= 0):
                raise PipelineError(f"{where}: s_m and length_m must be finite, "
                                    "length_m >= 0")
            if f.s_m < 0 or f.end_m > length + 1e-9:
                raise PipelineError(f"{where}: s_m {f.s_m:g}..{f.end_m:g} m lies outside "
                                    f"the pipeline (0..{length:g} m)")
        if self.closed:
            gap, turn = self.closure_error()
            if gap > self.closure_tolerance_m:
                raise PipelineError(f"pipeline {self.name!r} is marked closed but its end "
                                    f"is {gap * 1000:.1f} mm from its start")
            if turn > 0.01:
                raise PipelineError(f"pipeline {self.name!r} is marked closed but its end "
                                    f"heading differs from the start by {turn:.3f} deg")

    # ------------------------------------------------------------------ construction

    def _build(self) -> None:
        n = len(self.sections)
        starts = np.zeros(n + 1)
        pos = np.zeros((n + 1, 3))
        frames = np.zeros((n + 1, 3, 3))
        pos[0] = self.start_position_m
        frames[0] = _start_frame(self.start_heading_deg, self.start_elevation_deg)
        for i, sec in enumerate(self.sections):
            t, e1, e2 = frames[i]
            starts[i + 1] = starts[i] + sec.arc_length_m
            if sec.kind == "straight":
                pos[i + 1] = pos[i] + sec.length_m * t
                frames[i + 1] = frames[i]
                continue
            psi = math.radians(sec.direction_deg)
            nrm = math.cos(psi) * e1 + math.sin(psi) * e2
            b = np.cross(t, nrm)
            a = math.radians(sec.angle_deg)
            r = sec.radius_m
            pos[i + 1] = pos[i] + r * math.sin(a) * t + r * (1 - math.cos(a)) * nrm
            c, s = np.array(math.cos(a)), np.array(math.sin(a))
            frames[i + 1] = np.vstack([_rotate(v, b, c, s) for v in (t, e1, e2)])
            # keep the frame exactly orthonormal over long sequences
            q, _ = np.linalg.qr(frames[i + 1].T)
            q *= np.sign(np.sum(q * frames[i + 1].T, axis=0))
            frames[i + 1] = q.T
        self._starts, self._pos, self._frames = starts, pos, frames
        k = np.array([sec.curvature for sec in self.sections])
        self._k = k
        self._psi = np.radians([sec.direction_deg if sec.kind == "elbow" else 0.0
                                for sec in self.sections])
        self._is_elbow = np.array([sec.kind == "elbow" for sec in self.sections])
        # cumulative turning angle (integral of K ds) and its first moment at starts
        lengths = np.diff(starts)
        self._turn = np.concatenate([[0.0], np.cumsum(k * lengths)])
        self._moment = np.concatenate(
            [[0.0], np.cumsum(k * (starts[1:] ** 2 - starts[:-1] ** 2) / 2)])

    # ------------------------------------------------------------------ properties

    @property
    def length_m(self) -> float:
        """Centreline length (one lap of a closed pipeline), metres."""
        return float(self._starts[-1])

    @property
    def section_starts_m(self) -> np.ndarray:
        """Arc length at the start of each section, plus the end (n + 1 values)."""
        return self._starts.copy()

    @property
    def elbows(self) -> list[tuple[int, Section, float, float]]:
        """``(section index, section, start_m, end_m)`` of every elbow, in order."""
        return [(i, sec, float(self._starts[i]), float(self._starts[i + 1]))
                for i, sec in enumerate(self.sections) if sec.kind == "elbow"]

    def closure_error(self) -> tuple[float, float]:
        """(distance end-start in metres, angle between end and start tangents in deg)."""
        gap = float(np.linalg.norm(self._pos[-1] - self._pos[0]))
        cos_t = float(np.clip(np.dot(self._frames[-1, 0], self._frames[0, 0]), -1, 1))
        return gap, math.degrees(math.acos(cos_t))

    # ------------------------------------------------------------------ geometry

    def _wrap(self, s: np.ndarray | float) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        length = self.length_m
        if self.closed:
            w = np.mod(s, length)
            # s exactly at a lap end maps to the end, not the start, of the lap
            return np.where((w == 0) & (s > 0), length, w)
        if np.any(s < -1e-9) or np.any(s > length + 1e-9):
            raise ValueError(f"s outside the open pipeline {self.name!r} "
                             f"(0..{length:g} m)")
        return np.clip(s, 0.0, length)

    def section_index(self, s: np.ndarray | float) -> np.ndarray:
        """Index of the section holding each ``s`` (a section boundary belongs to the
        following section, the end to the last one)."""
        w = self._wrap(s)
        return np.clip(np.searchsorted(self._starts, w, side="right") - 1, 0,
                       len(self.sections) - 1)

    def _local(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        w = self._wrap(s)
        i = np.clip(np.searchsorted(self._starts, w, side="right") - 1, 0,
                    len(self.sections) - 1)
        return i, w - self._starts[i]

    def frame(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray]:
        """``(position, T, e1, e2)`` at ``s``: arrays of shape ``s.shape + (3,)``."""
        i, u = self._local(s)
        f0 = self._frames[i]
        t0, e10, e20 = f0[..., 0, :], f0[..., 1, :], f0[..., 2, :]
        p0 = self._pos[i]
        k = self._k[i]
        psi = self._psi[i]
        nrm = np.cos(psi)[..., None] * e10 + np.sin(psi)[..., None] * e20
        b = np.cross(t0, nrm)
        a = k * u
        ca, sa = np.cos(a), np.sin(a)
        curved = self._is_elbow[i]
        # position: straight p0 + u T; elbow p0 + R sin(a) T + R (1 - cos a) n
        with np.errstate(divide="ignore", invalid="ignore"):
            rad = np.where(curved, 1.0 / np.where(curved, k, 1.0), 0.0)
        along = np.where(curved, rad * sa, u)
        across = np.where(curved, rad * (1.0 - ca), 0.0)
        pos = p0 + along[..., None] * t0 + across[..., None] * nrm
        t = _rotate(t0, b, ca, sa)
        e1 = _rotate(e10, b, ca, sa)
        e2 = _rotate(e20, b, ca, sa)
        return pos, t, e1, e2

    def position(self, s: np.ndarray | float) -> np.ndarray:
        """Centreline position (metres), shape ``s.shape + (3,)``."""
        return self.frame(s)[0]

    def tangent(self, s: np.ndarray | float) -> np.ndarray:
        """Unit tangent, shape ``s.shape + (3,)``."""
        return self.frame(s)[1]

    def curvature(self, s: np.ndarray | float) -> np.ndarray:
        """Centreline curvature K (1/m) at ``s``: 1/R in elbows, 0 on straights."""
        i, _ = self._local(s)
        return self._k[i]

    def bend_direction_deg(self, s: np.ndarray | float) -> np.ndarray:
        """Direction of the centre of curvature about the axis, pipeline frame, degrees
        in [0, 360); NaN on straights."""
        i, _ = self._local(s)
        return np.where(self._is_elbow[i], np.mod(np.degrees(self._psi[i]), 360.0), np.nan)

    def _laps(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(completed laps, section index, offset in section) of run distances ``s``."""
        s = np.asarray(s, dtype=np.float64)
        i, u = self._local(s)
        if not self.closed:
            return np.zeros_like(s), i, u
        laps = np.floor_divide(s, self.length_m)
        laps = np.where((np.mod(s, self.length_m) == 0) & (s > 0), laps - 1, laps)
        return laps, i, u

    def turning_angle(self, s: np.ndarray | float) -> np.ndarray:
        """Integral of K from 0 to ``s`` in radians (continues over laps when closed)."""
        laps, i, u = self._laps(s)
        return laps * self._turn[-1] + self._turn[i] + self._k[i] * u

    def curvature_moment(self, s: np.ndarray | float) -> np.ndarray:
        """Integral of ``K(x) x dx`` from 0 to ``s`` (x in run distance, laps unrolled);
        with :meth:`turning_angle` it gives the K-weighted centre of an interval."""
        laps, i, u = self._laps(s)
        length, m_lap, t_lap = self.length_m, self._moment[-1], self._turn[-1]
        w = self._starts[i] + u
        # lap n (from 0) contributes m_lap + n L t_lap
        prev = laps * m_lap + length * t_lap * laps * (laps - 1) / 2
        inner = self._moment[i] + self._k[i] * (w ** 2 - self._starts[i] ** 2) / 2
        return prev + inner + laps * length * (self._turn[i] + self._k[i] * u)

    # ------------------------------------------------------------------ (de)serialisation

    def to_dict(self) -> dict:
        """The JSON form (see ``docs/simulator.md``)."""
        d: dict[str, Any] = {
            "schema": SCHEMA, "version": SCHEMA_VERSION, "name": self.name,
        }
        if self.description:
            d["description"] = self.description
        d["closed"] = self.closed
        d["pipe"] = {"outer_diameter_m": self.outer_diameter_m,
                     "wall_thickness_m": self.wall_thickness_m}
        d["start"] = {"position_m": list(self.start_position_m),
                      "heading_deg": self.start_heading_deg,
                      "elevation_deg": self.start_elevation_deg}
        d["sections"] = [sec.to_dict() for sec in self.sections]
        d["features"] = [f.to_dict() for f in self.features]
        return d

    def to_json(self) -> str:
        """The JSON text: one line per key, section and feature."""
        d = self.to_dict()
        out = []
        for key, value in d.items():
            if key in ("sections", "features"):
                rows = ",\n".join(f"  {json.dumps(v)}" for v in value)
                out.append(f' "{key}": [\n{rows}\n ]' if value else f' "{key}": []')
            else:
                out.append(f" {json.dumps(key)}: {json.dumps(value)}")
        return "{\n" + ",\n".join(out) + "\n}\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def from_dict(cls, d: Any, source: str = "pipeline") -> Pipeline:
        """Build from the JSON form; every problem raises :class:`PipelineError` whose
        message starts with ``source``."""
        return _parse(d, source)


# ----------------------------------------------------------------------- JSON parsing


def _expect(obj: Any, kind: type | tuple, where: str, what: str) -> Any:
    if isinstance(obj, bool) and kind is not bool:
        raise PipelineError(f"{where}: {what} must be {_kind_name(kind)}, not {obj!r}")
    if not isinstance(obj, kind):
        raise PipelineError(f"{where}: {what} must be {_kind_name(kind)}, not "
                            f"{type(obj).__name__} {obj!r}"[:200])
    return obj


def _kind_name(kind: type | tuple) -> str:
    names = {dict: "an object", list: "a list", str: "a string", bool: "true or false",
             (int, float): "a number"}
    return names.get(kind, str(kind))


def _number(obj: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in obj:
        if default is None:
            raise PipelineError(f"{where}: missing {key!r}")
        return default
    v = _expect(obj[key], (int, float), where, repr(key))
    if not math.isfinite(v):
        raise PipelineError(f"{where}: {key!r} must be finite")
    return float(v)


def _keys(obj: dict, allowed: Sequence[str], where: str) -> None:
    extra = [k for k in obj if k not in allowed]
    if extra:
        raise PipelineError(f"{where}: unknown key {extra[0]!r} (allowed: "
                            f"{', '.join(allowed)})")


def _parse(d: Any, source: str) -> Pipeline:
    _expect(d, dict, source, "the top level")
    _keys(d, ("schema", "version", "name", "description", "closed", "pipe", "start",
              "sections", "features", "closure_tolerance_m"), source)
    if d.get("schema", SCHEMA) != SCHEMA:
        raise PipelineError(f"{source}: schema is {d['schema']!r}, expected {SCHEMA!r}")
    version = d.get("version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise PipelineError(f"{source}: version {version!r}, this reader knows "
                            f"{SCHEMA_VERSION}")
    name = _expect(d.get("name", Path(source).stem), str, source, "'name'")
    closed = _expect(d.get("closed", False), bool, source, "'closed'")
    pipe = _expect(d.get("pipe", {}), dict, source, "'pipe'")
    _keys(pipe, ("outer_diameter_m", "wall_thickness_m"), f"{source}: pipe")
    start = _expect(d.get("start", {}), dict, source, "'start'")
    _keys(start, ("position_m", "heading_deg", "elevation_deg"), f"{source}: start")
    pos = _expect(start.get("position_m", [0.0, 0.0, 0.0]), list, f"{source}: start",
                  "'position_m'")
    if len(pos) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                for x in pos):
        raise PipelineError(f"{source}: start: 'position_m' must be 3 numbers")
    if "sections" not in d:
        raise PipelineError(f"{source}: missing 'sections'")
    raw_sections = _expect(d["sections"], list, source, "'sections'")
    if not raw_sections:
        raise PipelineError(f"{source}: 'sections' is empty")
    sections = []
    for i, rs in enumerate(raw_sections):
        where = f"{source}: sections[{i}]"
        _expect(rs, dict, where, "a section")
        kind = rs.get("type")
        if kind == "straight":
            _keys(rs, ("type", "length_m", "name"), where)
            sections.append(Section("straight", length_m=_number(rs, "length_m", where),
                                    name=str(rs.get("name", ""))))
        elif kind == "elbow":
            _keys(rs, ("type", "angle_deg", "radius_m", "direction_deg", "name"), where)
            sections.append(Section("elbow", angle_deg=_number(rs, "angle_deg", where),
                                    radius_m=_number(rs, "radius_m", where),
                                    direction_deg=_number(rs, "direction_deg", where, 0.0),
                                    name=str(rs.get("name", ""))))
        elif kind is None:
            raise PipelineError(f"{where}: missing 'type' (straight or elbow)")
        else:
            raise PipelineError(f"{where}: unknown type {kind!r} (straight or elbow)")
    starts = np.concatenate([[0.0], np.cumsum([s.arc_length_m for s in sections])])
    features = []
    raw_features = _expect(d.get("features", []), list, source, "'features'")
    for i, rf in enumerate(raw_features):
        where = f"{source}: features[{i}]"
        _expect(rf, dict, where, "a feature")
        _keys(rf, ("kind", "s_m", "section", "offset_m", "length_m", "size_in",
                   "azimuth_deg", "name"), where)
        kind = rf.get("kind")
        if kind not in FEATURE_KINDS:
            raise PipelineError(f"{where}: kind must be one of {', '.join(FEATURE_KINDS)}, "
                                f"not {kind!r}")
        if ("s_m" in rf) == ("section" in rf):
            raise PipelineError(f"{where}: give either 's_m' or 'section' (with "
                                "'offset_m'), not both or neither")
        if "section" in rf:
            k = rf["section"]
            if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(sections):
                raise PipelineError(f"{where}: 'section' must be an index 0.."
                                    f"{len(sections) - 1}, not {k!r}")
            s_m = float(starts[k]) + _number(rf, "offset_m", where, 0.0)
        else:
            if "offset_m" in rf:
                raise PipelineError(f"{where}: 'offset_m' needs 'section'")
            s_m = _number(rf, "s_m", where)
        features.append(PipeFeature(
            kind=kind, s_m=s_m, length_m=_number(rf, "length_m", where, 0.0),
            size_in=_number(rf, "size_in", where, 0.0),
            azimuth_deg=_number(rf, "azimuth_deg", where, 0.0),
            name=str(rf.get("name", ""))))
    try:
        return Pipeline(
            name=name, sections=tuple(sections), features=tuple(features), closed=closed,
            outer_diameter_m=_number(pipe, "outer_diameter_m", f"{source}: pipe", 0.0),
            wall_thickness_m=_number(pipe, "wall_thickness_m", f"{source}: pipe", 0.0),
            start_position_m=tuple(float(x) for x in pos),
            start_heading_deg=_number(start, "heading_deg", f"{source}: start", 0.0),
            start_elevation_deg=_number(start, "elevation_deg", f"{source}: start", 0.0),
            description=str(d.get("description", "")),
            closure_tolerance_m=_number(d, "closure_tolerance_m", source, 1e-3))
    except PipelineError as e:
        msg = str(e)
        prefix = f"pipeline {name!r}"
        raise PipelineError(msg.replace(prefix, source, 1) if msg.startswith(prefix)
                            else f"{source}: {msg}") from None


def load_pipeline(name_or_path: str | Path) -> Pipeline:
    """A built-in pipeline by name (see :data:`BUILTIN`), a random open line
    (``random:SEED`` or ``random:SEED:LENGTH_M``, see
    :func:`odoscope.sim.random_pipeline.random_pipeline`) or a pipeline JSON file.

    Raises :class:`PipelineError` (a ``ValueError``) with a one-line message for an
    unknown name, a bad random spec, a missing or unreadable file, invalid JSON or an
    invalid pipeline.
    """
    key = str(name_or_path)
    if key.startswith("random:"):
        from .random_pipeline import from_spec

        return from_spec(key)
    if key in BUILTIN:
        path = CIRCUITS_DIR / f"{key}.json"
    else:
        path = Path(key)
        if not path.is_file():
            raise PipelineError(f"{key}: no such pipeline file, and not a built-in pipeline "
                                f"({', '.join(BUILTIN)})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PipelineError(f"{key}: cannot read ({e.__class__.__name__}: {e})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise PipelineError(f"{key}: not valid JSON (line {e.lineno}, column {e.colno}: "
                            f"{e.msg})") from None
    return _parse(data, key)


# ----------------------------------------------------------------------- the paper circuit


def derive_paper_straights() -> tuple[float, ...]:
    """The 8 straight lengths of the paper circuit, in metres.

    Table 4's mean distances give the straights to 1 cm, and its elbow rows are not
    exactly the 45 deg arcs of R = 0.381 m (0.2992 m), so as printed the circuit neither
    closes nor sums to 22.46 m with exact elbows. The straights used here are Table 4's,
    corrected by the smallest length-weighted least-squares change (minimise
    ``sum(d_k^2 / L_k)``) that makes the lap exactly 22.46 m and the loop close: with all
    elbows turning left by 45 deg, straight k runs at heading ``45 k`` deg and the eight
    elbow chords cancel, so closure is ``sum(L_k cos 45k) = sum(L_k sin 45k) = 0``.
    The largest change is 81 mm (section 5, 4.51 -> 4.429 m).
    """
    lengths = np.array(PAPER_TABLE4_STRAIGHTS)
    arc = math.radians(45.0) * PAPER_ELBOW_RADIUS_M
    k = np.arange(8) * math.pi / 4
    a = np.vstack([np.ones(8), np.cos(k), np.sin(k)])
    b = np.array([PAPER_LAP_M - 8 * arc, 0.0, 0.0]) - a @ lengths
    w = lengths
    delta = w * (a.T @ np.linalg.solve((a * w) @ a.T, b))
    return tuple(round(float(x), 6) for x in lengths + delta)


def _paper_circuit_built() -> Pipeline:
    """The paper circuit built from :func:`derive_paper_straights` (the shipped JSON is
    this, written by ``python -m odoscope.sim.pipeline``)."""
    straights = derive_paper_straights()
    sections: list[Section] = []
    for i, length in enumerate(straights):
        sections.append(Section("straight", length_m=length, name=f"section {2 * i + 1}"))
        sections.append(Section("elbow", angle_deg=45.0, radius_m=PAPER_ELBOW_RADIUS_M,
                                direction_deg=0.0, name=f"section {2 * i + 2}"))
    starts = np.concatenate([[0.0], np.cumsum([s.arc_length_m for s in sections])])

    def at(section: int, offset: float) -> float:
        """Section numbers as in Table 4 (1..16)."""
        return round(float(starts[section - 1]) + offset, 6)

    features: list[PipeFeature] = []
    # butt welds at both ends of every elbow
    for e in range(8):
        sec = 2 * e + 2
        features.append(PipeFeature("weld", at(sec, 0.0), name=f"weld in {sec}"))
        out = at(sec + 1, 0.0) if sec < 16 else 0.0  # the last one is at the lap start
        features.append(PipeFeature("weld", out, name=f"weld out {sec}"))
    # two 10 in gate valves (330 mm face to face, B16.10 class 150), flanged both sides
    for sec, off, nm in ((3, 0.80, "gate valve 1"), (11, 1.10, "gate valve 2")):
        features.append(PipeFeature("flange", at(sec, off), size_in=10, name=f"{nm} in"))
        features.append(PipeFeature("valve", at(sec, off), length_m=0.33, size_in=10,
                                    name=nm))
        features.append(PipeFeature("flange", at(sec, off + 0.33), size_in=10,
                                    name=f"{nm} out"))
    # flanged joints of the long straights and near the launch point
    for sec, off in ((1, 1.20), (5, 2.20), (9, 0.80), (13, 2.10), (15, 0.55)):
        features.append(PipeFeature("flange", at(sec, off), size_in=10,
                                    name=f"joint in {sec}"))
    # 4 in pumping branches and 6 in bypass tees (opening length = branch bore)
    for sec, off, size, az, nm in ((1, 0.45, 4, 270.0, "pump branch"),
                                   (5, 3.40, 6, 90.0, "bypass 1"),
                                   (7, 0.70, 6, 180.0, "bypass 2"),
                                   (13, 0.90, 6, 90.0, "bypass 3"),
                                   (15, 0.20, 4, 270.0, "pump return")):
        bore = {4: 0.1023, 6: 0.1541}[size]
        features.append(PipeFeature("branch", at(sec, off), length_m=bore, size_in=size,
                                    azimuth_deg=az, name=nm))
    return Pipeline(
        name="paper-test-circuit",
        description=("Test circuit of the paper (sec. 2.3.3, Table 4): 10 in schedule 40, "
                     "8 straights and 8 x 45 deg elbows R 0.381 m, lap 22.46 m, "
                     "counter-clockwise in the xy plane from (0, 0); straights are Table 4's "
                     "adjusted to close the loop; feature positions are plausible, not "
                     "surveyed"),
        sections=tuple(sections), features=tuple(features), closed=True,
        outer_diameter_m=PAPER_OD_M, wall_thickness_m=PAPER_WALL_M)


def paper_test_circuit() -> Pipeline:
    """The paper's test circuit (the shipped ``circuits/paper-test-circuit.json``)."""
    return load_pipeline("paper-test-circuit")


if __name__ == "__main__":
    import sys

    out = Path(sys.argv[1]) if len(sys.argv) > 1 else CIRCUITS_DIR / "paper-test-circuit.json"
    _paper_circuit_built().save(out)
    print(f"wrote {out}")
