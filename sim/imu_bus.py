"""cocotb bus model: the IMU packet stream into the sampling core.

:class:`ImuSource` plays an :class:`~odoscope.sim.streams.ImuStream` onto a core's
``imu`` stream (``imu__payload``, ``imu__valid``; found by prefix as in
:mod:`odoscope.sim.stream_bus`): packet k is on the bus with ``valid`` high for one
clock, in cycle ``imu.cycle[k]``, the clock in which it completes. The payload is the
contract's ``odoscope.host.format.IMU_SAMPLE`` (roll, pitch, yaw as raw float32 bits,
the MTi PacketCounter), packed as its fields in order from bit 0, as
``odoscope.rtl.layout.imu_struct`` lays it out. The core always accepts (``imu__ready``
is 1), so the source never waits for it.

Cycle convention (shared with :mod:`odoscope.sim.golden` and
:mod:`odoscope.sim.quadrature_bus`): :meth:`ImuSource.play` is called in cycle 0 (the
clock in which the testbench writes ``arm``); a packet of cycle c is written after the
rising edge that starts cycle c. Packets before cycle 0 belong to no session and are not
played; of two packets in one cycle the later wins, as in the golden model. The source
sleeps between packets (``ClockCycles``), it never wakes every clock.
"""

from __future__ import annotations

import cocotb
import numpy as np
from cocotb.triggers import ClockCycles, Event, RisingEdge

from odoscope.host.format import IMU_SAMPLE

from .stream_bus import StreamBus
from .streams import ImuStream

__all__ = ["ImuSource", "pack_imu"]


def pack_imu(roll: float, pitch: float, yaw: float, counter: int) -> int:
    """One packet as the payload integer (float32 bits, counter), IMU_SAMPLE's order."""
    values = {"roll": int(np.float32(roll).view(np.uint32)),
              "pitch": int(np.float32(pitch).view(np.uint32)),
              "yaw": int(np.float32(yaw).view(np.uint32)),
              "counter": int(counter)}
    word, offset = 0, 0
    for f in IMU_SAMPLE.fields:
        word |= (values[f.name] & ((1 << f.bits) - 1)) << offset
        offset += f.bits
    return word


class ImuSource:
    """Drives ``<prefix>__payload`` / ``<prefix>__valid`` of ``dut`` from ImuStreams."""

    def __init__(self, dut, prefix: str, clock) -> None:
        self.bus = StreamBus.from_prefix(dut, prefix)
        if len(self.bus.payload) != sum(f.bits for f in IMU_SAMPLE.fields):
            raise ValueError(f"{prefix}__payload is {len(self.bus.payload)} bits, not an "
                             f"IMU_SAMPLE")
        self.clock = clock
        self._packets: list[tuple[int, int]] = []
        self._wake = Event()
        self._done = Event()
        self._done.set()
        self.played = 0
        self.bus.valid.value = 0
        self._task = cocotb.start_soon(self._run())

    def play(self, imu: ImuStream) -> None:
        """Play ``imu``; the current clock cycle is its cycle 0."""
        if not self._done.is_set():
            raise RuntimeError("the previous IMU stream is still playing")
        keep = imu.cycle >= 0
        self._packets = [(int(c), pack_imu(r, p, y, n)) for c, r, p, y, n in zip(
            imu.cycle[keep], imu.roll[keep], imu.pitch[keep], imu.yaw[keep],
            imu.counter[keep], strict=True)]
        if self._packets:
            self._done.clear()
            self._wake.set()

    def idle(self) -> bool:
        return self._done.is_set()

    async def wait(self) -> None:
        """Until every packet has been played."""
        await self._done.wait()

    async def _run(self) -> None:
        edge = RisingEdge(self.clock)
        while True:
            self._wake.clear()
            await self._wake.wait()
            packets, self._packets = self._packets, []
            now, driving = 0, False
            for cycle, payload in packets:
                if cycle > now and driving:
                    await edge
                    now += 1
                    self.bus.valid.value = 0
                    driving = False
                if cycle > now:
                    await ClockCycles(self.clock, cycle - now)
                    now = cycle
                self.bus.payload.value = payload
                self.bus.valid.value = 1
                driving = True
                self.played += 1
            if driving:
                await edge
                self.bus.valid.value = 0
            self._done.set()
