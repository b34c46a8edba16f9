# Ref: ASME B36.10M (welded and seamless wrought steel pipe: outside diameters of NPS 2-24
# Ref:   and schedule 40 wall thicknesses, in inches).
# Ref: ASME B16.9 (buttwelding fittings: long-radius elbows of centre-to-end 1.5 x NPS,
# Ref:   the 45 and 90 deg elbows; welded to the pipe at both ends).
# Ref: ASME B16.10 (face-to-face of class 150 gate valves, NPS 2-24).
# Ref: paper sec. 2.3.3 (the 10 in schedule 40 test circuit, 10 in gate valves, 4-6 in
# Ref:   branches) and docs/simulator.md ("Random pipelines").
"""Random open pipelines for the simulator: ``--circuit random:SEED[:LENGTH_M]``.

:func:`random_pipeline` builds an open line (``closed=False``) from a seed: straights of
2-30 m between bend groups of five kinds (:data:`KINDS`):

- ``elbow``: one fitting of 1.5, 3 or 5 D at a standard angle (11.25 to 90 deg, 45 and 90
  most often), turning in the plane (direction 0 or 180 deg);
- ``field bend``: one bend of 10-40 D and 5-25 deg, in the plane;
- ``3d bend``: an elbow or a field bend turning out of the plane (direction not 0 or
  180 deg; half of them straight up or down, 90 or 270 deg);
- ``s-bend``: two equal bends (elbows or field bends) in opposite directions, with no
  spool between them or a short one (0.2-2 m);
- ``back-to-back``: two elbows welded together with no spool, the second in the same
  plane or rolled by 90 deg (out of the plane).

D is the nominal size (NPS x 25.4 mm, the B16.9 basis: 1.5 D = 381 mm for NPS 10, the
paper's elbows). The default pipe is the paper's: NPS 10 schedule 40 (OD 273.05 mm, wall
9.27 mm). The line never climbs or dives steeper than :data:`MAX_ELEVATION_DEG` (a bend
group that would is drawn again).

Features, all of :data:`~odoscope.sim.pipeline.FEATURE_KINDS`: a butt weld at both ends
of every elbow fitting (one weld where two elbows meet); a few straights are flanged
spools (flanges at both ends instead of welds); girth welds every 11-13 m along the pipe
between fittings (never within 0.5 m of a field bend or a branch); gate valves (B16.10
face-to-face, flanged both sides) and branches (NPS 2 to 0.6 x the main size, opening
as long as the branch bore, on the top, a side or the bottom) on straights, clear of
each other and of the straight's ends.

Everything is drawn from one :class:`numpy.random.SeedSequence` of the seed (tagged, so
it is independent of a run's own seed), split into a stream for the layout and one for
the features: a seed always gives the same pipeline (the same JSON). The section names
tell each bend's group (``"s-bend 2.1"``, ``"s-bend 2.2"``, ``"spool of s-bend 2"``);
:func:`bend_table` lists the bends with their radius in D, group, and the distance from
the previous bend.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass

import numpy as np

from .pipeline import FEATURE_KINDS, PipeFeature, Pipeline, PipelineError, Section

__all__ = [
    "KINDS",
    "MAX_ELEVATION_DEG",
    "NPS_SIZES",
    "SPEC_PREFIX",
    "Bend",
    "bend_table",
    "from_spec",
    "nominal_diameter_m",
    "parse_spec",
    "random_pipeline",
    "spec_name",
]

SPEC_PREFIX = "random:"
DEFAULT_LENGTH_M = 300.0
MIN_LENGTH_M = 40.0
MAX_LENGTH_M = 100_000.0

#: Bend groups, in the order of their weights.
KINDS = ("elbow", "field bend", "3d bend", "s-bend", "back-to-back")
_KIND_WEIGHTS = (0.30, 0.25, 0.15, 0.15, 0.15)

#: Elbow fittings: radius in D and angle, with their weights.
ELBOW_RADII_D = (1.5, 3.0, 5.0)
_ELBOW_RADII_W = (0.55, 0.25, 0.20)
ELBOW_ANGLES_DEG = (11.25, 22.5, 30.0, 45.0, 60.0, 90.0)
_ELBOW_ANGLES_W = (0.05, 0.10, 0.08, 0.35, 0.07, 0.35)
#: Field bends: uniform radius (D) and angle (deg).
FIELD_RADIUS_D = (10.0, 40.0)
FIELD_ANGLE_DEG = (5.0, 25.0)
STRAIGHT_M = (2.0, 30.0)
SPOOL_M = (0.2, 2.0)
P_NO_SPOOL = 0.5
#: Out-of-plane directions stay this far from 0 and 180 deg.
OUT_OF_PLANE_MIN_DEG = 15.0
MAX_ELEVATION_DEG = 45.0
_REDRAWS = 100

#: Girth weld spacing (a pipe joint, "double random" length) and the clearances.
JOINT_M = (11.0, 13.0)
P_FLANGED_SPOOL = 0.15
VALVES_PER_KM = 6.0
BRANCHES_PER_KM = 10.0
FEATURE_CLEARANCE_M = 0.5
END_CLEARANCE_M = 1.0
_BRANCH_AZIMUTHS = ((90.0, 0.0, 180.0, 270.0), (0.4, 0.2, 0.2, 0.2))

# ASME B36.10M, inches: NPS -> (outside diameter, schedule 40 wall)
_PIPE_IN = {2: (2.375, 0.154), 3: (3.5, 0.216), 4: (4.5, 0.237), 6: (6.625, 0.280),
            8: (8.625, 0.322), 10: (10.75, 0.365), 12: (12.75, 0.406), 14: (14.0, 0.438),
            16: (16.0, 0.500), 18: (18.0, 0.562), 20: (20.0, 0.594), 24: (24.0, 0.688)}
#: ASME B16.10 class 150 gate valves, face to face (m).
_GATE_VALVE_M = {2: 0.178, 3: 0.203, 4: 0.229, 6: 0.267, 8: 0.292, 10: 0.330, 12: 0.356,
                 14: 0.381, 16: 0.406, 18: 0.432, 20: 0.457, 24: 0.508}
#: Main line sizes (branches are NPS 2 and up, so the main line is NPS 4 and up).
NPS_SIZES = tuple(n for n in _PIPE_IN if n >= 4)
_INCH = 0.0254
_SEED_TAG = 0x72616E64  # "rand": keeps these streams apart from simulate_run's

_NAME = re.compile(r"^(elbow|field bend|3d bend|s-bend|back-to-back) (\d+)(?:\.([12]))?$")


def _od_m(nps: int) -> float:
    return round(_PIPE_IN[nps][0] * _INCH, 5)


def _wall_m(nps: int) -> float:
    return round(_PIPE_IN[nps][1] * _INCH, 5)


def _bore_m(nps: int) -> float:
    od, wall = _PIPE_IN[nps]
    return round((od - 2 * wall) * _INCH, 4)


def nominal_diameter_m(outer_diameter_m: float) -> float:
    """D for bend radii: NPS x 25.4 mm when ``outer_diameter_m`` is a B36.10M size (NPS
    2-24, within 0.5 mm), else the outer diameter itself (NaN for 0: unknown)."""
    for nps in _PIPE_IN:
        if abs(_od_m(nps) - outer_diameter_m) < 5e-4:
            return nps * _INCH
    return float(outer_diameter_m) if outer_diameter_m > 0 else math.nan


# ----------------------------------------------------------------------- specs


def spec_name(seed: int, length_m: float = DEFAULT_LENGTH_M) -> str:
    """The canonical spec (and pipeline name): ``random:SEED`` at the default length,
    else ``random:SEED:LENGTH_M``."""
    if length_m == DEFAULT_LENGTH_M:
        return f"{SPEC_PREFIX}{seed}"
    text = f"{length_m:g}"
    return f"{SPEC_PREFIX}{seed}:{text if float(text) == length_m else repr(length_m)}"


def parse_spec(spec: str) -> tuple[int, float]:
    """``(seed, length_m)`` of ``random:SEED`` or ``random:SEED:LENGTH_M``; a bad spec
    raises :class:`PipelineError` with a one-line message that starts with the spec."""
    if not spec.startswith(SPEC_PREFIX):
        raise PipelineError(f"{spec}: not a random pipeline (random:SEED or "
                            "random:SEED:LENGTH_M)")
    parts = spec[len(SPEC_PREFIX):].split(":")
    if len(parts) > 2:
        raise PipelineError(f"{spec}: expected random:SEED or random:SEED:LENGTH_M")
    if not re.fullmatch(r"[0-9]+", parts[0]):
        raise PipelineError(f"{spec}: SEED must be a non-negative integer, not "
                            f"{parts[0]!r} (random:SEED or random:SEED:LENGTH_M)")
    seed = int(parts[0])
    if len(parts) == 1:
        return seed, DEFAULT_LENGTH_M
    try:
        length = float(parts[1])
    except ValueError:
        raise PipelineError(f"{spec}: LENGTH_M must be a number of metres, not "
                            f"{parts[1]!r}") from None
    if not (math.isfinite(length) and MIN_LENGTH_M <= length <= MAX_LENGTH_M):
        raise PipelineError(f"{spec}: LENGTH_M must be in {MIN_LENGTH_M:g}.."
                            f"{MAX_LENGTH_M:g} m, not {parts[1]}")
    return seed, length


def from_spec(spec: str) -> Pipeline:
    """The pipeline of ``random:SEED[:LENGTH_M]`` (what :func:`load_pipeline` gives)."""
    seed, length = parse_spec(spec)
    return random_pipeline(seed, length)


# ----------------------------------------------------------------------- geometry


def _rotate(v: np.ndarray, axis: np.ndarray, a: float) -> np.ndarray:
    return (v * math.cos(a) + np.cross(axis, v) * math.sin(a)
            + axis * float(np.dot(axis, v)) * (1 - math.cos(a)))


def _bend(frame: np.ndarray, sec: Section) -> tuple[np.ndarray, float]:
    """The frame after ``sec`` (an elbow) and the largest |vertical component| of the
    tangent along it, with the conventions of :class:`Pipeline` (parallel transport)."""
    t, e1, e2 = frame
    psi = math.radians(sec.direction_deg)
    nrm = math.cos(psi) * e1 + math.sin(psi) * e2
    b = np.cross(t, nrm)
    a = math.radians(sec.angle_deg)
    u = np.linspace(0.0, a, 33)
    tz = float(np.max(np.abs(t[2] * np.cos(u) + nrm[2] * np.sin(u))))
    out = np.vstack([_rotate(v, b, a) for v in (t, e1, e2)])
    q, _ = np.linalg.qr(out.T)  # stay orthonormal over long lines
    q *= np.sign(np.sum(q * out.T, axis=0))
    return q.T, tz


def _pick(rng: np.random.Generator, values: tuple, weights: tuple) -> float:
    return values[int(rng.choice(len(values), p=np.asarray(weights) / sum(weights)))]


def _in_plane(rng: np.random.Generator) -> float:
    return 0.0 if rng.uniform() < 0.5 else 180.0


def _out_of_plane(rng: np.random.Generator) -> float:
    if rng.uniform() < 0.5:
        return 90.0 if rng.uniform() < 0.5 else 270.0
    d = rng.uniform(OUT_OF_PLANE_MIN_DEG, 180.0 - OUT_OF_PLANE_MIN_DEG)
    return round(d + (180.0 if rng.uniform() < 0.5 else 0.0), 2)


def _elbow(rng: np.random.Generator, d_m: float, direction: float,
           radius_d: float | None = None, angle: float | None = None) -> Section:
    radius_d = _pick(rng, ELBOW_RADII_D, _ELBOW_RADII_W) if radius_d is None else radius_d
    angle = _pick(rng, ELBOW_ANGLES_DEG, _ELBOW_ANGLES_W) if angle is None else angle
    return Section("elbow", angle_deg=angle, radius_m=round(radius_d * d_m, 6),
                   direction_deg=direction)


def _field_bend(rng: np.random.Generator, d_m: float, direction: float) -> Section:
    radius_d = round(rng.uniform(*FIELD_RADIUS_D), 2)
    angle = round(rng.uniform(*FIELD_ANGLE_DEG), 2)
    return Section("elbow", angle_deg=angle, radius_m=round(radius_d * d_m, 6),
                   direction_deg=direction)


def _group(rng: np.random.Generator, kind: str, d_m: float
           ) -> list[tuple[Section, bool]]:
    """The sections of one bend group (without names): (section, is an elbow fitting)."""
    if kind == "elbow":
        return [(_elbow(rng, d_m, _in_plane(rng)), True)]
    if kind == "field bend":
        return [(_field_bend(rng, d_m, _in_plane(rng)), False)]
    if kind == "3d bend":
        if rng.uniform() < 0.5:
            return [(_elbow(rng, d_m, _out_of_plane(rng)), True)]
        return [(_field_bend(rng, d_m, _out_of_plane(rng)), False)]
    if kind == "s-bend":
        fitting = rng.uniform() < 0.6
        psi = _in_plane(rng) if rng.uniform() < 0.75 else _out_of_plane(rng)
        first = _elbow(rng, d_m, psi) if fitting else _field_bend(rng, d_m, psi)
        second = Section("elbow", angle_deg=first.angle_deg, radius_m=first.radius_m,
                         direction_deg=round((psi + 180.0) % 360.0, 2))
        spool = 0.0 if rng.uniform() < P_NO_SPOOL else round(rng.uniform(*SPOOL_M), 6)
        middle = [(Section("straight", length_m=spool), False)] if spool else []
        return [(first, fitting), *middle, (second, fitting)]
    # back-to-back: two elbow fittings of one radius, no spool
    psi = _in_plane(rng)
    radius_d = _pick(rng, ELBOW_RADII_D, _ELBOW_RADII_W)
    first = _elbow(rng, d_m, psi, radius_d, _pick(rng, (45.0, 90.0), (0.5, 0.5)))
    roll = _pick(rng, (0.0, 90.0, 270.0), (0.3, 0.35, 0.35))
    second = _elbow(rng, d_m, round((psi + roll) % 360.0, 2), radius_d,
                    _pick(rng, (45.0, 90.0), (0.5, 0.5)))
    return [(first, True), (second, True)]


def _levelling(frame: np.ndarray, rng: np.random.Generator, d_m: float
               ) -> list[tuple[Section, bool]]:
    """A field bend in the vertical plane of the tangent, towards the horizontal (the
    fallback when no drawn group keeps within :data:`MAX_ELEVATION_DEG`)."""
    t, e1, e2 = frame
    down = np.array([0.0, 0.0, -1.0 if t[2] > 0 else 1.0])
    n = down - float(np.dot(down, t)) * t
    psi = round(math.degrees(math.atan2(float(np.dot(n, e2)), float(np.dot(n, e1)))) % 360,
                2)
    elev = math.degrees(math.asin(min(abs(float(t[2])), 1.0)))
    angle = round(min(max(elev, FIELD_ANGLE_DEG[0]), FIELD_ANGLE_DEG[1]), 2)
    radius_d = round(rng.uniform(*FIELD_RADIUS_D), 2)
    return [(Section("elbow", angle_deg=angle, radius_m=round(radius_d * d_m, 6),
                     direction_deg=psi), False)]


# ----------------------------------------------------------------------- the generator


def _check(seed: object, length_m: object, nps: object) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise PipelineError(f"random pipeline: seed must be a non-negative integer, not "
                            f"{seed!r}")
    if (isinstance(length_m, bool) or not isinstance(length_m, (int, float))
            or not (math.isfinite(length_m) and MIN_LENGTH_M <= length_m <= MAX_LENGTH_M)):
        raise PipelineError(f"random pipeline: length_m must be in {MIN_LENGTH_M:g}.."
                            f"{MAX_LENGTH_M:g} m, not {length_m!r}")
    if isinstance(nps, bool) or nps not in NPS_SIZES:
        raise PipelineError(f"random pipeline: nps must be one of "
                            f"{', '.join(map(str, NPS_SIZES))}, not {nps!r}")


def random_pipeline(seed: int, length_m: float = DEFAULT_LENGTH_M, *, nps: int = 10,
                    name: str | None = None) -> Pipeline:
    """A random open line of ``length_m`` metres (40 to 100 000; the result is within
    1 um of it) for ``seed`` (an integer >= 0), in NPS ``nps`` schedule 40 pipe (one of
    :data:`NPS_SIZES`; default 10, the paper's pipe). See the module docstring for the
    mix; ``name`` defaults to :func:`spec_name`. Bad arguments raise
    :class:`PipelineError` (a ``ValueError``) with a one-line message.
    """
    _check(seed, length_m, nps)
    target = float(length_m)
    d_m = nps * _INCH
    ss = np.random.SeedSequence([_SEED_TAG, int(seed)])
    rng, rng_features = (np.random.default_rng(c) for c in ss.spawn(2))
    name = spec_name(int(seed), target) if name is None else name

    frame = np.eye(3)  # heading +x, e1 = +y (left), e2 = +z (up): Pipeline's start frame
    limit = math.sin(math.radians(MAX_ELEVATION_DEG))
    sections: list[Section] = []
    fitting: list[bool] = []
    groups = dict.fromkeys(KINDS, 0)
    cum = 0.0

    def add(sec: Section, is_fitting: bool) -> None:
        nonlocal cum
        sections.append(sec)
        fitting.append(is_fitting)
        cum += sec.arc_length_m

    def straight(length: float) -> None:
        n = sum(1 for s in sections if s.name.startswith("straight")) + 1
        add(Section("straight", length_m=round(length, 6), name=f"straight {n}"), False)

    while True:
        remaining = target - cum
        if remaining <= STRAIGHT_M[1]:
            straight(remaining)
            break
        for _ in range(_REDRAWS):
            kind = _pick(rng, KINDS, _KIND_WEIGHTS)
            group = _group(rng, kind, d_m)
            f, worst = frame, 0.0
            for sec, _ in group:
                if sec.kind == "elbow":
                    f, tz = _bend(f, sec)
                    worst = max(worst, tz)
            if worst <= limit:
                break
        else:  # pragma: no cover - the redraws practically always succeed
            kind, group = "3d bend", _levelling(frame, rng, d_m)
            f, _ = _bend(frame, group[0][0])
        arc = sum(sec.arc_length_m for sec, _ in group)
        hi = min(STRAIGHT_M[1], remaining - arc - STRAIGHT_M[0] - 1e-5)
        if hi < STRAIGHT_M[0]:  # pragma: no cover - groups are far shorter than 26 m
            continue
        straight(rng.uniform(STRAIGHT_M[0], hi))
        groups[kind] += 1
        g = groups[kind]
        n_bends = sum(1 for sec, _ in group if sec.kind == "elbow")
        k = 0
        for sec, is_fitting in group:
            if sec.kind == "straight":
                label = f"spool of {kind} {g}"
            else:
                k += 1
                label = f"{kind} {g}" if n_bends == 1 else f"{kind} {g}.{k}"
            add(Section(sec.kind, length_m=sec.length_m, angle_deg=sec.angle_deg,
                        radius_m=sec.radius_m, direction_deg=sec.direction_deg,
                        name=label), is_fitting)
        frame = f

    od, wall = _od_m(nps), _wall_m(nps)
    bare = Pipeline(name, tuple(sections), closed=False, outer_diameter_m=od,
                    wall_thickness_m=wall)
    features = _features(rng_features, bare, fitting, nps)
    mix = ", ".join(f"{label} {groups[k]}" for k, label in zip(
        KINDS, ("elbows", "field bends", "3D bends", "S-bends", "back-to-back pairs"),
        strict=True))
    feats = ", ".join(f"{k}{'es' if k == 'branch' else 's'} "
                      f"{sum(1 for f in features if f.kind == k)}" for k in FEATURE_KINDS)
    straights = sum(1 for s in sections if s.name.startswith("straight"))
    description = (f"Random open line, seed {int(seed)}: {bare.length_m:.3f} m of NPS {nps} "
                   f"schedule 40 (OD {od * 1000:.2f} mm, wall {wall * 1000:.2f} mm, "
                   f"D = {d_m * 1000:.1f} mm); {straights} straights of "
                   f"{STRAIGHT_M[0]:g}-{STRAIGHT_M[1]:g} m; bends: {mix}; features: "
                   f"{feats} (odoscope.sim.random_pipeline, docs/simulator.md)")
    return Pipeline(name, tuple(sections), tuple(features), closed=False,
                    outer_diameter_m=od, wall_thickness_m=wall, description=description)


def _features(rng: np.random.Generator, pipe: Pipeline, fitting: list[bool], nps: int
              ) -> list[PipeFeature]:
    """Joints, valves, branches and girth welds of ``pipe`` (see the module docstring)."""
    starts = pipe.section_starts_m
    length = pipe.length_m
    secs = pipe.sections
    joints: dict[float, str] = {}  # position -> weld or flange
    for i in range(len(secs)):
        if fitting[i]:
            for s in (float(starts[i]), float(starts[i + 1])):
                joints[round(s, 6)] = "weld"
    mains = [i for i, sec in enumerate(secs) if sec.name.startswith("straight")]
    for i in mains:
        if rng.uniform() < P_FLANGED_SPOOL:
            for s in (float(starts[i]), float(starts[i + 1])):
                if 0 < s < length:
                    joints[round(s, 6)] = "flange"
    out = [PipeFeature(kind, s, size_in=float(nps) if kind == "flange" else 0.0)
           for s, kind in joints.items()]
    taken = [(s, s) for s in joints]  # occupied intervals, for the clearances

    def place(span: float) -> float | None:
        """A position on a main straight for a feature ``span`` long, clear of the
        others and of the straight's ends, or None after 20 tries."""
        room = np.array([secs[i].length_m - 2 * END_CLEARANCE_M - span for i in mains])
        if not np.any(room > 0):
            return None
        w = np.clip(room, 0, None)
        for _ in range(20):
            k = mains[int(rng.choice(len(mains), p=w / w.sum()))]
            s = round(float(starts[k]) + END_CLEARANCE_M
                      + rng.uniform(0, max(secs[k].length_m - 2 * END_CLEARANCE_M - span,
                                           0.0)), 6)
            if all(s > b + FEATURE_CLEARANCE_M or s + span < a - FEATURE_CLEARANCE_M
                   for a, b in taken):
                taken.append((s, s + span))
                return s
        return None

    valve = _GATE_VALVE_M[nps]
    for _ in range(int(rng.poisson(VALVES_PER_KM * length / 1000))):
        s = place(valve)
        if s is not None:
            out += [PipeFeature("flange", s, size_in=float(nps)),
                    PipeFeature("valve", s, length_m=valve, size_in=float(nps)),
                    PipeFeature("flange", round(s + valve, 6), size_in=float(nps))]
    sizes = tuple(n for n in _PIPE_IN if n <= 0.6 * nps)
    for _ in range(int(rng.poisson(BRANCHES_PER_KM * length / 1000))):
        size = sizes[int(rng.integers(len(sizes)))]
        azimuth = _pick(rng, *_BRANCH_AZIMUTHS)
        bore = _bore_m(size)
        s = place(bore)
        if s is not None:
            out.append(PipeFeature("branch", s, length_m=bore, size_in=float(size),
                                   azimuth_deg=azimuth))
    # girth welds: every 11-13 m from the last joint, pushed past field bends and branches
    blocked = sorted([(float(starts[i]) - FEATURE_CLEARANCE_M,
                       float(starts[i + 1]) + FEATURE_CLEARANCE_M)
                      for i, sec in enumerate(secs) if sec.kind == "elbow" and not fitting[i]]
                     + [(f.s_m - FEATURE_CLEARANCE_M, f.end_m + FEATURE_CLEARANCE_M)
                        for f in out if f.kind in ("branch", "valve")])
    fixed = sorted(f.s_m for f in out if f.kind in ("weld", "flange"))
    last = 0.0
    while True:
        s = last + rng.uniform(*JOINT_M)
        moved = True
        while moved:
            moved = False
            for a, b in blocked:
                if a <= s < b:
                    s, moved = b, True
        # a fitting's joint before (or just after) it resets the spacing
        j = next((x for x in fixed if last < x <= s + END_CLEARANCE_M), None)
        if j is not None:
            last = j
            continue
        if s > length - END_CLEARANCE_M:
            break
        s = round(s, 6)
        out.append(PipeFeature("weld", s))
        last = s
    out.sort(key=lambda f: (f.s_m, f.kind != "flange", f.kind))
    named = []
    count = dict.fromkeys(FEATURE_KINDS, 0)
    for f in out:
        count[f.kind] += 1
        label = {"branch": f"{f.size_in:g} in branch", "valve": f"{f.size_in:g} in gate valve"
                 }.get(f.kind, f.kind)
        named.append(PipeFeature(f.kind, f.s_m, f.length_m, f.size_in, f.azimuth_deg,
                                 name=f"{label} {count[f.kind]}"))
    return named


# ----------------------------------------------------------------------- the bend table


@dataclass(frozen=True)
class Bend:
    """One bend of a pipeline: its ``section`` index and ``name``; ``kind``, the bend
    group (one of :data:`KINDS`, read from the section name, or ``"bend"`` for a
    pipeline not made here); ``start_m``/``end_m`` on the centreline; ``angle_deg``,
    ``radius_m``, ``radius_d`` (radius in D), ``direction_deg`` (pipeline frame, in
    [0, 360)); ``spool_before_m``: centreline distance from the previous bend's end (or
    from the line start), 0 for back-to-back elbows."""

    section: int
    name: str
    kind: str
    start_m: float
    end_m: float
    angle_deg: float
    radius_m: float
    radius_d: float
    direction_deg: float
    spool_before_m: float

    @property
    def fitting(self) -> str:
        """``"elbow"`` for an elbow fitting (up to 5 D), else ``"field bend"``."""
        return "elbow" if self.radius_d <= ELBOW_RADII_D[-1] + 1e-6 else "field bend"

    @property
    def out_of_plane(self) -> bool:
        """True when the bend turns out of the plane (direction not 0 or 180 deg)."""
        d = self.direction_deg % 180.0
        return min(d, 180.0 - d) > 1e-6

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(fitting=self.fitting, out_of_plane=self.out_of_plane)
        return d


def bend_table(pipeline: Pipeline, diameter_m: float | None = None) -> list[Bend]:
    """Every bend (``elbow`` section) of ``pipeline`` in order, with its radius in D
    (``diameter_m``; default :func:`nominal_diameter_m` of the pipe's OD)."""
    d_m = nominal_diameter_m(pipeline.outer_diameter_m) if diameter_m is None else diameter_m
    out: list[Bend] = []
    prev_end = 0.0
    for i, sec, a, b in pipeline.elbows:
        m = _NAME.match(sec.name)
        out.append(Bend(section=i, name=sec.name, kind=m.group(1) if m else "bend",
                        start_m=a, end_m=b, angle_deg=sec.angle_deg, radius_m=sec.radius_m,
                        radius_d=round(sec.radius_m / d_m, 6),
                        direction_deg=sec.direction_deg % 360.0,
                        spool_before_m=a - prev_end))
        prev_end = b
    return out


def _main() -> None:  # pragma: no cover - a look at a generated line
    import argparse
    import sys
    from pathlib import Path

    ap = argparse.ArgumentParser(description="a random pipeline: its JSON and bend table")
    ap.add_argument("spec", help="random:SEED or random:SEED:LENGTH_M")
    ap.add_argument("-o", "--output", type=Path, default=None, help="write the JSON here")
    a = ap.parse_args()
    try:
        pipe = from_spec(a.spec)
    except PipelineError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    print(pipe.description)
    print(f"{'section':>7} {'kind':<13} {'start m':>9} {'end m':>9} {'angle':>7} "
          f"{'R/D':>6} {'dir':>7} {'spool m':>8}")
    for b in bend_table(pipe):
        print(f"{b.section:>7} {b.kind:<13} {b.start_m:>9.3f} {b.end_m:>9.3f} "
              f"{b.angle_deg:>7.2f} {b.radius_d:>6.2f} {b.direction_deg:>7.2f} "
              f"{b.spool_before_m:>8.3f}")
    if a.output:
        pipe.save(a.output)
        print(f"wrote {a.output}")


if __name__ == "__main__":
    _main()
