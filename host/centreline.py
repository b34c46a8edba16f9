# Ref: docs/centreline.md (conventions, integration rules, anchors, errors, lap closure).
# Ref: Xsens MTi Low-Level Communication Protocol, EulerAngles (0x2030): ENU frame, sensor
# Ref:   x forward, Euler angles ZYX, so the tool axis is (cos p cos y, cos p sin y, -sin p).
# Ref: docs/simulator.md (MTi-30 noise 0.2 / 0.5 / 1.0 deg white per sample, angles wrapped
# Ref:   to [-180, 180)); docs/analysis.md (distances; the bend-corrected distance).
# Ref: compass (Bowditch) rule of traverse adjustment: a misclosure is distributed in
# Ref:   proportion to the distance run from the previous control point.
"""The 3D centreline (trajectory) of a run from the IMU attitude and the distance.

:func:`centreline` integrates the unit vector of the tool axis over the distance
increments between samples. Frame: ENU, the IMU's (x east, y north, z up, metres); the
tool axis of yaw ``y`` and pitch ``p`` (ZYX Euler angles, degrees; positive pitch is
nose *down*) is ``u = (cos p cos y, cos p sin y, -sin p)``. Between consecutive samples
the attitude is taken to change smoothly:

- ``rule="euler"`` (default): yaw (the shorter way round) and pitch vary linearly with
  distance, and ``u`` is integrated exactly (product-to-sum and ``sin(x) / x``). Exact
  for straights, horizontal circles, bends in a vertical plane and helices about a
  vertical axis. Where the yaw jumps by more than 90 deg between two samples (the tool
  passing through the vertical, where yaw is undefined) that step uses the ``arc`` rule.
- ``rule="arc"``: ``u`` turns at a constant rate about a fixed axis (a great circle), so
  the step is ``L sinc(a / 2)`` along the bisector of the two axes, ``a`` the angle
  between them. Exact for every planar circular arc, i.e. every elbow of a
  :class:`odoscope.sim.pipeline.Pipeline` in any plane.

The first sample's attitude is held from ``start_distance_m`` (arm) to its distance.
Samples whose attitude is invalid (stale IMU, NaN) take yaw and pitch interpolated
linearly, along the path length travelled, from the valid neighbours (held before the
first and after the last valid one) and are flagged ``interpolated``.

Anchors (known ``(distance_m, x_m, y_m, z_m)`` points: references with surveyed
coordinates, located on the run's distance) hold the drift. The integrated line is
corrected by a translation that is interpolated linearly in distance between anchors
(the compass rule) and held constant before the first and after the last, so the line
passes through every anchor. The integrated position at an anchor's distance is taken
where the run first reaches that distance.

:func:`centreline_errors` compares with the truth of a simulated run, :func:`lap_closure`
measures how the laps of a closed circuit close on themselves, and
:func:`analysis_centreline` does all of it for an
:class:`~odoscope.host.analysis.AnalysisResult`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .bends import heading_vectors
from .format import Status

if TYPE_CHECKING:
    from .analysis import AnalysisResult
    from .truth import Truth

__all__ = [
    "RULES",
    "Centreline",
    "CentrelineErrors",
    "CentrelineReport",
    "LapClosure",
    "analysis_centreline",
    "centreline",
    "centreline_errors",
    "lap_closure",
    "tool_axis",
]

RULES = ("euler", "arc")
#: Yaw change (deg) between two samples above which the euler rule hands the step to the
#: arc rule (the tool passing through the vertical).
EULER_MAX_YAW_STEP_DEG = 90.0
#: Points drawn per line in the plots (the tables are never reduced).
PLOT_POINTS = 8000

#: Rows of steps integrated at a time (the temporaries stay small).
STEP_ROWS = 1 << 16
#: Rows formatted at a time by the writers (the text of the whole table never held).
WRITE_ROWS = 1 << 16


def _wrap180(a: np.ndarray) -> np.ndarray:
    return np.mod(a + 180.0, 360.0) - 180.0


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x) / x (1 at 0)."""
    return np.sinc(np.asarray(x) / np.pi)


def _fmt(v: float, fmt: str) -> str:
    return "" if v is None or not math.isfinite(v) else fmt % v


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def tool_axis(yaw_deg: np.ndarray, pitch_deg: np.ndarray) -> np.ndarray:
    """Unit vectors (M, 3) of the tool axis in ENU from ZYX yaw and pitch (degrees):
    ``(cos p cos y, cos p sin y, -sin p)`` (positive pitch: nose down); the analysis'
    one definition, :func:`odoscope.host.bends.heading_vectors`."""
    return heading_vectors(yaw_deg, pitch_deg)


def _steps_euler(length: np.ndarray, yaw0: np.ndarray, yaw1: np.ndarray, p0: np.ndarray,
                 p1: np.ndarray) -> np.ndarray:
    """Exact integral of the tool axis over steps of ``length`` with yaw and pitch
    (radians) linear from (yaw0, p0) to (yaw1, p1); yaw1 already on yaw0's side."""
    sig0, sig1 = yaw0 + p0, yaw1 + p1
    dlt0, dlt1 = yaw0 - p0, yaw1 - p1
    fs, fd, fp = _sinc((sig1 - sig0) / 2), _sinc((dlt1 - dlt0) / 2), _sinc((p1 - p0) / 2)
    ms, md, mp = (sig0 + sig1) / 2, (dlt0 + dlt1) / 2, (p0 + p1) / 2
    half = length / 2
    return np.stack([half * (fs * np.cos(ms) + fd * np.cos(md)),
                     half * (fs * np.sin(ms) + fd * np.sin(md)),
                     -length * fp * np.sin(mp)], axis=-1)


def _steps_arc(length: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """Integral of a unit vector turning at a constant rate about a fixed axis from
    ``u0`` to ``u1`` over ``length``: the bisector times ``length sinc(a / 2) / cos(a / 2)
    / 2`` of ``u0 + u1``."""
    s = u0 + u1
    d = np.linalg.norm(u1 - u0, axis=-1)
    n = np.linalg.norm(s, axis=-1)
    half = np.arctan2(d, n)  # a / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(n > 1e-12, _sinc(half) / np.where(n > 1e-12, n, 1.0), 0.0)
    # opposite axes (a = 180 deg): no bisector; half a step each way cancels, move 0
    return (length * scale)[..., None] * s


def _check_anchors(anchors: object) -> np.ndarray:
    if anchors is None:
        return np.zeros((0, 4))
    try:
        a = np.asarray(anchors, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("anchors must be rows of (distance_m, x_m, y_m, z_m)") from None
    if a.size == 0:
        return np.zeros((0, 4))
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError("anchors must be rows of (distance_m, x_m, y_m, z_m)")
    if not np.all(np.isfinite(a)):
        raise ValueError("anchors must be finite")
    if np.any(np.diff(a[:, 0]) <= 0):
        raise ValueError("anchor distances must be strictly increasing")
    return a


@dataclass(frozen=True, eq=False)
class Centreline:
    """A centreline of M samples (see the module docstring for the conventions).

    - ``distance_m`` (M,): the distance of each sample (as given); ``x_m``, ``y_m``,
      ``z_m`` (M,): its position, metres, ENU (anchored when anchors were given).
    - ``yaw_deg``, ``pitch_deg`` (M,): the attitude integrated, yaw wrapped to
      [-180, 180), interpolated where ``interpolated`` (M,) is set; ``tangent`` (M, 3):
      the tool-axis unit vectors (:func:`tool_axis` of them, computed when asked).
    - ``origin_m``: position at ``start_distance_m`` before anchoring; ``rule``: the
      integration rule; ``arc_steps``: steps the euler rule handed to the arc rule.
    - ``anchors`` (K, 4): ``(distance_m, x_m, y_m, z_m)``; ``anchor_corrections_m`` (K, 3):
      anchor minus integrated position there, i.e. the drift found at each anchor.
    """

    distance_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    yaw_deg: np.ndarray
    pitch_deg: np.ndarray
    interpolated: np.ndarray
    origin_m: tuple[float, float, float]
    start_distance_m: float
    rule: str
    arc_steps: int
    anchors: np.ndarray
    anchor_corrections_m: np.ndarray

    @property
    def n_samples(self) -> int:
        return len(self.distance_m)

    @property
    def tangent(self) -> np.ndarray:
        """(M, 3) tool-axis unit vectors of the attitude (not stored: 24 bytes a sample)."""
        return tool_axis(self.yaw_deg, self.pitch_deg)

    @property
    def position_m(self) -> np.ndarray:
        """(M, 3) positions."""
        return np.stack([self.x_m, self.y_m, self.z_m], axis=-1)

    @property
    def anchored(self) -> bool:
        return len(self.anchors) > 0

    @property
    def path_length_m(self) -> float:
        """Distance run, counting reverse travel too: the sum of the |increments|."""
        d = np.concatenate([[self.start_distance_m], self.distance_m])
        return float(np.abs(np.diff(d)).sum())

    def to_dict(self) -> dict:
        """JSON-ready summary: samples, interpolated samples, rule, distances, path
        length, start and end points, the end's offset from the start (3D, horizontal,
        vertical), extents of x, y, z, the anchors and the drift found at them."""
        start = np.array(self.origin_m) + (self.anchor_corrections_m[0] if self.anchored
                                           else 0.0)
        end = np.array([self.x_m[-1], self.y_m[-1], self.z_m[-1]])  # no (M, 3) stack
        off = end - start
        return {
            "samples": self.n_samples,
            "interpolated_samples": int(np.count_nonzero(self.interpolated)),
            "rule": self.rule,
            "arc_steps": self.arc_steps,
            "start_distance_m": self.start_distance_m,
            "end_distance_m": float(self.distance_m[-1]),
            "path_length_m": self.path_length_m,
            "start_m": [float(v) for v in start],
            "end_m": [float(v) for v in end],
            "end_offset_m": float(np.linalg.norm(off)),
            "end_offset_horizontal_m": float(np.hypot(off[0], off[1])),
            "end_offset_vertical_m": float(off[2]),
            "extent_m": {k: [float(v.min()), float(v.max())]
                         for k, v in (("x", self.x_m), ("y", self.y_m), ("z", self.z_m))},
            "anchors": len(self.anchors),
            "anchor_corrections_m": [[float(v) for v in row]
                                     for row in self.anchor_corrections_m],
        }

    def write_csv(self, path: str | Path, errors: CentrelineErrors | None = None) -> Path:
        """One row per sample: ``distance_m, x_m, y_m, z_m, yaw_deg, pitch_deg,
        interpolated`` and, with ``errors``, ``true_x_m, true_y_m, true_z_m,
        error_horizontal_m, error_vertical_m, error_3d_m``. Empty cell for NaN."""
        path = Path(path)
        cols: list[tuple[str, np.ndarray, str]] = [
            ("distance_m", self.distance_m, "%.6f"), ("x_m", self.x_m, "%.6f"),
            ("y_m", self.y_m, "%.6f"), ("z_m", self.z_m, "%.6f"),
            ("yaw_deg", self.yaw_deg, "%.4f"), ("pitch_deg", self.pitch_deg, "%.4f"),
            ("interpolated", self.interpolated.astype(np.float64), "%d")]
        if errors is not None:
            _same_length(self, errors)
            cols += [("true_x_m", errors.truth_m[:, 0], "%.6f"),
                     ("true_y_m", errors.truth_m[:, 1], "%.6f"),
                     ("true_z_m", errors.truth_m[:, 2], "%.6f"),
                     ("error_horizontal_m", errors.horizontal_m, "%.6f"),
                     ("error_vertical_m", errors.vertical_m, "%.6f"),
                     ("error_3d_m", errors.error_3d_m, "%.6f")]
        fmts = [c[2] for c in cols]
        line = ",".join(fmts)
        with open(path, "w") as f:
            f.write(",".join(c[0] for c in cols) + "\n")
            for a in range(0, self.n_samples, WRITE_ROWS):
                b = min(a + WRITE_ROWS, self.n_samples)
                table = np.column_stack([np.asarray(c[1][a:b], np.float64) for c in cols])
                finite = np.isfinite(table).all(axis=1).tolist()
                f.write("".join([
                    (line % tuple(r) if ok else ",".join(_fmt(v, fm) for v, fm in zip(
                        r, fmts, strict=True))) + "\n"
                    for r, ok in zip(table.tolist(), finite, strict=True)]))
        return path

    def _columns(self, errors: CentrelineErrors | None) -> list[tuple[str, np.ndarray]]:
        """(name, (M,) array) of every per-sample column, in :meth:`write_csv`'s order."""
        columns: list[tuple[str, np.ndarray]] = [
            ("distance_m", self.distance_m), ("x_m", self.x_m), ("y_m", self.y_m),
            ("z_m", self.z_m), ("yaw_deg", self.yaw_deg), ("pitch_deg", self.pitch_deg),
            ("interpolated", self.interpolated)]
        if errors is not None:
            _same_length(self, errors)
            columns += [("true_x_m", errors.truth_m[:, 0]), ("true_y_m", errors.truth_m[:, 1]),
                        ("true_z_m", errors.truth_m[:, 2]),
                        ("error_horizontal_m", errors.horizontal_m),
                        ("error_vertical_m", errors.vertical_m),
                        ("error_3d_m", errors.error_3d_m)]
        return columns

    def write_npz(self, path: str | Path, errors: CentrelineErrors | None = None) -> Path:
        """The columns of :meth:`write_csv` as an uncompressed NPZ (``numpy.load``), one
        array each under the same names: float64 (NaN kept), ``interpolated`` bool.
        Written column by column. Returns the path."""
        import zipfile

        path = Path(path)
        columns = self._columns(errors)
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
            for name, v in columns:
                column = np.ascontiguousarray(v, dtype=bool if name == "interpolated"
                                              else np.float64)
                with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, column, allow_pickle=False)
        return path

    def write_json(self, path: str | Path, errors: CentrelineErrors | None = None, *,
                   samples: bool = True) -> Path:
        """``{"summary": to_dict(), "errors": errors.to_dict() or null, "samples":
        {column: [...]}}`` with the columns of :meth:`write_csv` (null for NaN);
        ``samples=False`` writes ``"samples": null`` (the columns in an NPZ instead,
        :meth:`write_npz`)."""
        path = Path(path)
        columns = self._columns(errors) if samples else []
        # the bytes json.dumps gives for the whole document, written a block of each
        # column at a time
        with open(path, "w") as f:
            f.write('{"summary": ' + json.dumps(self.to_dict(), allow_nan=False)
                    + ', "errors": ' + json.dumps(errors.to_dict() if errors is not None
                                                  else None, allow_nan=False)
                    + ', "samples": ' + ("{" if samples else "null"))
            for i, (name, v) in enumerate(columns):
                f.write((", " if i else "") + json.dumps(name) + ": [")
                for a in range(0, len(v), WRITE_ROWS):
                    block = v[a : a + WRITE_ROWS]
                    if block.dtype == bool:
                        items: list = block.tolist()
                    elif np.isfinite(block).all():
                        items = np.asarray(block, np.float64).tolist()
                    else:
                        items = [_num(x) for x in block]
                    f.write((", " if a else "") + json.dumps(items, allow_nan=False)[1:-1])
                f.write("]")
            f.write("}}\n" if samples else "}\n")
        return path

    def plot(self, path: str | Path, errors: CentrelineErrors | None = None) -> Path:
        """A PNG with the plan view (y against x, equal scales), the elevation view (z
        against distance) and, with ``errors``, the truth drawn under both and a third
        panel of the horizontal and vertical errors against distance. Anchors are
        marked. Lines are thinned to :data:`PLOT_POINTS` points for drawing."""
        from .plots import _figure, _save

        if errors is not None:
            _same_length(self, errors)
        step = max(1, -(-self.n_samples // PLOT_POINTS))
        keep = np.unique(np.concatenate([np.arange(0, self.n_samples, step),
                                         [self.n_samples - 1]]))
        d, p = self.distance_m[keep], self.position_m[keep]
        rows = 3 if errors is not None else 2
        fig = _figure(9, 3.2 * rows + 1.5)
        grid = fig.add_gridspec(rows, 1, height_ratios=[2.2] + [1] * (rows - 1))
        plan, elev = fig.add_subplot(grid[0]), fig.add_subplot(grid[1])
        if errors is not None:
            t = errors.truth_m[keep]
            plan.plot(t[:, 0], t[:, 1], color="grey", lw=2.4, alpha=0.5, label="truth")
            elev.plot(d, t[:, 2], color="grey", lw=2.4, alpha=0.5, label="truth")
        plan.plot(p[:, 0], p[:, 1], color="tab:blue", lw=0.9, label="centreline")
        plan.plot(p[0, 0], p[0, 1], "o", color="tab:green", ms=5, label="start")
        plan.plot(p[-1, 0], p[-1, 1], "s", color="tab:red", ms=5, label="end")
        elev.plot(d, p[:, 2], color="tab:blue", lw=0.9, label="centreline")
        if self.anchored:
            a = self.anchors
            plan.plot(a[:, 1], a[:, 2], "x", color="k", ms=7, label="anchors")
            elev.plot(a[:, 0], a[:, 3], "x", color="k", ms=7, label="anchors")
        plan.set_aspect("equal", adjustable="datalim")
        plan.set_xlabel("x, east (m)")
        plan.set_ylabel("y, north (m)")
        plan.set_title("Centreline: plan view")
        elev.set_xlabel("distance (m)")
        elev.set_ylabel("z, up (m)")
        elev.set_title("Elevation")
        axes = [plan, elev]
        if errors is not None:
            err = fig.add_subplot(grid[2], sharex=elev)
            err.plot(d, errors.horizontal_m[keep], lw=0.9,
                     label=f"horizontal (max {errors.stats['horizontal']['max_m']:.3f} m)")
            err.plot(d, errors.vertical_m[keep], lw=0.9,
                     label=f"vertical (largest {errors.stats['vertical']['max_m']:.3f} m)")
            err.axhline(0.0, color="grey", lw=0.6)
            err.set_xlabel("distance (m)")
            err.set_ylabel("error (m)")
            err.set_title("Centreline minus truth")
            axes.append(err)
        for ax in axes:
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize=7)
        return _save(fig, path)


def centreline(
    distance_m: Sequence[float] | np.ndarray,
    yaw_deg: Sequence[float] | np.ndarray,
    pitch_deg: Sequence[float] | np.ndarray,
    valid: Sequence[bool] | np.ndarray | None = None,
    *,
    anchors: Sequence[Sequence[float]] | np.ndarray | None = None,
    origin_m: Sequence[float] = (0.0, 0.0, 0.0),
    start_distance_m: float = 0.0,
    rule: str = "euler",
) -> Centreline:
    """The centreline through M samples.

    Args:
        distance_m: (M,) distance of each sample along the line, metres (e.g. the
            bend-corrected distance ``RobustDistance.distance_m``); it may go down
            (reverse travel moves the tool backwards along its axis).
        yaw_deg, pitch_deg: (M,) IMU yaw and pitch of each sample, degrees (ZYX, ENU;
            wrapped or not).
        valid: (M,) bool, samples whose attitude is valid (default all); NaN angles
            count as invalid too. Invalid samples are interpolated and flagged.
        anchors: (K, 4) rows ``(distance_m, x_m, y_m, z_m)`` with strictly increasing
            distances inside the run's range (``start_distance_m`` to the largest
            distance); the line is adjusted to pass through them. None: no anchors.
        origin_m: position at ``start_distance_m`` (without anchors; with anchors a
            translation that the adjustment removes).
        start_distance_m: distance at the start (arm), where ``origin_m`` is.
        rule: ``"euler"`` or ``"arc"`` (module docstring).

    Returns a :class:`Centreline`. Raises ``ValueError`` for arrays of different lengths
    or not 1-D, no sample, a non-finite distance, no valid attitude sample, an unknown
    rule, a bad origin, or bad anchors (message names the problem).
    """
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r} (one of {', '.join(RULES)})")
    d = np.asarray(distance_m, dtype=np.float64)
    yaw = np.asarray(yaw_deg, dtype=np.float64)
    pitch = np.asarray(pitch_deg, dtype=np.float64)
    ok = np.ones(d.shape, bool) if valid is None else np.asarray(valid, dtype=bool)
    shapes = (d.shape, yaw.shape, pitch.shape, ok.shape)
    if any(len(s) != 1 for s in shapes) or len({s[0] for s in shapes}) != 1:
        raise ValueError("distance_m, yaw_deg, pitch_deg and valid must be 1-D arrays of "
                         f"one length, not shapes {', '.join(str(s) for s in shapes)}")
    m = len(d)
    if m == 0:
        raise ValueError("no sample: the centreline needs at least one")
    if not np.all(np.isfinite(d)):
        raise ValueError("distance_m must be finite")
    o = np.asarray(origin_m, dtype=np.float64)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise ValueError("origin_m must be 3 finite numbers")
    if not math.isfinite(start_distance_m):
        raise ValueError("start_distance_m must be finite")
    a = _check_anchors(anchors)
    ok = ok & np.isfinite(yaw) & np.isfinite(pitch)
    if not ok.any():
        raise ValueError("no valid attitude sample: the centreline needs at least one")

    # ---- attitude of every sample (interpolated along the path where invalid)
    inc = np.diff(d, prepend=float(start_distance_m))
    q = np.cumsum(np.abs(inc))
    yaw_u = np.unwrap(yaw[ok], period=360.0)
    yaw_i = np.interp(q, q[ok], yaw_u) if not ok.all() else yaw_u
    pitch_i = np.interp(q, q[ok], pitch[ok]) if not ok.all() else pitch
    yaw_w = _wrap180(yaw_i)

    # ---- steps: sample i-1 -> i; the first from the start with sample 0's attitude;
    # in blocks of rows (every step from its own two samples; the running sum carried
    # from block to block is the one np.cumsum makes over the whole run)
    pos = np.empty((m, 3))
    carry = np.zeros(3)
    n_arc = 0
    for lo in range(0, m, STEP_ROWS):
        hi = min(lo + STEP_ROWS, m)
        prev = slice(max(lo - 1, 0), hi - 1)
        y_rad, p_rad = np.radians(yaw_w[lo:hi]), np.radians(pitch_i[lo:hi])
        y_prev, p_prev = np.radians(yaw_w[prev]), np.radians(pitch_i[prev])
        y0 = np.concatenate([y_rad[:1], y_prev]) if lo == 0 else y_prev
        p0 = np.concatenate([p_rad[:1], p_prev]) if lo == 0 else p_prev
        dyaw = np.radians(_wrap180(np.degrees(y_rad - y0)))
        arc = np.ones(hi - lo, bool) if rule == "arc" else np.abs(dyaw) > math.radians(
            EULER_MAX_YAW_STEP_DEG)
        n_arc += int(np.count_nonzero(arc))
        steps = np.empty((hi - lo, 3))
        e = ~arc
        inc_b = inc[lo:hi]
        if e.all():
            steps[:] = _steps_euler(inc_b, y0, y0 + dyaw, p0, p_rad)
        elif e.any():
            steps[e] = _steps_euler(inc_b[e], y0[e], y0[e] + dyaw[e], p0[e], p_rad[e])
        if arc.any():
            rows = np.flatnonzero(arc) + lo
            before = np.maximum(rows - 1, 0)
            steps[arc] = _steps_arc(inc_b[arc], tool_axis(yaw_w[before], pitch_i[before]),
                                    tool_axis(yaw_w[rows], pitch_i[rows]))
        if lo:
            steps[0] += carry
        np.cumsum(steps, axis=0, out=pos[lo:hi])
        carry = pos[hi - 1].copy()
    pos += o

    # ---- anchors: piecewise-linear translation in distance (compass rule)
    corr = np.zeros((len(a), 3))
    if len(a):
        lo, hi = min(float(start_distance_m), float(d.min())), float(np.maximum.accumulate(
            np.concatenate([[start_distance_m], d]))[-1])
        for k, (ad, *xyz) in enumerate(a):
            if not lo - 1e-9 <= ad <= hi + 1e-9:
                raise ValueError(f"anchor {k} at {ad:g} m lies outside the run's distance "
                                 f"({lo:g} to {hi:g} m)")
            corr[k] = np.asarray(xyz) - _first_crossing(ad, d, pos, float(start_distance_m),
                                                        o)
        pos = pos + np.stack([np.interp(d, a[:, 0], corr[:, j]) for j in range(3)], axis=-1)
    return Centreline(
        distance_m=d.copy(), x_m=pos[:, 0], y_m=pos[:, 1], z_m=pos[:, 2], yaw_deg=yaw_w,
        pitch_deg=np.asarray(pitch_i, np.float64).copy(), interpolated=~ok,
        origin_m=(float(o[0]), float(o[1]), float(o[2])),
        start_distance_m=float(start_distance_m), rule=rule,
        arc_steps=n_arc if rule == "euler" else m,
        anchors=a, anchor_corrections_m=corr)


def _first_crossing(at: float, d: np.ndarray, pos: np.ndarray, d_start: float,
                    origin: np.ndarray) -> np.ndarray:
    """Integrated position where the run first reaches distance ``at`` (linear between
    the two samples around it; the start point counts as sample -1)."""
    dd = np.concatenate([[d_start], d])
    pp = np.vstack([origin, pos])
    if at <= dd[0]:
        return pp[0]
    i = int(np.searchsorted(np.maximum.accumulate(dd), at, side="left"))
    i = min(i, len(dd) - 1)
    span = dd[i] - dd[i - 1]
    f = (at - dd[i - 1]) / span if span > 0 else 1.0
    return pp[i - 1] + f * (pp[i] - pp[i - 1])


# --------------------------------------------------------------------------- truth


@dataclass(frozen=True, eq=False)
class CentrelineErrors:
    """A centreline against the truth of its run, at every sample (M,).

    - ``truth_m`` (M, 3): true position at each sample's time; ``error_m`` (M, 3):
      centreline minus truth; ``horizontal_m`` (M,) = |(ex, ey)|, ``vertical_m`` (M,) =
      ez (signed), ``error_3d_m`` (M,) = |e|.
    - ``travelled_m``: true distance travelled from the start to the last sample;
      ``shifted``: the truth was translated to start at the centreline's origin.
    - ``stats``: for ``horizontal``, ``vertical`` (of |ez|) and ``3d``: ``max_m``,
      ``end_m`` (at the last sample), ``rms_m``, ``max_pct`` and ``end_pct`` (percent of
      ``travelled_m``, None when it is 0).
    """

    truth_m: np.ndarray
    error_m: np.ndarray
    horizontal_m: np.ndarray
    vertical_m: np.ndarray
    error_3d_m: np.ndarray
    travelled_m: float
    shifted: bool
    stats: dict

    def to_dict(self) -> dict:
        """JSON-ready: ``travelled_m``, ``shifted`` and ``stats``."""
        return {"travelled_m": self.travelled_m, "shifted": self.shifted,
                "stats": {k: {kk: _num(vv) if vv is not None else None for kk, vv in v.items()}
                          for k, v in self.stats.items()}}


def _same_length(c: Centreline, e: CentrelineErrors) -> None:
    if len(e.horizontal_m) != c.n_samples:
        raise ValueError(f"the errors have {len(e.horizontal_m)} samples, the centreline "
                         f"{c.n_samples}")


def _stats(x: np.ndarray, travelled: float) -> dict:
    a = np.abs(x)

    def pct(v: float) -> float | None:
        return 100.0 * v / travelled if travelled > 0 else None

    mx, end = float(a.max()), float(a[-1])
    return {"max_m": mx, "end_m": end, "rms_m": float(np.sqrt(np.mean(a ** 2))),
            "max_pct": pct(mx), "end_pct": pct(end)}


def centreline_errors(c: Centreline, truth: Truth, time_s: Sequence[float] | np.ndarray,
                      *, shift: bool | None = None) -> CentrelineErrors:
    """``c`` against ``truth``: the truth's positions (``Truth.position_m``) linearly
    interpolated at each sample's ``time_s`` (seconds since arm, the truth's time base).

    The truth is in the pipeline's frame, the IMU's frame too, so headings agree without
    any rotation; only the start point is a convention. ``shift`` (default: when ``c``
    has no anchors) translates the truth so that it starts (its position at time 0,
    clamped to its first step) at ``c.origin_m``; anchored lines are compared as they
    are (anchors are in the truth's coordinates).

    Raises ``ValueError`` when the truth has no positions (a version 1 truth file) or no
    steps, or ``time_s`` does not have one time per sample.
    """
    if truth.position_m is None:
        raise ValueError("the truth has no centreline positions (a version 1 truth file); "
                         "simulate the run again")
    t = np.asarray(time_s, dtype=np.float64)
    if t.shape != (c.n_samples,):
        raise ValueError(f"time_s must have one time per sample ({c.n_samples}), not shape "
                         f"{t.shape}")
    tt = np.asarray(truth.time_s, dtype=np.float64)
    if not len(tt):
        raise ValueError("the truth has no steps")
    tp = np.asarray(truth.position_m, dtype=np.float64)
    true = np.stack([np.interp(t, tt, tp[:, j]) for j in range(3)], axis=-1)
    shift = not c.anchored if shift is None else bool(shift)
    if shift:
        start = np.array([np.interp(0.0, tt, tp[:, j]) for j in range(3)])
        true = true - start + np.asarray(c.origin_m)
    err = c.position_m - true
    td = np.asarray(truth.distance_m, dtype=np.float64)
    travelled = float(np.interp(t[-1], tt, td) - np.interp(0.0, tt, td))
    h = np.hypot(err[:, 0], err[:, 1])
    v = err[:, 2]
    e3 = np.linalg.norm(err, axis=1)
    return CentrelineErrors(
        truth_m=true, error_m=err, horizontal_m=h, vertical_m=v, error_3d_m=e3,
        travelled_m=travelled, shifted=shift,
        stats={"horizontal": _stats(h, travelled), "vertical": _stats(v, travelled),
               "3d": _stats(e3, travelled)})


# --------------------------------------------------------------------------- laps


@dataclass(frozen=True, eq=False)
class LapClosure:
    """How the laps of a closed circuit close on themselves.

    Lap ``n`` starts at its first sample; its closure is the vector from there to the
    start of lap ``n + 1`` (the last lap: to the last sample), which is zero for a line
    that retraces itself. Split against the tool axis at the lap's start: ``along_m``
    (along it: holds the distance error and up to one sample spacing of where the first
    sample falls), ``cross_m`` (horizontal, across it: the heading drift) and
    ``vertical_m``; ``closure_m`` is the length. All (L,) for L laps, ``lap`` their
    numbers.
    """

    lap: np.ndarray
    start_sample: np.ndarray
    closure_m: np.ndarray
    along_m: np.ndarray
    cross_m: np.ndarray
    vertical_m: np.ndarray

    def to_dict(self) -> dict:
        """Per-lap lists and the largest magnitudes (None without laps)."""
        def worst(x: np.ndarray) -> float | None:
            return float(np.max(np.abs(x))) if x.size else None

        return {"laps": [int(v) for v in self.lap],
                "closure_m": [float(v) for v in self.closure_m],
                "along_m": [float(v) for v in self.along_m],
                "cross_m": [float(v) for v in self.cross_m],
                "vertical_m": [float(v) for v in self.vertical_m],
                "max_closure_m": worst(self.closure_m), "max_cross_m": worst(self.cross_m),
                "max_vertical_m": worst(self.vertical_m)}


def lap_closure(c: Centreline, lap: Sequence[int] | np.ndarray) -> LapClosure:
    """The closure of every lap (``lap`` (M,): the lap number of each sample, e.g.
    ``AnalysisResult.lap``; laps taken in the order they start). Raises ``ValueError``
    when ``lap`` does not have one entry per sample."""
    lp = np.asarray(lap)
    if lp.shape != (c.n_samples,):
        raise ValueError(f"lap must have one entry per sample ({c.n_samples}), not shape "
                         f"{lp.shape}")
    change = np.flatnonzero(np.diff(lp) != 0) + 1
    first = np.concatenate([[0], change]).astype(np.int64)
    nxt = np.concatenate([change, [c.n_samples - 1]]).astype(np.int64)
    p = c.position_m
    vec = p[nxt] - p[first]
    h = tool_axis(c.yaw_deg[first], c.pitch_deg[first])[:, :2]
    hn = np.linalg.norm(h, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.where(hn[:, None] > 1e-9, h / np.where(hn > 1e-9, hn, 1.0)[:, None], np.nan)
    along = vec[:, 0] * h[:, 0] + vec[:, 1] * h[:, 1]
    cross = vec[:, 1] * h[:, 0] - vec[:, 0] * h[:, 1]  # + to the left of the heading
    return LapClosure(lap=lp[first].astype(np.int64), start_sample=first,
                      closure_m=np.linalg.norm(vec, axis=1), along_m=along, cross_m=cross,
                      vertical_m=vec[:, 2])


# --------------------------------------------------------------------------- analysis


@dataclass(frozen=True, eq=False)
class CentrelineReport:
    """The centreline of an analysis: ``centreline``, ``source`` of its distance
    (``"robust"``, ``"cnts"`` or the caller's name for its own distance), ``errors``
    against the truth (None without truth positions) and ``closure`` (None unless the
    run has more than one lap)."""

    centreline: Centreline
    source: str
    errors: CentrelineErrors | None
    closure: LapClosure | None

    def to_dict(self) -> dict:
        """``report.json``'s ``centreline`` entry."""
        return {"distance": self.source, **self.centreline.to_dict(),
                "errors": self.errors.to_dict() if self.errors is not None else None,
                "lap_closure": self.closure.to_dict() if self.closure is not None else None}

    def write(self, out_dir: str | Path, plot: bool = True, table: str = "csv"
              ) -> list[Path]:
        """``centreline.csv``, ``centreline.json`` (with every sample) and (``plot``)
        ``centreline.png``; with ``table="npz"`` the samples go to ``centreline.npz``
        (:meth:`Centreline.write_npz`) and ``centreline.json`` holds ``"samples":
        null`` (for runs too long for text: about 12 us a sample as CSV and JSON).
        Raises ``ValueError`` for another ``table``."""
        if table not in ("csv", "npz"):
            raise ValueError(f"table must be 'csv' or 'npz', not {table!r}")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        c = self.centreline
        if table == "csv":
            files = [c.write_csv(out / "centreline.csv", self.errors),
                     c.write_json(out / "centreline.json", self.errors)]
        else:
            files = [c.write_npz(out / "centreline.npz", self.errors),
                     c.write_json(out / "centreline.json", self.errors, samples=False)]
        if plot:
            files.append(self.centreline.plot(out / "centreline.png", self.errors))
        return files


def analysis_centreline(result: AnalysisResult, truth: Truth | None = None, *,
                        anchors: Sequence[Sequence[float]] | np.ndarray | None = None,
                        distance_m: Sequence[float] | np.ndarray | None = None,
                        distance_source: str = "given",
                        rule: str = "euler") -> CentrelineReport | None:
    """The centreline of an analysis: the bend-corrected distance (``result.robust``,
    else CntS; or ``distance_m`` (M,), e.g. an aligned distance, reported as
    ``distance_source``) with the records' IMU yaw and pitch (stale samples
    interpolated), its errors against ``truth`` when that has positions, and the lap
    closure when ``result.lap`` holds more than one lap. None when the analysis has no
    sample or no valid IMU sample. Raises ``ValueError`` for bad anchors, rule or
    ``distance_m`` (see :func:`centreline`)."""
    d = result.distance
    if d.n_samples == 0:
        return None
    rec = result.records
    valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    yaw = rec["imu_yaw"].astype(np.float64)
    pitch = rec["imu_pitch"].astype(np.float64)
    if not np.any(valid & np.isfinite(yaw) & np.isfinite(pitch)):
        return None
    robust = result.robust
    if distance_m is not None:
        dist, source = np.asarray(distance_m, dtype=np.float64), str(distance_source)
    else:
        dist, source = ((robust.distance_m, "robust") if robust is not None
                        else (d.cnts_m, "cnts"))
    c = centreline(dist, yaw, pitch, valid, anchors=anchors, rule=rule)
    errors = (centreline_errors(c, truth, d.time_s)
              if truth is not None and truth.position_m is not None and len(truth.time_s)
              else None)
    closure = lap_closure(c, result.lap) if len(np.unique(result.lap)) > 1 else None
    return CentrelineReport(centreline=c, source=source, errors=errors, closure=closure)
