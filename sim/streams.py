"""The stimulus that drives the golden model and the gateware: odometer count streams
and IMU packet streams, with exact cycle timing.

A :class:`CountStream` is what the quadrature decoders deliver to the counters: for
each odometer, a signed count per step of ``period_cycles`` clock cycles. Within a
step, the ``|n|`` counts are spread by a DDA: the k-th count (k = 1..|n|) of step j
takes effect in clock cycle ``j * period_cycles + ceil(k * period_cycles / |n|)``
(cycles counted from arm = 0, the first step covering cycles 1..period). This rule is
shared by the golden model, the encoder bus model and the HDL encoder emulator, so a
stream defines exactly one cycle-level waveform. At most one count per cycle per
odometer: ``|n| <= period_cycles``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CountStream", "ImuStream"]


@dataclass
class CountStream:
    """Per-step signed counts, shape (steps, odometers), int32."""

    counts: np.ndarray
    period_cycles: int

    def __post_init__(self) -> None:
        self.counts = np.asarray(self.counts, dtype=np.int32)
        if self.counts.ndim != 2:
            raise ValueError("counts must have shape (steps, odometers)")
        if self.period_cycles < 1:
            raise ValueError(f"period_cycles must be at least 1, not {self.period_cycles}")
        if len(self.counts) and int(np.abs(self.counts).max()) > self.period_cycles:
            raise ValueError("a step holds more counts than cycles: at most one count per "
                             "cycle per odometer")

    @property
    def n_odometers(self) -> int:
        return self.counts.shape[1]

    @property
    def n_cycles(self) -> int:
        return len(self.counts) * self.period_cycles

    def edges(self, odometer: int) -> tuple[np.ndarray, np.ndarray]:
        """Cycle-level view of one odometer: (cycle of each count int64, step +1/-1 int8).
        Meant for short streams (tests); memory is one entry per count."""
        n = self.counts[:, odometer].astype(np.int64)
        a = np.abs(n)
        step = np.repeat(np.arange(len(n)), a)
        k = np.arange(a.sum()) - np.repeat(np.cumsum(a) - a, a) + 1
        p = self.period_cycles
        cycles = step * p + (k * p + np.repeat(a, a) - 1) // np.repeat(a, a)
        return cycles, np.sign(np.repeat(n, a)).astype(np.int8)


@dataclass
class ImuStream:
    """IMU packets as the gateware receives them: the clock cycle in which each packet
    was complete (checksum verified), its Euler angles (degrees, float32) and its
    MTi PacketCounter. Sorted by cycle."""

    cycle: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    counter: np.ndarray

    def __post_init__(self) -> None:
        self.cycle = np.asarray(self.cycle, dtype=np.int64)
        self.roll = np.asarray(self.roll, dtype=np.float32)
        self.pitch = np.asarray(self.pitch, dtype=np.float32)
        self.yaw = np.asarray(self.yaw, dtype=np.float32)
        self.counter = np.asarray(self.counter, dtype=np.uint16)
        if np.any(np.diff(self.cycle) < 0):
            raise ValueError("IMU packets must be sorted by cycle")
