"""cocotb bus model: quadrature encoders driving a core's ``enc_a``/``enc_b`` buses.

:class:`QuadratureSource` plays :class:`~odoscope.sim.encoder.QuadratureWaveform`\\ s (one
per odometer; glitches and illegal transitions are part of the waveform) onto two N-bit
pin buses, ``<prefix>_a`` and ``<prefix>_b`` of the design (bit i = odometer i). It
starts its coroutine on construction and wakes only at pin transitions (``ClockCycles``
between them), never per clock, so long runs stay fast.

Use: :meth:`~QuadratureSource.load` the waveforms (puts their start levels on the pins:
do it before arm, so the levels pass the synchronisers and filters), then
:meth:`~QuadratureSource.play` in cycle 0 and ``await`` :meth:`~QuadratureSource.wait`.

Cycle convention (shared with :mod:`odoscope.sim.golden`): the clock period in which the
testbench writes ``arm = 1`` is cycle 0; a value written after the rising edge that
ends cycle k-1 belongs to cycle k and is sampled by the edge that ends it.
"""

from __future__ import annotations

import cocotb
import numpy as np
from cocotb.triggers import ClockCycles, Event

from .encoder import QuadratureWaveform

__all__ = ["QuadratureSource"]


class QuadratureSource:
    """Drives ``<prefix>_a``/``<prefix>_b`` of ``dut`` from loaded waveforms."""

    def __init__(self, dut, prefix: str, clock) -> None:
        self.a_bus = getattr(dut, f"{prefix}_a")
        self.b_bus = getattr(dut, f"{prefix}_b")
        self.width = len(self.a_bus)
        self.clock = clock
        self.waves: list[QuadratureWaveform] = []
        self.events: dict[int, list[tuple[int, int, int]]] = {}
        self.cycles: list[int] = []
        self.a = self.b = 0
        self._wake = Event()
        self._done = Event()
        self._done.set()
        self._task = cocotb.start_soon(self._run())

    def load(self, waves: list[QuadratureWaveform]) -> None:
        """Take ``waves`` (at most one per pin) and put their start levels on the pins."""
        if not self._done.is_set():
            raise RuntimeError("the previous waveforms are still playing")
        if len(waves) > self.width:
            raise ValueError(f"{len(waves)} waveforms for {self.width} pins")
        events: dict[int, list[tuple[int, int, int]]] = {}
        for i, w in enumerate(waves):
            for c, a, b in zip(w.cycle.tolist(), w.a.tolist(), w.b.tolist(), strict=True):
                events.setdefault(c, []).append((i, a, b))
        if events and min(events) < 1:
            raise ValueError(f"pin transition at cycle {min(events)}: they start at cycle 1")
        self.waves, self.events, self.cycles = waves, events, sorted(events)
        self.a = sum(w.start[0] << i for i, w in enumerate(waves))
        self.b = sum(w.start[1] << i for i, w in enumerate(waves))
        self.a_bus.value = self.a
        self.b_bus.value = self.b

    @property
    def last_cycle(self) -> int:
        """The cycle of the last pin transition (0 without any)."""
        return self.cycles[-1] if self.cycles else 0

    def play(self) -> None:
        """Play the loaded waveforms; the current clock cycle is their cycle 0."""
        if self.cycles:
            self._done.clear()
            self._wake.set()

    def idle(self) -> bool:
        return self._done.is_set()

    async def wait(self) -> None:
        """Until the last pin transition has been written."""
        await self._done.wait()

    async def _run(self) -> None:
        while True:
            self._wake.clear()
            await self._wake.wait()
            now = 0
            for c in self.cycles:
                await ClockCycles(self.clock, c - now)
                now = c
                for i, a, b in self.events[c]:
                    self.a = (self.a & ~(1 << i)) | (a << i)
                    self.b = (self.b & ~(1 << i)) | (b << i)
                self.a_bus.value = self.a
                self.b_bus.value = self.b
            self._done.set()


def max_rate_counts(n: int, spacing: int, start: int, direction: int = 1):
    """Cycles and steps of ``n`` counts, one every ``spacing`` clocks from ``start``."""
    cycles = start + spacing * np.arange(n, dtype=np.int64)
    return cycles, np.full(n, direction, np.int64)
