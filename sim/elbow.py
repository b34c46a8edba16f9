# Ref: paper sec. 2.1 "Odometer Displacement Model", eqs. (1)-(13): elbow centreline (1)-(6),
# Ref:   initial circle of odometers (7)-(10), translation and rotation (11)-(12), Euclidean
# Ref:   step of each vertex (13); Tables 2 (N = 4) and 3 (N = 3); Table 1 (model variables).
# Ref: docs/paper-models.md (conventions, the M = 4 finding for the tables' 100 mm column).
"""Displacement of N odometers through an elbow: the paper's model, eqs. 1-13.

The elbow lies in the xy-plane, starts at the origin heading +y and bends toward +x about
the z-axis; its centre of curvature is at ``(Re, 0, 0)``. The odometers sit on a circle of
radius ``r`` in the xz-plane at ``gamma_k = k 2 pi / N + initial_rotation``, so odometer 0
with no rotation is at ``+x``, on the inside of the bend. The circle is carried along the
centreline by the homogeneous transforms of eqs. 11-12 and the displacement of odometer
``n`` in sample ``m`` is the straight-line (chord) distance between its positions at
samples ``m - 1`` and ``m`` (eq. 13).
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np

__all__ = ["elbow_displacements"]


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return float(value)


def _count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _eq2_samples(arc_length: float, sampling_distance: float) -> int:
    """Eq. 2, ``M = round(Le / Sd)``, rounding halves away from zero (the ratio is > 0)."""
    return math.floor(arc_length / sampling_distance + 0.5)


def elbow_displacements(
    n_odometers: int,
    sampling_distance: float,
    elbow_angle: float,
    elbow_radius: float,
    odometer_radius: float,
    initial_rotation: float = 0.0,
    *,
    n_samples: int | None = None,
) -> np.ndarray:
    """Per-sample displacement of each odometer through an elbow (paper eqs. 1-13).

    Args:
        n_odometers: N, odometers equally spaced on the circle (>= 1).
        sampling_distance: Sd in metres (> 0); sets M through eq. 2.
        elbow_angle: alpha_e in radians (> 0), the bend angle.
        elbow_radius: Re in metres, radius of the centreline; must exceed ``odometer_radius``.
        odometer_radius: r in metres (> 0), distance of the wheels' contact from the axis.
        initial_rotation: Ri in radians, added to every ``gamma_k`` (eq. 7); positive turns
            the odometer circle from +x toward +z.
        n_samples: overrides M (eq. 2) when given (>= 1); ``sampling_distance`` is then only
            validated, not used.

    Returns:
        ``float64`` array of shape ``(M, N)``: row ``m`` holds the chord distance, in
        metres, travelled by each odometer from centreline sample ``m`` to ``m + 1`` (the
        centreline is sampled at ``beta_k = k alpha_e / M``, ``k = 0..M``, eq. 3). Column
        ``n`` is odometer ``n`` at ``gamma_n``; a row sum of column ``n`` approaches the arc
        length ``(Re - r cos gamma_n) alpha_e`` as M grows.

    Raises:
        ValueError: on a non-positive or non-finite argument, ``elbow_radius <=
            odometer_radius``, or an elbow shorter than half a sampling distance (M = 0).
    """
    n = _count("n_odometers", n_odometers)
    sd = _positive("sampling_distance", sampling_distance)
    alpha = _positive("elbow_angle", elbow_angle)
    re = _positive("elbow_radius", elbow_radius)
    r = _positive("odometer_radius", odometer_radius)
    if (
        isinstance(initial_rotation, bool)
        or not isinstance(initial_rotation, Real)
        or (not math.isfinite(initial_rotation))
    ):
        raise ValueError(f"initial_rotation must be a finite number, got {initial_rotation!r}")
    if re <= r:
        raise ValueError(f"elbow_radius must be larger than odometer_radius, got {re!r} <= {r!r}")

    # Eqs. 1-2: centreline arc length and number of samples.
    le = alpha * re
    if n_samples is None:
        m = _eq2_samples(le, sd)
        if m < 1:
            raise ValueError(
                f"elbow arc length {le!r} m is shorter than half the sampling distance "
                f"{sd!r} m: eq. 2 gives M = 0 samples"
            )
    else:
        m = _count("n_samples", n_samples)

    # Eqs. 3-6: centreline samples.
    k = np.arange(m + 1, dtype=np.float64)
    beta = k * alpha / m
    xe = re * (1.0 - np.cos(beta))
    ye = re * np.sin(beta)
    ze = np.zeros_like(beta)

    # Eqs. 7-10: initial circle in the xz-plane, homogeneous coordinates (4, N).
    gamma = np.arange(n, dtype=np.float64) * (2.0 * np.pi / n) + float(initial_rotation)
    pp = np.stack([r * np.cos(gamma), np.zeros(n), r * np.sin(gamma), np.ones(n)])

    # Eqs. 11-12: P = Te Rz Pp per sample. Rz turns the circle about z by -beta so that its
    # normal (+y at the entry) stays on the centreline tangent (sin beta, cos beta, 0).
    a = np.cos(beta)
    b = np.sin(beta)
    te = np.zeros((m + 1, 4, 4))
    te[:, 0, 0] = te[:, 1, 1] = te[:, 2, 2] = te[:, 3, 3] = 1.0
    te[:, 0, 3] = xe
    te[:, 1, 3] = ye
    te[:, 2, 3] = ze
    rz = np.zeros((m + 1, 4, 4))
    rz[:, 0, 0] = a
    rz[:, 0, 1] = b
    rz[:, 1, 0] = -b
    rz[:, 1, 1] = a
    rz[:, 2, 2] = rz[:, 3, 3] = 1.0
    p = te @ rz @ pp  # (M + 1, 4, N)

    # Eq. 13: Euclidean distance between consecutive positions of each vertex.
    delta = np.diff(p[:, :3, :], axis=0)  # (M, 3, N)
    return np.sqrt(np.einsum("mcn,mcn->mn", delta, delta))
