"""sim.slip: slip tied to its causes (bend curvature, tight-bend passes, speed), and the
paper preset's runs unchanged on the paper circuit."""

# Ref: ASME B16.9 (long-radius elbow R = 1.5 x NPS: 0.381 m for NPS 10).
# Ref: docs/simulator.md (slip model: the bend law and the speed factor).

import hashlib
import math

import numpy as np
import pytest

from odoscope.sim import slip as slip_mod
from odoscope.sim.pig import simulate_run
from odoscope.sim.pipeline import PAPER_OD_M, PAPER_WALL_M, Pipeline, Section, paper_test_circuit
from odoscope.sim.slip import PAPER, SlipModel, bend_weights, pipe_bore_m, rolled_fraction

BORE = PAPER_OD_M - 2 * PAPER_WALL_M
ELBOW = slip_mod.CAUSES.index("elbow")
BOUNCE = slip_mod.CAUSES.index("bounce")


def _pipe(*bends: tuple[float, float], straight_m: float = 1.0) -> Pipeline:
    """An open 10 in line: straights of ``straight_m`` around bends ``(R / D, angle)``."""
    secs = [Section("straight", length_m=straight_m)]
    for r_over_d, angle in bends:
        secs += [Section("elbow", angle_deg=angle, radius_m=r_over_d * BORE),
                 Section("straight", length_m=straight_m)]
    return Pipeline("bends", tuple(secs), outer_diameter_m=PAPER_OD_M,
                    wall_thickness_m=PAPER_WALL_M)


def _roll(model: SlipModel, pipe: Pipeline, seed: int = 3, speed_mps: float | None = None
          ) -> tuple[np.ndarray, slip_mod.SlipEvents]:
    """rolled_fraction over the whole line in 1 mm steps, 3 odometers, no roll."""
    s_end = np.arange(1, int(pipe.length_m * 1000) + 1) * 1e-3
    return rolled_fraction(model, pipe, s_end, np.zeros(len(s_end)),
                           np.array([0.0, 120.0, 240.0]), np.random.default_rng(seed),
                           speed_mps=speed_mps)


def _bounces_in(events: slip_mod.SlipEvents, a: float, b: float,
                causes: tuple[int, ...]) -> int:
    """Number of tool bounces (distinct starts over the odometers) starting in [a, b)."""
    sel = np.isin(events.cause, causes) & (events.start_m >= a) & (events.start_m < b)
    return len(np.unique(events.start_m[sel]))


# ----------------------------------------------------------------------- regression guard

# sha256 of the count stream (int32 little-endian, steps x odometers) and of the slip
# events' (cause int8, odometer int64) of `simulate_run("paper-test-circuit", laps=1,
# seed=s, slip="paper")`, computed from commit 558830e, before the bend law and the speed
# factor: the paper preset on the paper circuit must keep the same draws and the same runs.
PAPER_RUNS_BEFORE = {
    1: (45258, 4554792, "f10dc2bfd6bd1d33b4f820875dea17387cdf62625da3beba4cd56cc02eef0501",
        204, "5eb76eddbd8f0025920e784c8421525062cba3d1a1a2018486bd52ae3554528e"),
    2: (45116, 4566392, "718fe03ca3193df8e4f05ec0fe82437d0e07644838e25741d55bd3cc0f6af069",
        203, "1753d73579dd7586403fd8bc1eb4fcfa56de7b912959f2cf73fa70dc32b5d9c6"),
}


@pytest.mark.parametrize("seed", sorted(PAPER_RUNS_BEFORE))
def test_paper_preset_on_the_paper_circuit_gives_the_runs_it_gave_before(seed):
    run = simulate_run("paper-test-circuit", laps=1, seed=seed, slip="paper")
    counts = np.ascontiguousarray(run.counts.counts, dtype="<i4")
    ev = run.events
    got = (counts.shape[0], int(counts.sum()), hashlib.sha256(counts.tobytes()).hexdigest(),
           len(ev), hashlib.sha256(np.ascontiguousarray(ev.cause, "<i1").tobytes()
                                   + np.ascontiguousarray(ev.odometer, "<i8").tobytes()
                                   ).hexdigest())
    assert got == PAPER_RUNS_BEFORE[seed]


def test_the_nominal_speed_at_the_reference_changes_nothing():
    pipe = _pipe((1.5, 90.0), (3.0, 90.0), (40.0, 30.0))
    f0, e0 = _roll(PAPER, pipe)
    f1, e1 = _roll(PAPER, pipe, speed_mps=0.5)
    assert np.array_equal(f0, f1) and np.array_equal(e0.start_m, e1.start_m)


# ----------------------------------------------------------------------- the bend law


def test_bend_weight_is_0_for_wide_bends_1_for_tight_ones_and_monotone_in_k():
    m = PAPER
    # a 40 D field bend, and anything from 5 D up, rolls like a straight
    for r_over_d in (5.0, 5.5, 10.0, 40.0, 1e6):
        assert m.bend_weight(1.0 / (r_over_d * BORE), BORE) == 0.0
    assert m.bend_weight(0.0, BORE) == 0.0
    # the paper's elbows (R 0.381 m in its 10 in pipe) and anything tighter: full rates
    for radius in (0.381, 0.3, 0.1):
        assert m.bend_weight(1.0 / radius, BORE) == 1.0
    k = np.linspace(0.0, 6.0, 6001)
    w = m.bend_weight(k, BORE)
    assert np.all(np.diff(w) >= 0) and w.min() == 0.0 and w.max() == 1.0
    k_lo, k_hi = 1.0 / (5.0 * BORE), 1.0 / (1.5 * BORE)
    inside = (k > k_lo) & (k < k_hi)
    assert np.all(np.diff(w[inside]) > 0) and np.all((w[inside] > 0) & (w[inside] < 1))
    # linear in K between the two radii, continuous at both ends
    assert m.bend_weight((k_lo + k_hi) / 2, BORE) == pytest.approx(0.5, abs=1e-12)
    assert m.bend_weight(k_lo * (1 + 1e-9), BORE) == pytest.approx(0.0, abs=1e-6)
    assert m.bend_weight(k_hi * (1 - 1e-9), BORE) == pytest.approx(1.0, abs=1e-6)
    # the same R / D in a smaller pipe is the same bend for the tool made for it
    assert m.bend_weight(1.0 / (3.0 * 0.1023), 0.1023) == pytest.approx(
        float(m.bend_weight(1.0 / (3.0 * BORE), BORE)), abs=1e-12)


def test_zone_rates_are_the_straight_rates_in_wide_bends_and_the_elbow_rates_in_tight():
    m = PAPER.with_(skid_rate_per_m=0.5, elbow_skid_rate_per_m=7.0)
    assert m.zone_rates(1.0 / (40 * BORE), BORE) == (m.bounce_rate_per_m, m.skid_rate_per_m)
    assert m.zone_rates(1.0 / 0.381, BORE) == (m.elbow_bounce_rate_per_m,
                                                m.elbow_skid_rate_per_m)
    k = np.linspace(0.0, 4.0, 401)
    bounce, skid = m.zone_rates(k, BORE)
    assert np.all(np.diff(bounce) >= 0) and np.all(np.diff(skid) >= 0)
    w = m.bend_weight(k, BORE)
    assert np.allclose(bounce, 5.0 + 75.0 * w, rtol=0, atol=1e-12)


def test_paper_circuit_elbows_get_the_full_weight():
    pipe = paper_test_circuit()
    bore = pipe_bore_m(pipe)
    assert bore == pytest.approx(0.25451, abs=1e-5)
    for _, sec, a, b in pipe.elbows:
        assert PAPER.bend_weight(sec.curvature, bore) == 1.0
        s = np.linspace(a - PAPER.elbow_margin_m, b + PAPER.elbow_margin_m, 50,
                        endpoint=False)
        assert np.all(bend_weights(PAPER, pipe, s) == 1.0)


def test_bend_weights_cover_the_zone_with_its_margin_in_any_order():
    pipe = _pipe((3.0, 90.0), (40.0, 45.0))
    (_, e3, a3, b3), (_, _, a40, b40) = pipe.elbows
    w3 = float(PAPER.bend_weight(e3.curvature, BORE))
    m = PAPER.elbow_margin_m
    s = np.array([b40 - 0.01, a3 - m - 0.001, a3 - m + 0.001, (a3 + b3) / 2,
                  b3 + m - 0.001, b3 + m + 0.001, 0.0, (a40 + b40) / 2])
    assert bend_weights(PAPER, pipe, s).tolist() == [0.0, 0.0, w3, w3, w3, 0.0, 0.0, 0.0]
    assert bend_weights(PAPER, pipe, s.reshape(2, 4)).shape == (2, 4)


def test_overlapping_zones_take_the_tighter_bend():
    m = PAPER.elbow_margin_m
    for bends in (((1.5, 45.0), (3.0, 45.0)), ((3.0, 45.0), (1.5, 45.0))):
        secs = (Section("straight", length_m=1.0),
                Section("elbow", angle_deg=45.0, radius_m=bends[0][0] * BORE),
                Section("straight", length_m=m / 2),
                Section("elbow", angle_deg=45.0, radius_m=bends[1][0] * BORE),
                Section("straight", length_m=1.0))
        pipe = Pipeline("s-bend", secs, outer_diameter_m=PAPER_OD_M,
                        wall_thickness_m=PAPER_WALL_M)
        (_, _, _, b1), (_, _, a2, _) = pipe.elbows
        gap = np.linspace(b1, a2, 20)
        assert np.all(bend_weights(PAPER, pipe, gap) == 1.0)


def test_a_pipeline_without_a_diameter_is_taken_as_the_paper_bore():
    pipe = Pipeline("bare", (Section("straight", length_m=1.0),))
    assert pipe_bore_m(pipe) == BORE


# ----------------------------------------------------------------------- in the runs

#: bounces only, short, no settling gaps: every random bounce of the renewal process
#: survives, so counts measure the rate the process was given
COUNTING = PAPER.with_(name="counting", creep=0.0, bounce_length_m=(1e-4, 1e-4),
                       elbow_bounce_length_m=(1e-4, 1e-4), bounce_gap_m=0.0,
                       elbow_bounce_gap_m=0.0, feature_clearance_m=0.0, elbow_bounce=False)


def test_a_40d_bend_has_straight_bounces_and_a_tight_elbow_its_elbow_zone():
    pipe = _pipe((1.5, 90.0), (40.0, 20.0), straight_m=2.0)
    (_, _, a1, b1), (_, _, a40, b40) = pipe.elbows
    m = PAPER.elbow_margin_m
    for seed in (1, 2, 3):
        _, ev = _roll(PAPER, pipe, seed=seed)
        elbow_starts = ev.start_m[ev.cause == ELBOW]
        assert len(elbow_starts) > 0
        assert np.all((elbow_starts >= a1 - m) & (elbow_starts < b1 + m))
        # the field bend: plain bounces only, at the straight rate
        assert _bounces_in(ev, a40, b40, (ELBOW,)) == 0
        assert _bounces_in(ev, a40, b40, (BOUNCE,)) > 0


def test_bounce_counts_follow_the_zone_rate_and_the_bend_share():
    bends = ((1.5, 180.0), (3.0, 180.0), (3.0, 180.0), (40.0, 90.0))
    pipe = _pipe(*bends, straight_m=1.5)
    _, ev = _roll(COUNTING, pipe, seed=11)
    m = COUNTING.elbow_margin_m
    for (_, sec, a, b), (r_over_d, _) in zip(pipe.elbows, bends, strict=True):
        lo, hi = a - m, b + m
        rate = float(COUNTING.zone_rates(sec.curvature, BORE)[0])
        n_all = _bounces_in(ev, lo, hi, (ELBOW, BOUNCE))
        assert n_all == pytest.approx(rate * (hi - lo), rel=0.12), r_over_d
        # a bounce in the zone is an elbow bounce with probability the bend weight
        w = float(COUNTING.bend_weight(sec.curvature, BORE))
        n_elbow = _bounces_in(ev, lo, hi, (ELBOW,))
        if w in (0.0, 1.0):
            assert n_elbow == w * n_all
        else:
            assert n_elbow / n_all == pytest.approx(w, abs=0.1)
    # the straights between the zones: the straight rate
    edges = [0.0] + [x for _, _, a, b in pipe.elbows for x in (a - m, b + m)] + [
        pipe.length_m]
    n_straight = sum(_bounces_in(ev, lo, hi, (BOUNCE, ELBOW))
                     for lo, hi in zip(edges[::2], edges[1::2], strict=True))
    length = sum(hi - lo for lo, hi in zip(edges[::2], edges[1::2], strict=True))
    assert n_straight == pytest.approx(5.0 * length, rel=0.15)


def test_the_tight_bend_pass_bounce_only_below_five_diameters():
    quiet = PAPER.with_(bounce_rate_per_m=0.0, elbow_bounce_rate_per_m=0.0)
    bends = ((1.5, 45.0), (3.0, 45.0), (4.9, 45.0), (5.1, 45.0), (40.0, 20.0))
    pipe = _pipe(*bends)
    _, ev = _roll(quiet, pipe)
    got = [_bounces_in(ev, a, b, (ELBOW,)) for _, _, a, b in pipe.elbows]
    assert got == [1, 1, 1, 0, 0]
    # the threshold is the model's
    _, ev = _roll(quiet.with_(elbow_bounce_max_r_over_d=2.0), pipe)
    assert [_bounces_in(ev, a, b, (ELBOW,)) for _, _, a, b in pipe.elbows] == [1, 0, 0, 0, 0]


# ----------------------------------------------------------------------- speed


def test_speed_factor_is_1_at_the_reference_and_grows_with_speed():
    assert PAPER.speed_ref_mps == 0.5 and PAPER.speed_factor(0.5) == 1.0
    v = np.linspace(0.05, 5.0, 100)
    f = np.array([PAPER.speed_factor(x) for x in v])
    assert np.all(np.diff(f) > 0)
    assert PAPER.speed_factor(1.0) == pytest.approx(2.0 ** PAPER.speed_exponent)
    flat = PAPER.with_(speed_exponent=0.0)
    assert {flat.speed_factor(x) for x in (0.1, 0.5, 3.0)} == {1.0}
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"^speed must be positive and finite, not "):
            PAPER.speed_factor(bad)


def test_faster_runs_bounce_more_per_metre():
    pipe = _pipe(straight_m=20.0)
    counts = {}
    for v in (0.25, 0.5, 1.0):
        _, ev = _roll(COUNTING, pipe, seed=5, speed_mps=v)
        counts[v] = _bounces_in(ev, 0.0, pipe.length_m, (BOUNCE,))
    assert counts[0.5] == pytest.approx(5.0 * 20.0, rel=0.1)
    for v in (0.25, 1.0):
        assert counts[v] / counts[0.5] == pytest.approx(PAPER.speed_factor(v), rel=0.15)
    with pytest.raises(ValueError, match=r"^speed must be positive and finite, not -0\.5$"):
        _roll(COUNTING, pipe, speed_mps=-0.5)


# ----------------------------------------------------------------------- parameters


@pytest.mark.parametrize(("changes", "message"), [
    ({"bend_full_r_over_d": 0.0}, "SlipModel.bend_full_r_over_d must be positive and below "
                                  "bend_onset_r_over_d, not 0.0 and 5.0"),
    ({"bend_full_r_over_d": 5.0}, "SlipModel.bend_full_r_over_d must be positive and below "
                                  "bend_onset_r_over_d, not 5.0 and 5.0"),
    ({"bend_onset_r_over_d": 1.0}, "SlipModel.bend_full_r_over_d must be positive and below "
                                   "bend_onset_r_over_d, not 1.5 and 1.0"),
    ({"elbow_bounce_max_r_over_d": 0.0}, "SlipModel.elbow_bounce_max_r_over_d must be "
                                         "positive"),
    ({"speed_ref_mps": -0.5}, "SlipModel.speed_ref_mps must be positive"),
    ({"speed_exponent": -1.0}, "SlipModel.speed_exponent must be finite and not negative, "
                               "not -1.0"),
    ({"speed_exponent": math.inf}, "SlipModel.speed_exponent must be finite and not "
                                   "negative, not inf"),
])
def test_bad_cause_parameters_are_refused(changes, message):
    with pytest.raises(ValueError) as err:
        PAPER.with_(**changes)
    assert str(err.value) == message
