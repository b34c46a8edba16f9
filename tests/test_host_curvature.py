# Ref: paper sec. 2.2, eqs. (14)-(15) (four odometers) and (16)-(17) (three odometers);
# Ref:   Figs. 8-11 (K = 2.6246 1/m at initial rotations 0, 90, 180, 270 deg), Fig. 12
# Ref:   (Re = 0.762 m, K = 1.3123 1/m), sec. 3 worst case (A = Sd, B = C = 0: 14.65 1/m).
# Ref: docs/paper-models.md (curvature model): d_i = s0 (1 - K r cos(theta_i - phi)).
"""Tests of odoscope.host.curvature: the paper's figures, closed forms vs. least squares."""

from __future__ import annotations

import importlib
import math
import re
import warnings

import numpy as np
import pytest

from odoscope.host import curvature
from odoscope.sim import elbow_displacements

R = 0.1365  # odometer radius, m
RE = 0.381  # elbow radius of the test circuit, m
SD = 0.010  # sampling distance, m


def _angle_error(a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
    """Absolute circular difference in radians."""
    return np.abs((np.asarray(a) - b + math.pi) % (2 * math.pi) - math.pi)


def _model(
    s0: np.ndarray, k: np.ndarray, phi: np.ndarray, angles: np.ndarray, r: float = R
) -> np.ndarray:
    """d_i = s0 (1 - K r cos(theta_i - phi)), one row per sample."""
    return s0[:, None] * (1 - k[:, None] * r * np.cos(angles[None, :] - phi[:, None]))


def _random_model_rows(
    rng: np.random.Generator, m: int, angles: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = rng.uniform(0.0, 7.0, m)  # K r < 1: every odometer moves forward
    phi = rng.uniform(0.0, 2 * math.pi, m)
    s0 = rng.uniform(0.005, 0.02, m)
    return _model(s0, k, phi, angles), k, phi


def _equal_angles(n: int) -> np.ndarray:
    return np.arange(n) * 2 * math.pi / n


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("rotation_deg", [0, 90, 180, 270])
def test_figs_8_to_11_curvature_and_phi_follow_rotation(n: int, rotation_deg: int) -> None:
    rotation = math.radians(rotation_deg)
    d = elbow_displacements(n, SD, math.pi / 2, RE, R, rotation)
    k, phi = curvature(d, R)
    assert k.shape == phi.shape == (60,)
    np.testing.assert_allclose(k, 2.6246, atol=1e-3, rtol=0)
    np.testing.assert_allclose(k, 1 / RE, rtol=1e-12)
    # The centre of curvature is at world angle 0; the tool is turned by +rotation, so in
    # the tool frame it lies at -rotation: phi = (-rotation) mod 2 pi, constant along the bend.
    assert np.all(_angle_error(phi, -rotation) < 1e-9)
    assert np.all((phi >= 0) & (phi < 2 * math.pi))


@pytest.mark.parametrize("n", [3, 4, 5, 8])
@pytest.mark.parametrize("rotation_deg", [17.0, 123.4, 301.0, -45.0])
def test_phi_is_minus_rotation_for_any_rotation(n: int, rotation_deg: float) -> None:
    rotation = math.radians(rotation_deg)
    d = elbow_displacements(n, SD, math.pi / 4, RE, R, rotation)
    k, phi = curvature(d, R)
    np.testing.assert_allclose(k, 1 / RE, rtol=1e-9)
    assert np.all(_angle_error(phi, -rotation) < 1e-9)


def test_fig_12_larger_radius_gives_half_the_curvature() -> None:
    d = elbow_displacements(3, SD, math.pi / 2, 0.762, R, math.pi / 2)
    assert d.shape == (120, 3)
    k, phi = curvature(d, R)
    np.testing.assert_allclose(k, 1.3123, atol=1e-3, rtol=0)
    assert np.all(_angle_error(phi, 3 * math.pi / 2) < 1e-9)


def test_worst_case_one_odometer_moves_sd_two_slip() -> None:
    k, phi = curvature(np.array([[SD, 0.0, 0.0]]), R)
    np.testing.assert_allclose(k, 14.65, atol=5e-3, rtol=0)
    np.testing.assert_allclose(k, 2 / R, rtol=1e-12)
    # A looks like the outside of the bend: the centre is opposite A.
    np.testing.assert_allclose(phi, math.pi, rtol=1e-12)
    # 14.65 1/m fixes eq. 16's r at 2 / 14.65 = 0.1365 m, the odometer radius.
    assert abs(2 / 14.65 - R) < 1e-4


def test_worst_case_with_more_equally_spaced_odometers_is_2_over_r_in_least_squares() -> None:
    for n in (3, 5, 6, 8):
        row = np.zeros((1, n))
        row[0, 0] = SD
        k, _ = curvature(row, R, method="lstsq")
        np.testing.assert_allclose(k, 2 / R, rtol=1e-12)


def test_lstsq_equals_eqs_16_17_on_random_rows() -> None:
    rng = np.random.default_rng(16)
    d = rng.uniform(0.0, 0.02, (5000, 3))
    k_closed, phi_closed = curvature(d, R)
    k_ls, phi_ls = curvature(d, R, method="lstsq")
    np.testing.assert_allclose(k_ls, k_closed, rtol=1e-9)
    assert np.all(_angle_error(phi_ls, phi_closed) < 1e-9)


def test_lstsq_equals_eqs_14_15_on_model_consistent_random_rows() -> None:
    # Four odometers over-determine the model by one: rows with A + C = B + D fit it exactly.
    rng = np.random.default_rng(14)
    d = rng.uniform(0.0, 0.02, (5000, 4))
    d -= ((d[:, 0] - d[:, 1] + d[:, 2] - d[:, 3]) / 4)[:, None] * np.array([1, -1, 1, -1])
    k_closed, phi_closed = curvature(d, R)
    k_ls, phi_ls = curvature(d, R, method="lstsq")
    np.testing.assert_allclose(k_ls, k_closed, rtol=1e-9)
    assert np.all(_angle_error(phi_ls, phi_closed) < 1e-9)


def test_eq_14_differs_from_lstsq_when_opposite_pairs_disagree() -> None:
    # Eq. 14 normalises each opposite pair by its own sum; least squares by the mean of all.
    row = np.array([[SD, 0.0, 0.0, 0.0]])
    k_closed, phi_closed = curvature(row, R)
    k_ls, phi_ls = curvature(row, R, method="lstsq")
    np.testing.assert_allclose(k_closed, 1 / R, rtol=1e-12)
    np.testing.assert_allclose(k_ls, 2 / R, rtol=1e-12)
    np.testing.assert_allclose([phi_closed[0], phi_ls[0]], math.pi, rtol=1e-12)


@pytest.mark.parametrize("n", [3, 4])
def test_closed_forms_recover_model_parameters(n: int) -> None:
    rng = np.random.default_rng(n)
    d, k_true, phi_true = _random_model_rows(rng, 3000, _equal_angles(n))
    k, phi = curvature(d, R, method="closed")
    np.testing.assert_allclose(k, k_true, rtol=1e-9, atol=1e-12)
    assert np.all(_angle_error(phi, phi_true) < 1e-9)


def test_eight_odometers_exact_on_model_data() -> None:
    rng = np.random.default_rng(8)
    d, k_true, phi_true = _random_model_rows(rng, 3000, _equal_angles(8))
    k, phi = curvature(d, R)
    np.testing.assert_allclose(k, k_true, rtol=1e-9, atol=1e-12)
    assert np.all(_angle_error(phi, phi_true) < 1e-9)


def test_arbitrary_angles_exact_on_model_data() -> None:
    rng = np.random.default_rng(5)
    angles = np.radians([0.0, 80.0, 170.0, 200.0, 310.0])
    d, k_true, phi_true = _random_model_rows(rng, 3000, angles)
    k, phi = curvature(d, R, angles)
    np.testing.assert_allclose(k, k_true, rtol=1e-9, atol=1e-12)
    assert np.all(_angle_error(phi, phi_true) < 1e-9)


def test_explicit_equal_angles_match_the_default() -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(0.005, 0.015, (500, 3))
    k0, phi0 = curvature(d, R)
    k1, phi1 = curvature(d, R, _equal_angles(3))
    np.testing.assert_allclose(k1, k0, rtol=1e-9)
    assert np.all(_angle_error(phi1, phi0) < 1e-9)


def test_many_rows_across_blocks_match_model() -> None:
    rng = np.random.default_rng(99)
    for n in (3, 4, 6):
        d, k_true, phi_true = _random_model_rows(rng, 3 * 8192 + 17, _equal_angles(n))
        k, phi = curvature(d, R)
        np.testing.assert_allclose(k, k_true, rtol=1e-9, atol=1e-12)
        assert np.all(_angle_error(phi, phi_true) < 1e-9)


@pytest.mark.parametrize("n", [3, 4, 5, 8])
@pytest.mark.parametrize("method", ["auto", "lstsq"])
def test_straight_gives_zero_curvature_and_zero_phi(n: int, method: str) -> None:
    d = np.repeat(np.array([[0.01], [0.0123], [-0.01], [3.0]]), n, axis=1)
    k, phi = curvature(d, R, method=method)  # type: ignore[arg-type]
    assert np.all(k == 0.0)
    assert np.all(phi == 0.0)


@pytest.mark.parametrize("n", [3, 4, 8])
def test_zero_total_gives_zero_curvature_and_nan_phi_without_warnings(n: int) -> None:
    rows = np.zeros((3, n))
    rows[1, 0], rows[1, 1] = SD, -SD  # opposite moves cancel
    rows[2, 0], rows[2, n // 2] = SD, -SD
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for method in ("auto", "lstsq"):
            k, phi = curvature(rows, R, method=method)  # type: ignore[arg-type]
            assert np.all(k == 0.0)
            assert np.all(np.isnan(phi))


@pytest.mark.parametrize("n", [3, 4, 8])
def test_reverse_travel_gives_same_curvature_and_direction(n: int) -> None:
    rng = np.random.default_rng(7)
    d, _, _ = _random_model_rows(rng, 200, _equal_angles(n))
    k_fwd, phi_fwd = curvature(d, R)
    k_rev, phi_rev = curvature(-d, R)
    np.testing.assert_allclose(k_rev, k_fwd, rtol=1e-12)
    assert np.all(_angle_error(phi_rev, phi_fwd) < 1e-12)


def test_units_cancel_in_curvature() -> None:
    rng = np.random.default_rng(11)
    d, _, _ = _random_model_rows(rng, 100, _equal_angles(3))
    counts = np.round(d / 12.5e-6)  # encoder counts at 0.0125 mm/count
    k_m, phi_m = curvature(counts * 12.5e-6, R)
    k_c, phi_c = curvature(counts.astype(np.int64), R)
    np.testing.assert_allclose(k_c, k_m, rtol=1e-12)
    assert np.all(_angle_error(phi_c, phi_m) < 1e-12)


def test_nan_row_gives_nan_and_leaves_other_rows() -> None:
    d = np.array([[SD, SD, SD], [math.nan, SD, SD], [SD, 0.0, 0.0]])
    k, phi = curvature(d, R)
    assert k[0] == 0.0 and math.isnan(k[1]) and math.isnan(phi[1])
    np.testing.assert_allclose(k[2], 2 / R, rtol=1e-12)


def test_input_is_not_modified_and_lists_are_accepted() -> None:
    d = np.array([[0.010, 0.009, 0.011], [0.010, 0.010, 0.010]])
    before = d.copy()
    k, phi = curvature(d, R)
    np.testing.assert_array_equal(d, before)
    k_list, phi_list = curvature(d.tolist(), R)
    np.testing.assert_array_equal(k_list, k)
    np.testing.assert_array_equal(phi_list, phi)
    assert k.dtype == phi.dtype == np.float64


def test_empty_input_gives_empty_output() -> None:
    k, phi = curvature(np.zeros((0, 3)), R)
    assert k.shape == phi.shape == (0,)


def test_module_and_function_share_the_name() -> None:
    # odoscope.host.curvature is the function; the module is reachable through importlib.
    module = importlib.import_module("odoscope.host.curvature")
    assert module.curvature is curvature


def _msg(text: str) -> str:
    return "^" + re.escape(text) + "$"


@pytest.mark.parametrize(
    ("displacements", "radius", "angles", "method", "message"),
    [
        (np.zeros(3), R, None, "auto", "displacements must have shape (M, N), got shape (3,)"),
        (
            np.zeros((2, 3, 1)),
            R,
            None,
            "auto",
            "displacements must have shape (M, N), got shape (2, 3, 1)",
        ),
        (np.zeros((5, 2)), R, None, "auto", "curvature needs at least 3 odometers, got N = 2"),
        (np.zeros((5, 3)), 0.0, None, "auto", "odometer_radius must be a positive number, got 0.0"),
        (
            np.zeros((5, 3)),
            -R,
            None,
            "auto",
            "odometer_radius must be a positive number, got -0.1365",
        ),
        (
            np.zeros((5, 3)),
            math.nan,
            None,
            "auto",
            "odometer_radius must be a positive number, got nan",
        ),
        (
            np.zeros((5, 3)),
            "0.1",
            None,
            "auto",
            "odometer_radius must be a positive number, got '0.1'",
        ),
        (
            np.zeros((5, 3)),
            R,
            np.zeros(4),
            "auto",
            "odometer_angles must have shape (3,) to match displacements, got shape (4,)",
        ),
        (np.zeros((5, 3)), R, [0.0, 1.0, math.inf], "auto", "odometer_angles must be finite"),
        (
            np.zeros((5, 3)),
            R,
            [0.0, 2 * math.pi, math.pi],
            "auto",
            "odometer_angles must hold at least 3 distinct directions",
        ),
        (
            np.zeros((5, 3)),
            R,
            None,
            "fast",
            "method must be 'auto', 'closed' or 'lstsq', got 'fast'",
        ),
        (
            np.zeros((5, 5)),
            R,
            None,
            "closed",
            "method 'closed' needs N = 3 or 4 odometers, got N = 5",
        ),
        (
            np.zeros((5, 3)),
            R,
            _equal_angles(3),
            "closed",
            "method 'closed' needs the default equally spaced odometer_angles",
        ),
    ],
)
def test_bad_inputs_raise_value_error(
    displacements: np.ndarray,
    radius: float,
    angles: object,
    method: str,
    message: str,
) -> None:
    with pytest.raises(ValueError, match=_msg(message)):
        curvature(displacements, radius, angles, method=method)  # type: ignore[arg-type]
