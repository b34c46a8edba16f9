"""cocotb bus model: quadrature encoders driving a core's ``enc_a``/``enc_b`` buses.

:class:`QuadratureSource` plays :class:`~odoscope.sim.encoder.QuadratureWaveform`\\ s (one
per odometer; glitches and illegal transitions are part of the waveform) onto two N-bit
pin buses. It wakes only at pin transitions (``ClockCycles`` between them), never per
clock, so long runs stay fast.

Cycle convention (shared with :mod:`odoscope.sim.golden`): the clock period in which the
testbench writes ``arm = 1`` is cycle 0; a value written after the rising edge that
ends cycle k-1 belongs to cycle k and is sampled by the edge that ends it.
"""

from __future__ import annotations

import numpy as np
from cocotb.triggers import ClockCycles

from .encoder import QuadratureWaveform

__all__ = ["QuadratureSource"]


class QuadratureSource:
    """Drives ``a_bus``/``b_bus`` (N bits, bit i = odometer i) from ``waves``."""

    def __init__(self, clk, a_bus, b_bus, waves: list[QuadratureWaveform]) -> None:
        self.clk, self.a_bus, self.b_bus = clk, a_bus, b_bus
        self.waves = waves
        events: dict[int, list[tuple[int, int, int]]] = {}
        for i, w in enumerate(waves):
            for c, a, b in zip(w.cycle.tolist(), w.a.tolist(), w.b.tolist(), strict=True):
                events.setdefault(c, []).append((i, a, b))
        self.cycles = sorted(events)
        self.events = events
        self.a = sum(w.start[0] << i for i, w in enumerate(waves))
        self.b = sum(w.start[1] << i for i, w in enumerate(waves))

    def set_idle(self) -> None:
        """Put the start levels on the pins (call before arm)."""
        self.a_bus.value = self.a
        self.b_bus.value = self.b

    @property
    def last_cycle(self) -> int:
        return self.cycles[-1] if self.cycles else 0

    async def run(self, now: int = 0) -> None:
        """Play the waveforms; ``now`` is the current cycle (the caller has just written
        the values of cycle ``now``)."""
        for c in self.cycles:
            if c <= now:
                raise ValueError(f"pin transition at cycle {c} is not after cycle {now}")
            await ClockCycles(self.clk, c - now)
            now = c
            for i, a, b in self.events[c]:
                self.a = (self.a & ~(1 << i)) | (a << i)
                self.b = (self.b & ~(1 << i)) | (b << i)
            self.a_bus.value = self.a
            self.b_bus.value = self.b


def max_rate_counts(n: int, spacing: int, start: int, direction: int = 1):
    """Cycles and steps of ``n`` counts, one every ``spacing`` clocks from ``start``."""
    cycles = start + spacing * np.arange(n, dtype=np.int64)
    return cycles, np.full(n, direction, np.int64)
