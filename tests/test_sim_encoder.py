"""Quadrature waveforms: the pins decode to exactly the counts and errors they promise."""

import numpy as np
import pytest

from odoscope.sim.encoder import (
    EMULATOR_PIN_DELAY,
    GRAY,
    EmulatorRun,
    QuadratureWaveform,
    emulator_waves,
    expected_stream,
)
from odoscope.sim.streams import CountStream

LAT = 5


def decode(w: QuadratureWaveform, n_cycles: int):
    """Ideal 4x decode of the pin levels (no filter): (count cycles, steps, error cycles),
    shifted by the waveform's latency to decoder-output cycles."""
    lv = w.levels(n_cycles)
    state = np.array([GRAY.index((int(a), int(b))) for a, b in lv])
    d = (np.diff(state) + 4) % 4
    t = np.flatnonzero(d) + 1
    steps = np.where(d[t - 1] == 1, 1, np.where(d[t - 1] == 3, -1, 0))
    return t[steps != 0] + LAT, steps[steps != 0], t[steps == 0] + LAT


def wave(n_counts=60, spacing=7):
    cycles = 20 + spacing * np.arange(n_counts)
    return QuadratureWaveform.from_counts(cycles, np.ones(n_counts, int), LAT)


@pytest.mark.parametrize("order", [[5, 20, 40], [40, 20, 5], [20, 5, 40]])
def test_illegal_transitions_in_any_order_decode_as_promised(order):
    w = wave()
    for k in order:
        w = w.with_illegal(k)
    cycles, steps, errors = decode(w, 600)
    assert cycles.tolist() == w.count_cycles.tolist()
    assert steps.tolist() == w.count_steps.tolist()
    assert errors.tolist() == w.error_cycles.tolist() and len(errors) == 3
    assert len(w.count_cycles) == 60 - 6


def test_illegal_transitions_and_glitches_compose():
    # a glitch in another gap, then an illegal transition: as promised
    w = wave(spacing=12).with_glitch(20 + 12 * 20 - LAT + 4, 2, "a").with_illegal(10)
    cycles, _, errors = decode(w, 900)
    assert errors.tolist() == w.error_cycles.tolist()
    # the glitch decodes as a +1/-1 pair (the filter removes it); the rest is as promised
    assert set(w.count_cycles.tolist()) <= set(cycles.tolist())
    assert len(cycles) == len(w.count_cycles) + 2
    # a glitch between the two merged counts must come after the illegal transition
    glitch_at = 20 + 12 * 10 - LAT + 4
    with pytest.raises(ValueError, match="a glitch lies between these two counts"):
        wave(spacing=12).with_glitch(glitch_at, 2, "a").with_illegal(10)
    w = wave(spacing=12).with_illegal(10).with_glitch(glitch_at, 2, "a")
    cycles, _, errors = decode(w, 900)
    assert errors.tolist() == w.error_cycles.tolist()
    assert len(cycles) == len(w.count_cycles) + 2


def test_expected_stream_holds_each_count_in_its_cycle():
    w = wave(10).with_illegal(3)
    s = expected_stream([w], 200)
    assert np.flatnonzero(s.counts[:, 0]).tolist() == (w.count_cycles - 1).tolist()


def test_bad_faults_are_refused():
    w = wave(10)
    with pytest.raises(ValueError, match="two consecutive same-direction counts"):
        w.with_illegal(9)
    with pytest.raises(ValueError, match="clear of the pin transitions"):
        w.with_glitch(int(w.cycle[3]), 2, "a")


def dda_levels(runs, n_cycles):
    """Reference for emulator_waves: the emulator's pins, cycle by cycle, from the DDA
    loop itself (acc += |n|; acc >= P: acc -= P and one count shown the next cycle)."""
    n = np.asarray(runs[0].steps).shape[1]
    state = np.zeros(n, int)
    out = np.zeros((n_cycles, n, 2), np.uint8)
    decided = {}
    for r in runs:
        p = max(r.period, 1)
        for j, step in enumerate(np.asarray(r.steps)):
            acc = np.zeros(n, int)
            for t in range(1, p + 1):
                for i, c in enumerate(np.clip(step, -p, p)):
                    acc[i] += abs(c)
                    if acc[i] >= p:
                        acc[i] -= p
                        decided.setdefault(r.take_cycle + j * p + t, []).append(
                            (i, int(np.sign(c))))
    for t in range(n_cycles):
        out[t] = [GRAY[s % 4] for s in state]
        for i, d in decided.get(t, []):
            state[i] += d
    return out


def test_emulator_waves_match_the_dda_loop_with_gaps_and_clipping():
    rng = np.random.default_rng(5)
    runs, take = [], 3
    for p in (7, 0, 1, 12, 5):
        steps = rng.integers(-max(p, 1) - 2, max(p, 1) + 3, (int(rng.integers(1, 9)), 4))
        runs.append(EmulatorRun(take, steps, p))
        take = runs[-1].end_cycle + int(rng.choice([0, 1, 4]))
    n_cycles = runs[-1].end_cycle + 5
    ref = dda_levels(runs, n_cycles)
    waves = emulator_waves(runs, LAT)
    for i, w in enumerate(waves):
        assert w.levels(n_cycles).tolist() == ref[:, i].tolist()
        # each count reaches a decoder of latency LAT one cycle after its DDA cycle + LAT
        cycles, steps, errors = decode(w, n_cycles)
        assert cycles.tolist() == w.count_cycles.tolist()
        assert steps.tolist() == w.count_steps.tolist() and not len(errors)
    assert sum(r.clipped for r in runs) == sum(
        int(np.any(np.abs(r.steps) > max(r.period, 1), axis=1).sum()) for r in runs)


def test_emulator_waves_are_the_count_stream_shifted():
    stream = CountStream(np.random.default_rng(2).integers(-9, 10, (50, 3)), 9)
    c0 = 11
    waves = emulator_waves(EmulatorRun(c0, stream.counts, 9), LAT)
    for i, w in enumerate(waves):
        cycles, steps = stream.edges(i)
        assert w.count_cycles.tolist() == (cycles + c0 + EMULATOR_PIN_DELAY + LAT).tolist()
        assert w.count_steps.tolist() == steps.tolist()
    assert EMULATOR_PIN_DELAY == 1


def test_emulator_waves_refuse_bad_runs():
    one = EmulatorRun(0, np.ones((3, 2), int), 4)
    with pytest.raises(ValueError, match=r"^a run taken in cycle 11 overlaps the previous "
                                         r"one, which ends in cycle 12$"):
        emulator_waves([one, EmulatorRun(11, np.ones((1, 2), int), 4)], LAT)
    with pytest.raises(ValueError, match=r"^every run must have the same number of "
                                         r"odometers$"):
        emulator_waves([one, EmulatorRun(12, np.ones((1, 3), int), 4)], LAT)
    with pytest.raises(ValueError, match=r"^emulator_waves needs at least one run$"):
        emulator_waves([], LAT)
