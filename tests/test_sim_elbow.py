# Ref: paper sec. 2.1, eqs. (1)-(13); Table 2 (four odometers) and Table 3 (three odometers):
# Ref:   elbow 90 deg, Re = 0.381 m, r = 0.1365 m, Sd = 10 mm and 100 mm.
# Ref: docs/paper-models.md (the 100 mm column corresponds to M = 4 samples, not eq. 2's 6).
"""Tests of odoscope.sim.elbow_displacements against the paper's Tables 2 and 3."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from odoscope.sim import elbow_displacements

RE = 0.381  # elbow radius, 1.5 x 10 in
R = 0.1365  # odometer radius
ALPHA = math.pi / 2  # 90 degree elbow
TOL_MM = 0.02

# Table 2 (N = 4) and Table 3 (N = 3), millimetres, per odometer A, B, C(, D):
# real distance, distance for 100 mm sampling, distance for 10 mm sampling, and the two
# distance errors.
TABLES = {
    4: {
        "real": [384.05, 598.47, 812.88, 598.47],
        "100mm": [381.59, 594.63, 807.67, 594.63],
        "10mm": [384.04, 598.45, 812.86, 598.45],
        "err100": [2.463, 3.838, 5.213, 3.838],
        "err10": [0.011, 0.018, 0.024, 0.018],
    },
    3: {
        "real": [384.05, 705.68, 705.68],
        "100mm": [381.59, 701.15, 701.15],
        "10mm": [384.04, 705.65, 705.65],
        "err100": [2.463, 4.525, 4.525],
        "err10": [0.011, 0.021, 0.021],
    },
}


def _travel_mm(n: int, sd: float, **kw: object) -> np.ndarray:
    return elbow_displacements(n, sd, ALPHA, RE, R, **kw).sum(axis=0) * 1e3


def _arc_mm(n: int) -> np.ndarray:
    gamma = np.arange(n) * 2 * np.pi / n
    return (RE - R * np.cos(gamma)) * ALPHA * 1e3


@pytest.mark.parametrize("n", [4, 3])
def test_real_distances_match_tables_2_and_3(n: int) -> None:
    # The arc length of each odometer path, analytically and as the limit of eq. 13.
    np.testing.assert_allclose(_arc_mm(n), TABLES[n]["real"], atol=TOL_MM, rtol=0)
    fine = _travel_mm(n, 0.01, n_samples=200_000)
    np.testing.assert_allclose(fine, _arc_mm(n), atol=1e-6, rtol=0)
    np.testing.assert_allclose(fine, TABLES[n]["real"], atol=TOL_MM, rtol=0)


@pytest.mark.parametrize("n", [4, 3])
def test_10mm_column_matches_tables_2_and_3(n: int) -> None:
    d = elbow_displacements(n, 0.010, ALPHA, RE, R)
    assert d.shape == (60, n)  # eq. 2: round(598.47 / 10) = 60
    travel = d.sum(axis=0) * 1e3
    np.testing.assert_allclose(travel, TABLES[n]["10mm"], atol=TOL_MM, rtol=0)
    np.testing.assert_allclose(_arc_mm(n) - travel, TABLES[n]["err10"], atol=0.002, rtol=0)


@pytest.mark.parametrize("n", [4, 3])
def test_100mm_column_matches_tables_2_and_3_with_four_samples(n: int) -> None:
    d = elbow_displacements(n, 0.100, ALPHA, RE, R, n_samples=4)
    assert d.shape == (4, n)
    travel = d.sum(axis=0) * 1e3
    np.testing.assert_allclose(travel, TABLES[n]["100mm"], atol=TOL_MM, rtol=0)
    np.testing.assert_allclose(_arc_mm(n) - travel, TABLES[n]["err100"], atol=0.002, rtol=0)


@pytest.mark.parametrize("n", [4, 3])
def test_100mm_column_is_not_eq_2_sample_count(n: int) -> None:
    # Eq. 2 gives M = round(5.98) = 6, whose chords fall short of the arcs by about 1.1 mm
    # for A, not the tables' 2.463 mm; no M other than 4 reproduces the column.
    d = elbow_displacements(n, 0.100, ALPHA, RE, R)
    assert d.shape == (6, n)
    assert np.all(np.abs(d.sum(axis=0) * 1e3 - TABLES[n]["100mm"]) > 1.0)
    for m in (3, 5, 6, 7):
        off = np.abs(_travel_mm(n, 0.100, n_samples=m) - TABLES[n]["100mm"])
        assert np.all(off > 0.5)


@pytest.mark.parametrize(
    ("angle", "radius", "sd", "m"),
    [
        (ALPHA, RE, 0.010, 60),  # 59.85
        (ALPHA, RE, 0.100, 6),  # 5.98
        (ALPHA, 0.762, 0.010, 120),  # 119.69, Fig. 12
        (math.pi / 4, RE, 0.010, 30),  # 29.92, the test circuit's 45 degree elbows
        (2.5, 1.0, 1.0, 3),  # exactly 2.5: halves round away from zero
        (0.5, 1.0, 1.0, 1),  # exactly 0.5
        (1.4, 1.0, 1.0, 1),
    ],
)
def test_sample_count_follows_eq_2(angle: float, radius: float, sd: float, m: int) -> None:
    d = elbow_displacements(3, sd, angle, radius, 0.1)
    assert d.shape == (m, 3)
    assert m == math.floor(angle * radius / sd + 0.5)


def test_n_samples_overrides_eq_2() -> None:
    assert elbow_displacements(5, 0.010, ALPHA, RE, R, n_samples=7).shape == (7, 5)


def test_every_sample_is_the_chord_of_the_odometer_arc() -> None:
    # Odometer k runs on a circle of radius Re - r cos(gamma_k), so every step is the same
    # chord 2 (Re - r cos gamma_k) sin(alpha / 2M).
    n, m = 6, 25
    d = elbow_displacements(n, 0.01, ALPHA, RE, R, n_samples=m)
    gamma = np.arange(n) * 2 * np.pi / n
    chord = 2 * (RE - R * np.cos(gamma)) * np.sin(ALPHA / (2 * m))
    np.testing.assert_allclose(d, np.broadcast_to(chord, (m, n)), rtol=1e-12, atol=0)


def test_inner_odometer_is_shortest_and_outer_longest() -> None:
    d = elbow_displacements(4, 0.01, ALPHA, RE, R).sum(axis=0)
    assert d[0] == d.min() and d[2] == d.max()
    np.testing.assert_allclose(d[1], d[3], rtol=1e-12)
    np.testing.assert_allclose(d[1], 2 * RE * 60 * math.sin(ALPHA / 120), rtol=1e-12)


@pytest.mark.parametrize("n", [3, 4, 8])
def test_rotating_by_one_odometer_spacing_shifts_columns(n: int) -> None:
    base = elbow_displacements(n, 0.01, ALPHA, RE, R)
    turned = elbow_displacements(n, 0.01, ALPHA, RE, R, initial_rotation=2 * math.pi / n)
    np.testing.assert_allclose(turned, np.roll(base, -1, axis=1), rtol=1e-12, atol=1e-15)


def test_initial_rotation_puts_the_inside_of_the_bend_at_minus_rotation() -> None:
    # Odometer 0 at 90 degrees of rotation sits at +z, on the bend's neutral plane; the
    # odometer at tool angle 270 degrees (index 3 of 4) is then on the inside.
    d = elbow_displacements(4, 0.01, ALPHA, RE, R, initial_rotation=math.pi / 2).sum(axis=0)
    assert int(np.argmin(d)) == 3 and int(np.argmax(d)) == 1


def _msg(text: str) -> str:
    return "^" + re.escape(text) + "$"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_odometers": 0}, "n_odometers must be a positive integer, got 0"),
        ({"n_odometers": 3.0}, "n_odometers must be a positive integer, got 3.0"),
        ({"n_odometers": True}, "n_odometers must be a positive integer, got True"),
        ({"sampling_distance": 0.0}, "sampling_distance must be positive, got 0.0"),
        ({"sampling_distance": math.nan}, "sampling_distance must be a finite number, got nan"),
        ({"elbow_angle": -1.0}, "elbow_angle must be positive, got -1.0"),
        ({"elbow_angle": "90"}, "elbow_angle must be a finite number, got '90'"),
        ({"elbow_radius": math.inf}, "elbow_radius must be a finite number, got inf"),
        ({"odometer_radius": 0.0}, "odometer_radius must be positive, got 0.0"),
        (
            {"elbow_radius": 0.1},
            "elbow_radius must be larger than odometer_radius, got 0.1 <= 0.1365",
        ),
        ({"initial_rotation": math.inf}, "initial_rotation must be a finite number, got inf"),
        ({"n_samples": 0}, "n_samples must be a positive integer, got 0"),
        (
            {"sampling_distance": 1.0, "elbow_angle": 1.0, "elbow_radius": 0.4},
            "elbow arc length 0.4 m is shorter than half the sampling distance 1.0 m: "
            "eq. 2 gives M = 0 samples",
        ),
    ],
)
def test_bad_arguments_raise_value_error(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {
        "n_odometers": 3,
        "sampling_distance": 0.01,
        "elbow_angle": ALPHA,
        "elbow_radius": RE,
        "odometer_radius": R,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=_msg(message)):
        elbow_displacements(**args)  # type: ignore[arg-type]


def test_numpy_scalars_are_accepted() -> None:
    d = elbow_displacements(np.int64(3), np.float64(0.01), np.float32(ALPHA), RE, R)
    assert d.shape == (60, 3) and d.dtype == np.float64
