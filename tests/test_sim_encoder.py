"""Quadrature waveforms: the pins decode to exactly the counts and errors they promise."""

import numpy as np
import pytest

from odoscope.sim.encoder import GRAY, QuadratureWaveform, expected_stream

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
