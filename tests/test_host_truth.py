"""Truth files: the centreline positions (version 2), old version 1 files still load,
and the simulator's positions agree with the pipeline and with its own IMU attitude."""

# Ref: docs/centreline.md (truth positions, frame), docs/simulator.md (truth).

import json

import numpy as np
import pytest

from odoscope.host.centreline import centreline, tool_axis
from odoscope.host.format import FormatError
from odoscope.host.truth import TRUTH_VERSION, Feature, Truth
from odoscope.sim.pig import simulate_run
from odoscope.sim.pipeline import Pipeline, Section


def small_truth(position=True) -> Truth:
    n = 5
    s = np.linspace(0.0, 1.0, n)
    z = np.zeros(n)
    return Truth(time_s=s * 2, distance_m=s, curvature=z, bend_direction_deg=z * np.nan,
                 roll_deg=z, pitch_deg=z, yaw_deg=z, wheel_distance_m=np.zeros((n, 3)),
                 counted_distance_m=np.zeros((n, 3)), lap=np.zeros(n, np.int64),
                 features=[Feature("weld", 0.5, 0.5)], meta={"circuit": "test"},
                 position_m=np.stack([s, 2 * s, -s], 1) if position else None)


def test_positions_survive_a_round_trip(tmp_path):
    t = small_truth()
    t.save(tmp_path / "t.npz")
    back = Truth.load(tmp_path / "t.npz")
    assert TRUTH_VERSION == 2
    assert np.array_equal(back.position_m, t.position_m)
    assert np.array_equal(back.distance_m, t.distance_m) and back.meta == t.meta
    t0 = small_truth(position=False)
    t0.save(tmp_path / "t0.npz")
    assert Truth.load(tmp_path / "t0.npz").position_m is None


def test_a_version_1_file_loads_without_positions(tmp_path):
    # written as version 1 did: no position_m array
    t = small_truth(position=False)
    arrays = {name: np.asarray(getattr(t, name)) for name in Truth._ARRAYS}
    np.savez_compressed(tmp_path / "old.npz", truth_version=np.array(1), **arrays,
                        features=np.array(json.dumps([f.__dict__ for f in t.features])),
                        meta=np.array(json.dumps(t.meta)))
    old = Truth.load(tmp_path / "old.npz")
    assert old.position_m is None
    assert np.array_equal(old.time_s, t.time_s) and old.features == t.features


def test_unknown_versions_and_bad_positions_are_refused(tmp_path):
    t = small_truth()
    arrays = {name: np.asarray(getattr(t, name)) for name in Truth._ARRAYS}
    extra = {"features": np.array("[]"), "meta": np.array("{}")}
    np.savez(tmp_path / "v3.npz", truth_version=np.array(3), **arrays, **extra)
    with pytest.raises(FormatError, match=r"v3.npz: truth file version 3, this reader "
                       r"knows 1, 2$"):
        Truth.load(tmp_path / "v3.npz")
    np.savez(tmp_path / "bad.npz", truth_version=np.array(2), **arrays, **extra,
             position_m=np.zeros((4, 3)))
    with pytest.raises(FormatError, match=r"bad.npz: position_m has shape \(4, 3\), "
                       r"expected \(5, 3\)$"):
        Truth.load(tmp_path / "bad.npz")


def _three_d_pipe() -> Pipeline:
    return Pipeline("3d", (Section("straight", length_m=0.6),
                           Section("elbow", angle_deg=60, radius_m=0.5, direction_deg=90),
                           Section("straight", length_m=0.5),
                           Section("elbow", angle_deg=75, radius_m=0.8, direction_deg=215),
                           Section("straight", length_m=0.4)),
                    start_heading_deg=30.0)


def test_simulated_positions_are_the_pipelines_and_its_attitude_integrates_to_them():
    pipe = _three_d_pipe()
    run = simulate_run(pipe, seed=2, slip="none", n_odometers=3)
    t = run.truth
    assert t.position_m.shape == (len(t.time_s), 3)
    assert np.array_equal(t.position_m, pipe.position(t.distance_m))
    # the same ENU sense as the attitude: the step direction is the tool axis of the
    # truth's yaw and pitch, and integrating them along the distance gives the positions
    step = np.diff(t.position_m, axis=0)
    ds = np.linalg.norm(step, axis=1)
    moving = ds > 1e-4
    u = tool_axis(t.yaw_deg, t.pitch_deg)
    mid = 0.5 * (u[1:] + u[:-1])
    cosang = np.sum(step[moving] * mid[moving], axis=1) / ds[moving] / np.linalg.norm(
        mid[moving], axis=1)
    assert np.min(cosang) > 1 - 1e-7  # second order at section boundaries
    c = centreline(t.distance_m, t.yaw_deg, t.pitch_deg, rule="arc",
                   origin_m=tuple(pipe.position(0.0)))
    assert np.max(np.abs(c.position_m - t.position_m)) < 1e-6
    # the line climbs (first elbow up) and the start heading is 30 deg
    assert t.position_m[:, 2].max() > 0.2
    assert np.degrees(np.arctan2(*step[0, 1::-1])) == pytest.approx(30.0, abs=1e-6)


def test_positions_repeat_lap_after_lap_on_a_closed_circuit():
    run = simulate_run("paper-test-circuit", laps=2, seed=1, slip="none")
    t = run.truth
    length = run.pipeline.length_m
    i = np.searchsorted(t.distance_m, [1.0, 1.0 + length])
    a = run.pipeline.position(t.distance_m[i] - [0.0, length])
    assert np.allclose(t.position_m[i], a, atol=1e-9)
    assert np.allclose(t.position_m[-1], t.position_m[0], atol=1e-3)
