"""Quadrature encoder waveforms: from counts to A/B pin levels, with faults.

A :class:`QuadratureWaveform` is one odometer's pin transitions: at clock cycle
``cycle[k]`` the pins take the levels ``a[k]``, ``b[k]``. It is built from the counts
the decoder must deliver (so a pin edge leads its count by the decoder latency), and
can be given glitches (pulses shorter than the filter, which must not count) and
illegal transitions (both channels at once, which must count nothing and raise the
error flag). :meth:`expected_counts` is then what the decoder must deliver, as a
cycle-level :class:`~odoscope.sim.streams.CountStream` for the golden model.

The same waveform drives amaranth.sim testbenches (:meth:`levels`, one entry per
clock) and the cocotb bus model (:mod:`odoscope.sim.quadrature_bus`).

Gray sequence, forward (A leads B): (0,0) -> (1,0) -> (1,1) -> (0,1) -> (0,0).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .streams import CountStream

__all__ = ["EMULATOR_PIN_DELAY", "GRAY", "EmulatorRun", "QuadratureWaveform",
           "emulator_waves", "expected_stream", "waves_for"]

GRAY = ((0, 0), (1, 0), (1, 1), (0, 1))


@dataclass
class QuadratureWaveform:
    """Pin transitions of one encoder, sorted by cycle, with what they should decode to.

    ``count_cycles``/``count_steps``: the counts the decoder must deliver (cycle at the
    decoder output, +1/-1); ``error_cycles``: the cycles in which it must flag an
    illegal transition. ``latency`` is the pin-to-count delay the waveform was built for.
    """

    cycle: np.ndarray
    a: np.ndarray
    b: np.ndarray
    latency: int
    count_cycles: np.ndarray
    count_steps: np.ndarray
    error_cycles: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    start: tuple[int, int] = GRAY[0]

    @classmethod
    def from_counts(cls, cycles: np.ndarray, steps: np.ndarray, latency: int,
                    start_state: int = 0) -> QuadratureWaveform:
        """Pins for counts at decoder-output ``cycles`` (+1/-1 ``steps``)."""
        cycles = np.asarray(cycles, np.int64)
        steps = np.asarray(steps, np.int64)
        if len(cycles) and (np.any(np.diff(cycles) < 1) or cycles[0] - latency < 1):
            raise ValueError("counts must be in distinct cycles after the decoder latency")
        state = (start_state + np.cumsum(steps)) % 4
        gray = np.array(GRAY)
        return cls(cycles - latency, gray[state, 0], gray[state, 1], latency,
                   cycles, steps, start=GRAY[start_state % 4])

    def _replace(self, **changes) -> QuadratureWaveform:
        return dataclasses.replace(self, **changes)

    def with_illegal(self, k: int) -> QuadratureWaveform:
        """Merge count k+1 into count k's cycle: both channels change at once there.
        Both counts vanish from the expectation and an error is expected instead. ``k``
        indexes the counts still expected, so faults can be added in any order."""
        if not 0 <= k < len(self.count_cycles) - 1 or self.count_steps[k] != \
                self.count_steps[k + 1]:
            raise ValueError("an illegal transition needs two consecutive same-direction counts")
        # the pin transitions of counts k and k+1 (glitches add others: find them by cycle)
        pins = np.searchsorted(self.cycle, self.count_cycles[[k, k + 1]] - self.latency)
        if np.any(pins >= len(self.cycle)) or np.any(
                self.cycle[np.minimum(pins, len(self.cycle) - 1)]
                != self.count_cycles[[k, k + 1]] - self.latency):
            raise ValueError("the pin transitions of these counts are not in the waveform")
        if pins[1] != pins[0] + 1:
            raise ValueError("a glitch lies between these two counts: add it after the "
                             "illegal transition")
        keep = np.ones(len(self.cycle), bool)
        keep[pins[0]] = False  # the pins jump straight to the state after count k+1
        cyc = self.cycle.copy()
        cyc[pins[1]] = self.cycle[pins[0]]
        ck = np.ones(len(self.count_cycles), bool)
        ck[[k, k + 1]] = False
        errors = np.sort(np.append(self.error_cycles, self.count_cycles[k]))
        return self._replace(cycle=cyc[keep], a=self.a[keep], b=self.b[keep],
                             count_cycles=self.count_cycles[ck],
                             count_steps=self.count_steps[ck], error_cycles=errors)

    def with_glitch(self, at: int, width: int, channel: str) -> QuadratureWaveform:
        """A pulse of ``width`` cycles on ``channel`` ('a' or 'b') starting at pin cycle
        ``at``; it must lie between transitions, ``width`` clear of the next one."""
        i = int(np.searchsorted(self.cycle, at, "right"))
        prev_a, prev_b = self.start if i == 0 else (int(self.a[i - 1]), int(self.b[i - 1]))
        nxt = self.cycle[i] if i < len(self.cycle) else np.iinfo(np.int64).max
        if at + width + 2 >= nxt or (i and at <= self.cycle[i - 1] + 2):
            raise ValueError("a glitch must lie clear of the pin transitions around it")
        flip_a, flip_b = (1, 0) if channel == "a" else (0, 1)
        cyc = np.insert(self.cycle, i, [at, at + width])
        a = np.insert(self.a, i, [prev_a ^ flip_a, prev_a])
        b = np.insert(self.b, i, [prev_b ^ flip_b, prev_b])
        return self._replace(cycle=cyc, a=a, b=b)

    def levels(self, n_cycles: int) -> np.ndarray:
        """(n_cycles, 2) pin levels per clock cycle, for amaranth.sim testbenches."""
        idx = np.searchsorted(self.cycle, np.arange(n_cycles), "right") - 1
        j = np.maximum(idx, 0)
        out = np.empty((n_cycles, 2), np.uint8)
        out[:, 0] = np.where(idx < 0, self.start[0], self.a[j] if len(j) and len(self.a) else 0)
        out[:, 1] = np.where(idx < 0, self.start[1], self.b[j] if len(j) and len(self.b) else 0)
        return out


def waves_for(stream: CountStream, latency: int, start: int = 4) -> list[QuadratureWaveform]:
    """Encoder waveforms, one per odometer, whose counts reach the counters as ``stream``
    (period 1), ``start`` clocks late, through decoders of ``latency`` clocks."""
    waves = []
    for i in range(stream.n_odometers):
        c, s = stream.edges(i)
        waves.append(QuadratureWaveform.from_counts(c + start + latency, s, latency))
    return waves


def expected_stream(waves: list[QuadratureWaveform], n_cycles: int) -> CountStream:
    """The cycle-level count stream (period 1) the decoders of ``waves`` must deliver."""
    counts = np.zeros((n_cycles, len(waves)), np.int32)
    for i, w in enumerate(waves):
        inside = w.count_cycles <= n_cycles
        counts[w.count_cycles[inside] - 1, i] = w.count_steps[inside]
    return CountStream(counts, 1)


#: Clocks from a count's DDA cycle (take cycle + its CountStream cycle) to the
#: :class:`~odoscope.rtl.encoder_emulator.EncoderEmulator`'s a/b showing it.
EMULATOR_PIN_DELAY = 1


@dataclass(frozen=True)
class EmulatorRun:
    """Steps the HDL encoder emulator takes back to back: step j of ``steps`` (shape
    (steps, odometers), signed counts) is taken in cycle ``take_cycle + j * P``, with
    P = ``period`` (0 acts as 1, as in the gateware). Counts of magnitude above P are
    clipped to +-P, as the gateware does (:attr:`clipped` steps)."""

    take_cycle: int
    steps: np.ndarray
    period: int

    @property
    def period_cycles(self) -> int:
        return max(int(self.period), 1)

    @property
    def end_cycle(self) -> int:
        """The last cycle of the last step: the next run's earliest take cycle (back to
        back; any later cycle after an underrun)."""
        return self.take_cycle + len(self.steps) * self.period_cycles

    @property
    def stream(self) -> CountStream:
        """The clipped counts as a CountStream (period P): count cycles relative to
        ``take_cycle``."""
        p = self.period_cycles
        return CountStream(np.clip(np.asarray(self.steps, np.int64), -p, p), p)

    @property
    def clipped(self) -> int:
        """Steps with at least one odometer clipped (what the gateware's ``clipped``
        counts)."""
        return int(np.any(np.abs(np.asarray(self.steps)) > self.period_cycles, axis=1).sum())


def emulator_waves(runs: Sequence[EmulatorRun] | EmulatorRun,
                   latency: int) -> list[QuadratureWaveform]:
    """One :class:`QuadratureWaveform` per odometer: exactly the HDL encoder emulator's
    ``a``/``b`` outputs for these runs (in cycle order; a run starts no earlier than
    the previous one's :attr:`~EmulatorRun.end_cycle`), from Gray state 0.

    ``levels(n)[t]`` is the output during cycle t (the value a testbench reads before
    its t-th tick, which a decoder's first flop samples at that tick). A count that the
    CountStream of a run places in cycle s (``stream.edges``) is decided in cycle
    ``take_cycle + s``, shown on the pins from ``take_cycle + s + EMULATOR_PIN_DELAY``
    and delivered by a decoder of ``latency`` clocks in ``count_cycles`` =
    ``take_cycle + s + EMULATOR_PIN_DELAY + latency``: the CountStream shifted by
    ``take_cycle + 1 + latency``. Fault strobes map to :meth:`QuadratureWaveform.
    with_illegal` (the count after the strobe cycle merged with the next one) and
    :meth:`QuadratureWaveform.with_glitch` (strobe in cycle s: ``with_glitch(s + 1,
    glitch_cycles, "a")``).

    ValueError if the runs overlap, have different odometer counts or none are given.
    """
    if isinstance(runs, EmulatorRun):
        runs = [runs]
    if not runs:
        raise ValueError("emulator_waves needs at least one run")
    n = {np.asarray(r.steps).reshape(len(r.steps), -1).shape[1] for r in runs}
    if len(n) != 1:
        raise ValueError("every run must have the same number of odometers")
    for prev, run in itertools.pairwise(runs):
        if run.take_cycle < prev.end_cycle:
            raise ValueError(f"a run taken in cycle {run.take_cycle} overlaps the previous "
                             f"one, which ends in cycle {prev.end_cycle}")
    streams = [r.stream for r in runs]
    waves = []
    for i in range(n.pop()):
        cycles, steps = [], []
        for run, st in zip(runs, streams, strict=True):
            c, s = st.edges(i)
            cycles.append(c + run.take_cycle + EMULATOR_PIN_DELAY + latency)
            steps.append(s)
        waves.append(QuadratureWaveform.from_counts(np.concatenate(cycles),
                                                    np.concatenate(steps), latency))
    return waves
