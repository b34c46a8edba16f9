# Ref: paper sec. 2.2 "Model to Obtain Curvature as a Function of Odometer Displacement":
# Ref:   eq. (14) K from four odometers, eq. (15) tan(phi) from four odometers,
# Ref:   eq. (16) K from three odometers, eq. (17) tan(phi) from three odometers;
# Ref:   Figs. 8-12 (simulated elbows), sec. 3 "worst-case scenario" (A = Sd, B = C = 0).
# Ref: docs/paper-models.md (curvature model): d_i = s0 (1 - K r cos(theta_i - phi)).
# Ref: docs/paper-models.md (conventions, lettering of eq. 14, the radius r).
"""Curvature and its direction from one row of odometer displacements per sample.

Model (docs/paper-models.md): odometer ``i`` at angle ``theta_i`` on radius ``r`` travels
``d_i = s0 (1 - K r cos(theta_i - phi))`` while the centreline advances ``s0`` along an arc
of curvature ``K``; ``phi`` is the direction of the centre of curvature in the tool frame.
With three unknowns per sample, ``s0``, ``u = s0 K r cos(phi)``, ``v = s0 K r sin(phi)``,
the model is linear: ``d_i = s0 - u cos(theta_i) - v sin(theta_i)``.

The paper's closed forms (eqs. 14-17) solve it exactly for 3 and 4 equally spaced
odometers; any other layout (N >= 3) uses least squares through a pseudo-inverse computed
once per call. Rows are processed in blocks of a few thousand with elementwise numpy only
(least squares sums its N products column by column), so every row's result depends on
that row alone, not on the block or its place in memory: no Python per row.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from numbers import Real
from typing import Literal

import numpy as np

__all__ = ["curvature"]

_TWO_PI = 2.0 * math.pi
_SQRT3_2 = math.sqrt(3.0) / 2.0

Method = Literal["auto", "closed", "lstsq"]

_BLOCK = 1 << 13  # rows per block: keeps the elementwise temporaries in cache


def _finish(
    k_sq: np.ndarray,
    ny: np.ndarray,
    nx: np.ndarray,
    zero: np.ndarray,
    scale: np.ndarray | float,
    k_out: np.ndarray,
    phi_out: np.ndarray,
) -> None:
    """Write K = sqrt(k_sq) / scale and phi = atan2(-ny, -nx) on [0, 2 pi) into the outputs.

    The kernels hand over the negated components (free for them) because atan2(-y, -x) + pi
    lands on (0, 2 pi] without a data-dependent fix-up. Rows with K = 0 get phi = 0 (also
    for signed zeros); rows flagged in ``zero`` (no net travel) get K = 0 and phi = NaN.
    ``k_sq`` is overwritten.
    """
    np.sqrt(k_sq, out=k_sq)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(k_sq, scale, out=k_out)
    np.arctan2(ny, nx, out=phi_out)
    phi_out += math.pi
    phi_out[phi_out >= _TWO_PI] = 0.0
    phi_out[k_sq == 0.0] = 0.0
    if zero.any():
        k_out[zero] = 0.0
        phi_out[zero] = np.nan


def _closed_3(d: np.ndarray, r: float, k_out: np.ndarray, phi_out: np.ndarray) -> None:
    """Eqs. 16-17, odometers A, B, C at 0, 120, 240 degrees."""
    a, b, c = d[:, 0], d[:, 1], d[:, 2]
    total = a + b
    total += c
    # Eq. 17's components along A and B, K_a = K cos(theta_A - phi) and K_b = K cos(theta_B
    # - phi), are (S - 3A) / (r S) and (S - 3B) / (r S) with S = A + B + C. Their common
    # factor 1 / (r S) is replaced by -S, which keeps tan(phi)'s numerator and denominator
    # with known signs (arctan2 picks the quadrant, also in reverse travel), no division.
    nka = a * 3.0
    nka -= total
    nka *= total  # -K_a r S^2
    nkb = b * 3.0
    nkb -= total
    nkb *= total  # -K_b r S^2
    ny = nka * 0.5
    ny += nkb  # -(K_b + 0.5 K_a) r S^2
    nx = nka
    nx *= _SQRT3_2  # -0.866 K_a r S^2
    # Eq. 16, K = 2 sqrt(A^2 + B^2 + C^2 - AB - AC - BC) / (r (A + B + C)): the radicand
    # is (p^2 + p q + q^2) / 3 for p = S - 3A, q = S - 3B, that is |(nx, ny)|^2 / (3 S^2).
    k_sq = nx * nx
    k_sq += ny * ny
    scale = total * total
    scale *= _SQRT3_2 * r
    _finish(k_sq, ny, nx, total == 0.0, scale, k_out, phi_out)


def _closed_4(d: np.ndarray, r: float, k_out: np.ndarray, phi_out: np.ndarray) -> None:
    """Eqs. 14-15, odometers A, B, C, D at 0, 90, 180, 270 degrees (A, C and B, D opposite)."""
    a, b, c, dd = d[:, 0], d[:, 1], d[:, 2], d[:, 3]
    sac = a + c
    sbd = b + dd
    # Each opposite pair's sum is twice its estimate of s0; a pair whose sum is zero borrows
    # the other pair's sum (both zero means zero total, handled in _finish).
    den_ac = np.where(sac == 0.0, sbd, sac)
    den_bd = np.where(sbd == 0.0, sac, sbd)
    with np.errstate(divide="ignore", invalid="ignore"):
        nkx = (a - c) / den_ac  # -K r cos(phi)
        nky = (b - dd) / den_bd  # -K r sin(phi)
    k_sq = nkx * nkx
    k_sq += nky * nky  # (K r)^2, eq. 14
    _finish(k_sq, nky, nkx, (sac + sbd) == 0.0, r, k_out, phi_out)  # eq. 15


def _design(angles: np.ndarray) -> np.ndarray:
    """Rows [1, -cos(theta_i), -sin(theta_i)]: d = G @ (s0, u, v)."""
    return np.stack([np.ones_like(angles), -np.cos(angles), -np.sin(angles)], axis=1)


def _row_dot(d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``d @ w`` for every row of ``d``, summed column by column in order: the same bits
    for a row whatever the block it is in and wherever the block lies in memory (a BLAS
    matrix-vector product may round differently with the alignment of its operand)."""
    acc = d[:, 0] * w[0]
    for i in range(1, len(w)):
        acc += d[:, i] * w[i]
    return acc


def _lstsq(
    d: np.ndarray, r: float, pinv: np.ndarray, k_out: np.ndarray, phi_out: np.ndarray
) -> None:
    """Least squares on the model, ``pinv`` (3, N) the design's pseudo-inverse with its u and
    v rows negated."""
    s0 = _row_dot(d, pinv[0])
    # The u and v rows of the pseudo-inverse are orthogonal to (1, ..., 1), so they may act
    # on the displacements relative to odometer 0: equal displacements then give exactly
    # u = v = 0 (K = 0) instead of rounding noise.
    rel = d - d[:, :1]
    nu = _row_dot(rel, pinv[1])
    nv = _row_dot(rel, pinv[2])
    k_sq = nu * nu
    k_sq += nv * nv  # (s0 K r)^2
    # s0 of displacements that sum to zero is only zero to rounding here: K r >= 1e12 counts
    # as no net travel.
    s0_sq = s0 * s0
    zero = s0_sq <= k_sq * 1e-24
    # The factor s0 makes phi independent of the sign of travel, as in _closed_3.
    nu *= s0
    nv *= s0
    scale = np.abs(s0, out=s0_sq)
    scale *= r
    _finish(k_sq, nv, nu, zero, scale, k_out, phi_out)


def _blocks(
    d: np.ndarray, kernel: Callable[[np.ndarray, np.ndarray, np.ndarray], None]
) -> tuple[np.ndarray, np.ndarray]:
    """Run ``kernel(block, k_out, phi_out)`` over blocks of rows into fresh outputs."""
    m = d.shape[0]
    k = np.empty(m)
    phi = np.empty(m)
    for i in range(0, m, _BLOCK):
        kernel(d[i : i + _BLOCK], k[i : i + _BLOCK], phi[i : i + _BLOCK])
    return k, phi


def _blocks_lstsq(d: np.ndarray, r: float, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pinv = np.linalg.pinv(_design(angles))  # once per call
    pinv[1:] *= -1.0
    return _blocks(d, lambda blk, ko, po: _lstsq(blk, r, pinv, ko, po))


def curvature(
    displacements: np.ndarray,
    odometer_radius: float,
    odometer_angles: np.ndarray | None = None,
    *,
    method: Method = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """Curvature K (1/m) and its direction phi (rad) for every sample (row).

    Args:
        displacements: array-like of shape ``(M, N)``, N >= 3: the distance each odometer
            travelled during each sample (metres, or any unit common to all odometers:
            K depends on ratios only). Not modified.
        odometer_radius: r in metres (> 0), radial position of the odometer contacts; the
            same r as in :func:`odoscope.sim.elbow_displacements`.
        odometer_angles: N angles in radians of the odometers in the tool frame, counted in
            the same sense as the columns; default ``2 pi i / N`` (odometer 0 at angle 0).
        method: ``"auto"`` (default) uses eqs. 16-17 for N = 3 and eqs. 14-15 for N = 4
            when ``odometer_angles`` is None, least squares otherwise; ``"closed"`` insists
            on the closed forms; ``"lstsq"`` always uses least squares.

    Returns:
        ``(K, phi)``, two ``float64`` arrays of shape ``(M,)``. ``K >= 0``; ``phi`` in
        ``[0, 2 pi)`` is the direction of the centre of curvature in the tool frame (phi =
        theta_i when odometer i runs on the inside of the bend). Multiplying every row by a
        negative factor (reverse travel) leaves both unchanged. Rows without the
        information: equal displacements give ``K = 0``, ``phi = 0``; a row without net
        travel gives ``K = 0``, ``phi = NaN`` (closed forms: displacements summing to
        exactly zero; least squares: ``|s0| <= 1e-12 |s0 K r|``, i.e. ``K r >= 1e12``);
        a NaN displacement gives NaN in that row. No warning is emitted. With four
        odometers, eq. 14 divides each opposite pair's difference by that pair's sum; a
        pair summing to zero borrows the other pair's sum.

    Raises:
        ValueError: on a bad shape, N < 3, a radius that is not positive and finite,
            angles that do not match N or do not hold three distinct directions, or an
            unknown or inapplicable method.
    """
    d = np.asarray(displacements, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"displacements must have shape (M, N), got shape {d.shape}")
    n = d.shape[1]
    if n < 3:
        raise ValueError(f"curvature needs at least 3 odometers, got N = {n}")
    if isinstance(odometer_radius, bool) or not isinstance(odometer_radius, Real):
        raise ValueError(f"odometer_radius must be a positive number, got {odometer_radius!r}")
    r = float(odometer_radius)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"odometer_radius must be a positive number, got {odometer_radius!r}")
    if method not in ("auto", "closed", "lstsq"):
        raise ValueError(f"method must be 'auto', 'closed' or 'lstsq', got {method!r}")

    if odometer_angles is not None:
        angles = np.asarray(odometer_angles, dtype=np.float64)
        if angles.shape != (n,):
            raise ValueError(
                f"odometer_angles must have shape ({n},) to match displacements, "
                f"got shape {angles.shape}"
            )
        if not np.all(np.isfinite(angles)):
            raise ValueError("odometer_angles must be finite")
        if np.linalg.matrix_rank(_design(angles)) < 3:
            raise ValueError("odometer_angles must hold at least 3 distinct directions")
        if method == "closed":
            raise ValueError("method 'closed' needs the default equally spaced odometer_angles")
        return _blocks_lstsq(d, r, angles)

    if method == "closed" and n not in (3, 4):
        raise ValueError(f"method 'closed' needs N = 3 or 4 odometers, got N = {n}")
    if method != "lstsq" and n == 3:
        return _blocks(d, lambda blk, ko, po: _closed_3(blk, r, ko, po))
    if method != "lstsq" and n == 4:
        return _blocks(d, lambda blk, ko, po: _closed_4(blk, r, ko, po))
    return _blocks_lstsq(d, r, np.arange(n, dtype=np.float64) * (_TWO_PI / n))
