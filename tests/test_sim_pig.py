"""sim.pig, sim.slip, sim.imu: the PIG run simulator against the geometry and the paper."""

# Ref: paper Tables 2-3 (odometer distances through a 90 deg elbow, R 0.381 m, r 0.1365 m).
# Ref: paper sec. 3 (10 laps: best CntL 189.4 m, CntS 221.5 m, expected 224.6 m).
# Ref: MTi-30 errors 0.2 / 0.5 / 1.0 deg (paper sec. 2.3.1, docs/simulator.md).

import math
import time

import numpy as np
import pytest

from odoscope.host.format import SessionHeader
from odoscope.sim import golden
from odoscope.sim import slip as slip_mod
from odoscope.sim.imu import PACKET_BYTES, wrap_deg
from odoscope.sim.pig import COUNTS_PER_M, SimRun, paper_figures, simulate_run
from odoscope.sim.pipeline import Pipeline, Section, paper_test_circuit
from odoscope.sim.streams import CountStream

R = 0.381
r = 0.1365


@pytest.fixture(scope="module")
def paper() -> Pipeline:
    return paper_test_circuit()


@pytest.fixture(scope="module")
def one_lap(paper) -> SimRun:
    return simulate_run(paper, laps=1, seed=7)


@pytest.fixture(scope="module")
def ten_laps(paper) -> tuple[SimRun, float]:
    t0 = time.perf_counter()
    run = simulate_run(paper, laps=10, seed=1, slip="paper")
    return run, time.perf_counter() - t0


def _daq(run: SimRun) -> np.ndarray:
    """The DAQ's records of a run (golden model)."""
    return golden.run(run.header, run.counts, run.imu)


def _naive_trigger(header: SessionHeader, counts: CountStream
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The paper's trigger rule read plainly, for forward-only streams: ``(cycles (M,),
    long (M, N))`` of every sample. A sample is taken in the first cycle in which an
    enabled odometer has Sd counts since the previous sample's cycle; every count up to
    and including that cycle is in the interval that ends there. The cycle of each count
    is the stream's own (:meth:`CountStream.edges`)."""
    assert np.all(counts.counts >= 0), "forward-only streams"
    sd = header.sampling_distance
    n = counts.n_odometers
    edges = [counts.edges(i)[0] for i in range(n)]  # cycle of each count, ascending
    enabled = [i for i in range(n) if header.enable_mask >> i & 1]
    cycles, longs = [], []
    base = [0] * n
    while True:
        due = [int(edges[i][base[i] + sd - 1]) for i in enabled
               if base[i] + sd <= len(edges[i])]
        if not due:
            break
        t = min(due)
        base = [int(np.searchsorted(e, t, side="right")) for e in edges]
        cycles.append(t)
        longs.append(base)
    return np.array(cycles, np.int64), np.array(longs, np.int64).reshape(-1, n)


def _elbow(angle_deg: float = 90.0, direction_deg: float = 0.0) -> Pipeline:
    return Pipeline("elbow", (Section("straight", length_m=0.2),
                              Section("elbow", angle_deg=angle_deg, radius_m=R,
                                      direction_deg=direction_deg),
                              Section("straight", length_m=0.2)))


def _still(**kw) -> dict:
    """No roll, no wander: the odometers keep their angles through the run."""
    return dict(roll_start_deg=0.0, roll_rate_deg_per_m=0.0, roll_wander_deg=0.0,
                slip="none", seed=3) | kw


# ----------------------------------------------------------------------- header, streams


def test_header_follows_the_defaults(one_lap):
    h = one_lap.header
    assert h.n_odometers == 3
    assert h.counts_per_m == (80000.0,) * 3
    assert COUNTS_PER_M == 80000.0
    assert h.sampling_distance == 800
    assert h.angle_deg == (0.0, 120.0, 240.0)
    assert h.odometer_radius_m == pytest.approx(0.1365)
    assert h.pipe_outer_diameter_m == pytest.approx(0.27305)
    assert h.clock_hz == 50_000_000
    assert one_lap.counts.period_cycles == 50_000
    assert one_lap.counts.counts.dtype == np.int32


def test_header_follows_the_arguments(paper):
    run = simulate_run(paper, laps=1, n_odometers=4, sampling_mm=5.0, seed=1,
                       counts_per_m=(80000.0, 79000.0, 81000.0, 80000.0), step_s=0.0005)
    h = run.header
    assert h.angle_deg == (0.0, 90.0, 180.0, 270.0)
    assert h.sampling_distance == 400
    assert run.counts.period_cycles == 25_000
    assert run.counts.counts.shape[1] == 4
    level = np.cumsum(run.counts.counts, axis=0)
    cpm = np.array(h.counts_per_m)
    assert np.array_equal(level, np.floor(run.truth.counted_distance_m * cpm))


def test_same_seed_same_run_other_seed_other_run(paper):
    a = simulate_run(paper, laps=1, seed=11)
    b = simulate_run(paper, laps=1, seed=11)
    c = simulate_run(paper, laps=1, seed=12)
    assert np.array_equal(a.counts.counts, b.counts.counts)
    assert np.array_equal(a.imu.yaw, b.imu.yaw) and np.array_equal(a.imu.cycle, b.imu.cycle)
    assert np.array_equal(a.truth.roll_deg, b.truth.roll_deg)
    assert a.header == b.header
    assert a.header.session_id != c.header.session_id
    assert not np.array_equal(a.counts.counts[:1000], c.counts.counts[:1000])


def test_bad_parameters_raise_value_error(paper):
    with pytest.raises(ValueError, match="unknown slip model 'icy'"):
        simulate_run(paper, slip="icy")
    with pytest.raises(ValueError, match="laps must be a positive integer"):
        simulate_run(paper, laps=0)
    with pytest.raises(ValueError, match="is open: laps must be 1"):
        simulate_run(_elbow(), laps=2)
    with pytest.raises(ValueError, match="whole number of cycles"):
        simulate_run(paper, step_s=1.5e-8)
    with pytest.raises(ValueError, match="n_odometers"):
        simulate_run(paper, n_odometers=17)


# ----------------------------------------------------------------------- kinematics, truth


def test_truth_is_complete_per_step(one_lap, paper):
    t = one_lap.truth
    n = len(one_lap.counts.counts)
    for name in ("time_s", "distance_m", "curvature", "bend_direction_deg", "roll_deg",
                 "pitch_deg", "yaw_deg", "lap"):
        assert getattr(t, name).shape == (n,), name
    assert t.wheel_distance_m.shape == t.counted_distance_m.shape == (n, 3)
    assert t.total_distance_m == pytest.approx(paper.length_m)
    assert np.all(np.diff(t.distance_m) > 0)
    assert t.time_s[0] == pytest.approx(0.001)
    assert np.allclose(np.diff(t.time_s), 0.001)
    assert np.isnan(t.bend_direction_deg[t.curvature == 0]).all()
    assert np.isfinite(t.bend_direction_deg[t.curvature > 0]).all()
    assert t.meta["circuit"] == "paper-test-circuit" and t.meta["slip"] == "paper"


def test_speed_averages_half_a_metre_per_second(ten_laps):
    run, _ = ten_laps
    t = run.truth
    mean = t.total_distance_m / t.time_s[-1]
    assert mean == pytest.approx(0.5, rel=0.05)
    v = np.diff(t.distance_m) / np.diff(t.time_s)
    assert v[5000:-1].min() > 0.5 * 0.8 and v.max() < 0.5 * 1.2


def test_roll_makes_about_six_and_a_half_turns_in_ten_laps(ten_laps):
    run, _ = ten_laps
    roll = np.unwrap(np.radians(run.truth.roll_deg))
    turns = (roll[-1] - roll[0]) / (2 * math.pi)
    assert turns == pytest.approx(6.5, abs=0.3)
    yaw = np.unwrap(np.radians(run.truth.yaw_deg))
    assert (yaw[-1] - yaw[0]) / (2 * math.pi) == pytest.approx(10.0, abs=1e-3)
    assert np.max(np.abs(run.truth.pitch_deg)) < 1e-9


def test_truth_lists_every_elbow_of_every_lap(ten_laps, paper):
    run, _ = ten_laps
    elbows = [f for f in run.truth.features if f.kind == "elbow"]
    assert len(elbows) == 80
    lap_len = paper.length_m
    for f in elbows:
        assert f.angle_deg == 45.0 and f.radius_m == pytest.approx(R)
        assert f.end_m - f.start_m == pytest.approx(math.pi / 4 * R)
        assert f.start_m // lap_len == f.lap
    starts = np.array([f.start_m for f in elbows])
    expected = np.concatenate([[a + n * lap_len for _, _, a, _ in paper.elbows]
                               for n in range(10)])
    assert np.allclose(starts, expected)
    kinds = {f.kind for f in run.truth.features}
    assert kinds == {"elbow", "flange", "branch", "valve", "weld"}
    inside = run.truth.curvature > 0
    assert inside.mean() == pytest.approx(80 * math.pi / 4 * R / 224.6, abs=2e-3)


@pytest.mark.parametrize(("n", "table"), [
    (4, (384.05, 598.47, 812.88, 598.47)),  # paper Table 2, real distance (mm)
    (3, (384.05, 705.68, 705.68)),  # paper Table 3
])
def test_wheel_paths_through_a_90_deg_elbow_match_paper_tables(n, table):
    run = simulate_run(_elbow(), n_odometers=n, **_still())
    through_elbow = run.truth.wheel_distance_m[-1] - 0.4
    assert np.allclose(through_elbow * 1000, table, atol=0.01)


def test_inner_and_outer_paths_differ_by_r_times_k(paper):
    roll, psi = 33.0, 70.0
    pipe = _elbow(45.0, psi)
    run = simulate_run(pipe, n_odometers=8, **_still(roll_start_deg=roll))
    le = math.pi / 4 * R
    theta = np.radians(np.arange(8) * 45.0)
    want = 0.4 + le * (1 - r / R * np.cos(theta + math.radians(roll - psi)))
    assert np.allclose(run.truth.wheel_distance_m[-1], want, atol=1e-9)
    level = np.cumsum(run.counts.counts, axis=0)[-1]
    assert np.all(np.abs(level - want * COUNTS_PER_M) <= 1)
    # the truth's tool-frame direction is the direction of the inner wheel
    inside = run.truth.curvature > 0
    assert np.allclose(run.truth.bend_direction_deg[inside], (psi - roll) % 360)


def test_wheel_paths_follow_the_roll_inside_elbows(paper):
    run = simulate_run(paper, laps=2, slip="none", seed=5)
    t = run.truth
    dw = np.diff(t.wheel_distance_m, axis=0)
    ds = np.diff(t.distance_m)
    k = t.curvature[1:]
    # the tool-frame direction at the middle of each step
    a, b = np.radians(t.bend_direction_deg[:-1]), np.radians(t.bend_direction_deg[1:])
    phi = np.angle(np.exp(1j * a) + np.exp(1j * b))
    theta = np.radians(run.header.angle_deg)
    sel = (k > 0) & (t.curvature[:-1] > 0)
    model = ds[sel, None] * (1 - k[sel, None] * r * np.cos(theta[None, :] - phi[sel, None]))
    assert np.allclose(dw[sel], model, rtol=0, atol=1e-11)
    assert np.allclose(dw[~sel & (k == 0) & (t.curvature[:-1] == 0)],
                       ds[~sel & (k == 0) & (t.curvature[:-1] == 0), None], atol=1e-12)


# ----------------------------------------------------------------------- no slip


def test_no_slip_counts_equal_truth_to_one_count(paper):
    run = simulate_run(paper, laps=3, slip="none", seed=2)
    t = run.truth
    assert np.array_equal(t.counted_distance_m, t.wheel_distance_m)
    level = np.cumsum(run.counts.counts, axis=0).astype(np.int64)
    assert np.array_equal(level, np.floor(t.wheel_distance_m * COUNTS_PER_M))
    assert np.max(np.abs(level / COUNTS_PER_M - t.wheel_distance_m)) <= 1 / COUNTS_PER_M
    # the long counters of the DAQ hold the wheel paths (to one count, at each sample)
    records = _daq(run)
    cycles, long = records["timestamp"].astype(np.int64), records["long"].astype(np.int64)
    step = (cycles - 1) // run.counts.period_cycles
    before = np.vstack([np.zeros((1, 3), np.int64), level])[step]
    assert np.all((before <= long) & (long <= level[step]))
    assert np.array_equal(long[-1] // 100, level[step[-1]] // 100)


def test_no_slip_cnts_is_the_leading_wheel_path(paper):
    run = simulate_run(paper, laps=3, slip="none", seed=2)
    cnts = len(_daq(run)) * 0.01
    lead = np.diff(run.truth.wheel_distance_m, axis=0, prepend=0).max(axis=1).sum()
    # the outer wheel triggers in the bends (+3 % on this circuit); out-of-phase encoders
    # add at most one count per sample
    assert lead < cnts * (1 + 1e-4)
    assert cnts < lead * (1 + 1 / 800)
    assert cnts / run.truth.total_distance_m == pytest.approx(1.031, abs=0.005)


def test_no_slip_on_a_straight_cnts_is_the_distance_to_one_sample():
    line = Pipeline("line", (Section("straight", length_m=12.0),))
    run = simulate_run(line, slip="none", seed=4)
    assert abs(len(_daq(run)) - 1200) <= 1
    assert np.all(np.cumsum(run.counts.counts, axis=0)[-1] == 12 * 80000)


# ----------------------------------------------------------------------- slip


def test_slip_only_ever_shortens_the_rolled_distance(one_lap):
    t = one_lap.truth
    dw = np.diff(t.wheel_distance_m, axis=0)
    dc = np.diff(t.counted_distance_m, axis=0)
    assert np.all(dc <= dw + 1e-15) and np.all(dc >= 0)
    assert np.all(one_lap.counts.counts >= 0)


def test_paper_preset_slips_more_at_elbows_than_on_straights(ten_laps):
    run, _ = ten_laps
    t = run.truth
    dw = np.diff(t.wheel_distance_m, axis=0, prepend=0)
    lost = (dw - np.diff(t.counted_distance_m, axis=0, prepend=0)).sum(axis=1)
    ds = np.diff(t.distance_m, prepend=0)
    bend = t.curvature > 0
    per_m_bend = lost[bend].sum() / ds[bend].sum()
    per_m_straight = lost[~bend].sum() / ds[~bend].sum()
    assert per_m_bend > 2.5 * per_m_straight
    ev = run.events
    assert {ev.causes[c] for c in np.unique(ev.cause)} >= {"bounce", "elbow", "flange",
                                                          "weld", "valve", "branch"}
    # slips are intermittent and per odometer: most of the time some wheel rolls
    dc = np.diff(t.counted_distance_m, axis=0, prepend=0)
    all_off = (dc <= 0).all(axis=1) & (ds > 0)
    assert ds[all_off].sum() / t.total_distance_m < 0.01


def test_paper_preset_reproduces_the_ten_lap_figures(ten_laps):
    run, seconds = ten_laps
    assert seconds < 20
    fig = paper_figures(run, _daq(run))
    assert fig["best_long_error_pct"] == pytest.approx(-15.67, abs=1.0)
    assert fig["cnts_error_pct"] == pytest.approx(-1.38, abs=1.0)
    assert max(fig["long_error_pct"]) == fig["best_long_error_pct"]
    # every elbow has a sample above 10 1/m; branches peak near 5 1/m
    assert fig["elbows_above_10"] == 80 and fig["elbow_peak_min"] > 10
    assert 3.5 < fig["branch_peak_median"] < 6.5
    # straights stay quiet under a 15-sample running median, elbows stand out
    assert fig["straight_median_p99"] < 0.3 and fig["straight_median_max"] < 1.0
    assert fig["elbow_median_min"] > 1.5
    assert fig["bends_found"] == 80 and fig["false_bends"] == 0


def test_naive_trigger_agrees_with_golden_model_on_a_simulated_lap(one_lap):
    records = _daq(one_lap)
    cycles, long = _naive_trigger(one_lap.header, one_lap.counts)
    assert len(cycles) > 2000
    assert np.array_equal(cycles, records["timestamp"])
    assert np.array_equal(long, records["long"])


def test_slip_model_rejects_bad_parameters():
    with pytest.raises(ValueError, match="creep must not be negative"):
        slip_mod.SlipModel(creep=-0.1)
    with pytest.raises(ValueError, match="skid_depth must be"):
        slip_mod.SlipModel(skid_depth=(0.5, 1.5))
    with pytest.raises(ValueError, match="flange_bounce is a probability"):
        slip_mod.SlipModel(flange_bounce=2.0)
    assert slip_mod.NONE.is_none and not slip_mod.PAPER.is_none


def test_custom_slip_model_is_used(paper):
    heavy = slip_mod.NONE.with_(name="creep", creep=0.1)
    run = simulate_run(paper, laps=1, slip=heavy, seed=1)
    ratio = run.truth.counted_distance_m[-1] / run.truth.wheel_distance_m[-1]
    assert np.allclose(ratio, 0.9, atol=1e-9)
    assert run.truth.meta["slip"] == "creep"


# ----------------------------------------------------------------------- IMU


def test_imu_noise_matches_the_mti30_figures(paper):
    run = simulate_run(paper, laps=1, slip="none", seed=9)
    imu, t = run.imu, run.truth
    sample_t = imu.cycle / run.header.clock_hz - PACKET_BYTES * 10 / 921_600
    tt = np.concatenate([[0.0], t.time_s])
    errors = []
    for got, true in ((imu.roll, t.roll_deg), (imu.pitch, t.pitch_deg),
                      (imu.yaw, t.yaw_deg)):
        ref = np.degrees(np.unwrap(np.radians(np.concatenate([[true[0]], true]))))
        err = wrap_deg(got.astype(np.float64) - np.interp(sample_t, tt, ref))
        errors.append(err)
    for err, spec in zip(errors, (0.2, 0.5, 1.0), strict=True):
        assert np.std(err) == pytest.approx(spec, rel=0.1)
        assert abs(np.mean(err)) < 0.1 * spec
    for a in (imu.roll, imu.pitch, imu.yaw):
        assert a.dtype == np.float32 and a.min() >= -180 and a.max() < 180


def test_imu_packets_arrive_at_400_hz_with_incrementing_counter(one_lap):
    imu = one_lap.imu
    assert np.all(np.diff(imu.counter.astype(np.int64)) % 65536 == 1)
    period = one_lap.header.clock_hz / 400
    assert np.all(np.abs(np.diff(imu.cycle) - period) <= 1)
    assert len(imu.cycle) == pytest.approx(one_lap.truth.time_s[-1] * 400, abs=2)
    assert imu.cycle[-1] <= one_lap.counts.n_cycles
    assert imu.counter.dtype == np.uint16


def test_imu_counter_wraps_in_long_runs(ten_laps):
    run, _ = ten_laps
    c = run.imu.counter.astype(np.int64)
    assert len(c) > 65536 and np.any(np.diff(c) < 0)
    assert np.all(np.diff(c) % 65536 == 1)
