"""host/creep_scale.py: the creep scale from the IMU turn and the odometer curvature.

Synthetic runs are built here from the geometry alone (straights and 45 deg bends,
exact curvature per sample, heading from the arc, a known creep on every step), so the
expected scale is ``1 - creep`` by construction; one short simulated lap without slip
checks that the method adds no bias on the real pipeline of simulation and analysis.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from odoscope.host.creep_scale import (
    CSV_COLUMNS,
    USED,
    clean_steps,
    creep_scale,
    estimate_creep_scale,
)

SD = 0.01
R_ODO = 0.1365
K45 = 1.0 / 0.381


def synthetic(n_bends: int = 12, straight_m: float = 2.0, radius_m: float = 0.381,
              angle_deg: float = 45.0, creep=0.0, yaw_noise: float = 0.0,
              pitch_noise: float = 0.0, seed: int = 0, speed: float = 0.5,
              gap_m: float | None = None) -> dict:
    """Samples every SD of true distance over straights and bends (horizontal, all
    turning left). ``creep``: a number or a function of the true distance. Returns the
    arrays for estimate_creep_scale plus the truth."""
    k = 1.0 / radius_m
    arc = math.radians(angle_deg) * radius_m
    gaps = [straight_m if gap_m is None else gap_m] * n_bends
    edges = []
    pos = straight_m
    for i in range(n_bends):
        edges.append((pos, pos + arc))
        pos += arc + (gaps[i] if i + 1 < n_bends else straight_m)
    total = pos
    m = round(total / SD)
    s = SD * np.arange(1, m + 1)
    s0 = s - SD
    inside = np.zeros(m)
    turned = np.zeros(m)  # arc length of bends up to s
    for a, b in edges:
        inside += np.clip(np.minimum(s, b) - np.maximum(s0, a), 0.0, None)
        turned += np.clip(np.minimum(s, b) - a, 0.0, b - a)
    kk = k * inside / SD
    rng = np.random.default_rng(seed)
    yaw = np.degrees(k * turned) + rng.normal(0.0, yaw_noise, m) if yaw_noise else \
        np.degrees(k * turned)
    pitch = rng.normal(0.0, pitch_noise, m) if pitch_noise else np.zeros(m)
    c = creep(s - SD / 2) if callable(creep) else np.full(m, float(creep))
    ds = SD * (1.0 - c)
    bends = []
    for a, b in edges:
        idx = np.flatnonzero(inside > 0.5 * SD)
        idx = idx[(s[idx] > a) & (s0[idx] < b)]
        bends.append((int(idx[0]), int(idx[-1])))
    return {"time_s": s / speed, "ds_m": ds, "clean": np.ones(m, bool), "k": kk,
            "yaw_deg": yaw, "pitch_deg": pitch, "bends": bends, "true_m": s}


def run(d: dict, **kw):
    return estimate_creep_scale(d["time_s"], d["ds_m"], d["clean"], d["k"], d["yaw_deg"],
                                d["pitch_deg"], d["bends"], odometer_radius_m=R_ODO, **kw)


def test_known_common_creep_is_recovered_exactly_without_imu_noise():
    d = synthetic(creep=0.02)
    cs = run(d)
    assert cs.flag is None and cs.method == "global"
    assert cs.n_used == 12
    for b in cs.bends:
        assert b.status == USED
        assert b.scale == pytest.approx(0.98, abs=2e-4)
        assert b.imu_turn_deg == pytest.approx(45.0, abs=0.01)
        assert b.curvature_1_m == pytest.approx(K45, rel=1e-9)
        assert b.odometer_arc_m == pytest.approx(0.98 * 0.381 * math.pi / 4, rel=2e-4)
    assert cs.global_scale == pytest.approx(0.98, abs=1e-4)
    # the corrected distance is the true one; the input was 2 % short
    assert cs.total_m == pytest.approx(d["true_m"][-1], rel=1e-4)
    assert cs.distance_m == pytest.approx(d["true_m"], rel=1e-3)
    assert np.all(cs.scale == cs.global_scale)
    assert cs.creep_pct == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize("creep", [0.0, 0.018])
def test_imu_noise_gives_an_unbiased_scale_within_its_uncertainty(creep):
    # the MTi-30 figures: yaw 1.0 deg, pitch 0.5 deg per record
    errs = []
    for seed in range(4):
        d = synthetic(n_bends=30, creep=creep, yaw_noise=1.0, pitch_noise=0.5, seed=seed)
        cs = run(d)
        assert cs.flag is None
        assert 0 < cs.uncertainty < 0.006
        errs.append((cs.global_scale - (1 - creep)) / cs.uncertainty)
        assert abs(errs[-1]) < 4
    # no bias: the four runs' mean normalised error is small
    assert abs(np.mean(errs)) < 2.5


def test_slow_creep_change_is_followed_by_the_running_scale():
    d = synthetic(n_bends=41, straight_m=1.0, creep=lambda s: 0.01 + 0.02 * s / s[-1])
    glob = run(d)
    rs = run(d, window_bends=5)
    assert glob.method == "global" and rs.method == "running"
    end = d["true_m"][-1]
    assert rs.scale[0] == pytest.approx(0.99, abs=0.002)
    assert rs.scale[-1] == pytest.approx(0.97, abs=0.002)
    assert abs(rs.total_m - end) < abs(glob.total_m - end) + 1e-9
    assert rs.total_m == pytest.approx(end, rel=5e-4)


def test_no_bends_no_imu_and_too_few_bends_leave_scale_one_flagged():
    d = synthetic(creep=0.02)
    none = estimate_creep_scale(d["time_s"], d["ds_m"], d["clean"], d["k"], d["yaw_deg"],
                                d["pitch_deg"], [], odometer_radius_m=R_ODO)
    assert none.flag == "no bends" and none.method == "none"
    assert none.global_scale == 1.0 and math.isnan(none.uncertainty)
    assert np.all(none.scale == 1.0)
    assert none.distance_m == pytest.approx(np.cumsum(d["ds_m"]))
    no_imu = estimate_creep_scale(d["time_s"], d["ds_m"], d["clean"], d["k"], None, None,
                                  d["bends"], odometer_radius_m=R_ODO)
    assert no_imu.flag == "no IMU data" and no_imu.global_scale == 1.0
    assert {b.status for b in no_imu.bends} == {"no IMU data"}
    stale = run(d, imu_valid=np.zeros(len(d["k"]), bool))
    assert stale.flag == "no IMU data"
    few = run(synthetic(n_bends=2, creep=0.02))
    assert few.flag == "too few usable bends (2 of 3)"
    assert few.global_scale == 1.0 and few.n_used == 0
    assert {b.status for b in few.bends} == {"not combined: too few usable bends (2 of 3)"}


def test_bends_without_information_are_rejected_with_the_reason():
    # back to back: no straight between the bends
    bb = run(synthetic(n_bends=3, gap_m=0.0, creep=0.02), min_bends=1)
    assert [b.status for b in bb.bends] == ["no straight after the bend",
                                             "no straight before the bend",
                                             "no straight before the bend"]
    # a field bend: K r = 0.014, below min_kr
    field = run(synthetic(n_bends=3, radius_m=10.0, angle_deg=20.0), min_bends=1)
    assert {b.status for b in field.bends} == {"curvature below min_kr"}
    assert field.bends[0].curvature_1_m == pytest.approx(0.1, rel=1e-6)
    # a shallow bend, below min_turn_deg
    shallow = run(synthetic(n_bends=3, angle_deg=5.0), min_bends=1)
    assert {b.status for b in shallow.bends} == {"turn below min_turn_deg"}
    # no clean step inside the bend
    d = synthetic(n_bends=4, creep=0.02)
    a, b = d["bends"][1]
    d["clean"][a - 2 : b + 3] = False
    cs = run(d, min_bends=1, bridge=False)
    assert cs.bends[1].status == "too few clean samples in the bend"
    assert cs.n_used == 3


def test_slipped_steps_neither_bias_the_curvature_nor_the_arc():
    d = synthetic(n_bends=8, creep=0.02)
    rng = np.random.default_rng(3)
    for a, b in d["bends"]:
        bad = rng.choice(np.arange(a, b + 1), size=(b - a) * 2 // 3, replace=False)
        bad = np.concatenate([bad, np.arange(a - 3, a + 2)])  # the entry hidden
        d["clean"][bad] = False
        d["k"][bad] = 14.65  # two wheels lifted
        d["ds_m"][bad] *= 0.7  # and the step short
    cs = run(d)
    assert cs.n_used == 8
    assert cs.global_scale == pytest.approx(0.98, abs=5e-4)
    assert cs.bridged.sum() > 0
    assert cs.total_m == pytest.approx(d["true_m"][-1], rel=5e-4)
    # without bridging the short steps stay short: the arc and the distance too
    plain = run(d, bridge=False)
    assert plain.global_scale < 0.97
    assert not plain.bridged.any()


def test_one_corrupted_bend_is_clipped():
    d = synthetic(n_bends=12, creep=0.02, yaw_noise=0.3, seed=5)
    a, b = d["bends"][4]
    d["k"][a : b + 1] *= 1.25
    cs = run(d)
    assert cs.bends[4].status == "outlier" and cs.bends[4].weight == 0.0
    assert cs.n_used == 11
    assert cs.global_scale == pytest.approx(0.98, abs=2e-3)


def test_a_gap_step_is_bridged_from_the_speed():
    d = synthetic(n_bends=4, creep=0.0)
    j = 100  # every wheel lifted for 4 cm: one clean step spans 5 cm of time
    d["time_s"] = d["time_s"].copy()
    d["time_s"][j:] += 0.04 / 0.5
    cs = run(d, min_bends=1)
    assert cs.bridged[j] and cs.bridged.sum() == 1
    assert cs.ds_m[j] == pytest.approx(0.05, rel=1e-6)
    off = run(d, min_bends=1, bridge=False)
    assert off.ds_m[j] == pytest.approx(0.01)


def test_tables_and_json():
    d = synthetic(n_bends=4, creep=0.02)
    d["clean"][slice(*d["bends"][2])] = False
    cs = run(d, bridge=False)
    out = cs.to_dict()
    text = json.dumps(out, allow_nan=False)
    assert json.loads(text)["bends_used"] == 3
    assert out["rejected"] == {"too few clean samples in the bend": 1}
    assert out["per_bend"][2]["scale"] is None
    assert out["global_scale"] == pytest.approx(cs.global_scale)


def test_write_csv_and_json(tmp_path):
    d = synthetic(n_bends=4, creep=0.02)
    d["clean"][slice(*d["bends"][2])] = False
    cs = run(d, bridge=False)
    p = cs.write_csv(tmp_path / "creep.csv")
    lines = p.read_text().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    assert "position_m" in lines[0] and "curvature_1_m" in lines[0]
    assert len(lines) == 5
    row = dict(zip(CSV_COLUMNS, lines[3].split(","), strict=True))
    assert row["scale"] == "" and row["status"] == "too few clean samples in the bend"
    row = dict(zip(CSV_COLUMNS, lines[1].split(","), strict=True))
    assert float(row["scale"]) == pytest.approx(0.98, abs=1e-3)
    j = cs.write_json(tmp_path / "creep.json")
    assert json.loads(j.read_text())["method"] == "global"


@pytest.mark.parametrize(("kw", "msg"), [
    ({"flat_m": 0}, "flat_m must be positive, not 0"),
    ({"flat_m": float("nan")}, "flat_m must be a finite number, not nan"),
    ({"guard_m": -1.0}, "guard_m must be non-negative, not -1.0"),
    ({"min_turn_deg": 180}, "min_turn_deg must be below 180, not 180"),
    ({"edge_fraction": 0.5}, "edge_fraction must be below 0.5, not 0.5"),
    ({"slow_ratio": 1.0}, "slow_ratio must be below 1, not 1.0"),
    ({"min_bends": 0}, "min_bends must be an integer >= 1, not 0"),
    ({"min_clean": True}, "min_clean must be an integer >= 1, not True"),
    ({"window_bends": 4}, "window_bends must be odd, not 4"),
    ({"max_bridge_s": -0.1}, "max_bridge_s must be positive, not -0.1"),
])
def test_bad_settings(kw, msg):
    d = synthetic(n_bends=3)
    with pytest.raises(ValueError) as e:
        run(d, **kw)
    assert str(e.value) == msg


def test_bad_arrays_and_bends():
    d = synthetic(n_bends=3)
    with pytest.raises(ValueError) as e:
        estimate_creep_scale(d["time_s"], d["ds_m"][:-1], d["clean"], d["k"], None, None,
                             [], odometer_radius_m=R_ODO)
    m = len(d["k"])
    assert str(e.value) == f"ds_m must have shape ({m},) like time_s, got ({m - 1},)"
    with pytest.raises(ValueError) as e:
        run({**d, "bends": [(5, m)]})
    assert str(e.value) == f"bend 1 spans records 5..{m}, outside the {m} samples"


@pytest.fixture(scope="module")
def no_slip_lap():
    from odoscope.host.analysis import analyze
    from odoscope.host.reader import Image
    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run

    runs = []
    for seed in (1, 2):
        r = simulate_run("paper-test-circuit", laps=2, n_odometers=3, slip="none",
                         seed=seed)
        rec = golden.run(r.header, r.counts, r.imu)
        image = Image(header=r.header, records=rec, report=None)
        runs.append((analyze(image, r.truth, None, plots=False), r))
    return runs


def test_no_slip_simulated_run_is_unbiased(no_slip_lap):
    for res, r in no_slip_lap:
        cs = creep_scale(res)
        assert cs.flag is None
        assert cs.n_used >= 12
        assert 0 < cs.uncertainty < 0.01
        assert abs(cs.global_scale - 1.0) < 3.5 * cs.uncertainty
        assert not cs.bridged.any()  # no slip, nothing to bridge
        assert clean_steps(res).all()
        truth = r.truth.total_distance_m
        assert abs(cs.total_m - truth) / truth < 3.5 * cs.uncertainty + 1e-4


def test_without_robust_distance_the_scale_is_one(no_slip_lap):
    res = copy.copy(no_slip_lap[0][0])
    res.robust = None
    cs = creep_scale(res)
    assert cs.flag == "no robust distance" and cs.global_scale == 1.0
    assert cs.distance_m == pytest.approx(res.distance.cnts_m)


def test_samples_between_two_distances_by_bisection_are_the_mask():
    from odoscope.host.creep_scale import _between

    rng = np.random.default_rng(9)
    for _ in range(200):
        x = np.sort(np.round(rng.uniform(0.0, 1.0, int(rng.integers(0, 40))), 1))  # ties
        lo, hi = sorted(np.round(rng.uniform(-0.2, 1.2, 2), 1).tolist())
        for lo_in in (False, True):
            for hi_in in (False, True):
                want = _between(x, lo, lo_in, hi, hi_in, False)
                got = np.zeros(len(x), bool)
                got[_between(x, lo, lo_in, hi, hi_in, True)] = True
                assert np.array_equal(got, want), (x, lo, hi, lo_in, hi_in)
