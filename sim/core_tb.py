"""cocotb testbench of the sampling core (``odoscope_core``, generated Verilog): clock,
reset, control, status, sessions, and the bus models that drive and read it.

:class:`CoreTB` owns the clock and one of each bus model:

- ``encoders``: :class:`~odoscope.sim.quadrature_bus.QuadratureSource` on
  ``enc_a``/``enc_b``;
- ``imu``: :class:`~odoscope.sim.imu_bus.ImuSource` on ``imu__*``;
- ``records``: :class:`~odoscope.sim.stream_bus.StreamSink` on ``records__*``, beats
  decoded as :data:`odoscope.rtl.layout.RECORD_BEAT`.

A session: :meth:`CoreTB.start` (configure, arm in cycle 0, play the stimulus),
:meth:`CoreTB.play_done`, :meth:`CoreTB.finish` (stop, then every record up to the end
beat). :meth:`CoreTB.collect` checks the record stream's contract on the way
(docs/gateware.md): ``last`` on the final byte of each record and nowhere else, one end
beat with no record byte once every record written has gone out, ``busy`` high until
that end beat is taken and low right after, nothing after it.

Cycle convention (shared with :mod:`odoscope.sim.golden`): the clock in which
``control__arm`` is written 1 is cycle 0; ``ready[t]`` and ``config_at[t]`` apply to
cycle t.
"""

from __future__ import annotations

import cocotb
import numpy as np
from cocotb.clock import Clock
from cocotb.triggers import ClockCycles, FallingEdge, First, ReadOnly, RisingEdge, Timer
from cocotb.utils import get_sim_time

from odoscope.host.format import SessionHeader
from odoscope.rtl.layout import RECORD_BEAT
from odoscope.rtl.quadrature import latency

from .encoder import QuadratureWaveform
from .imu_bus import ImuSource
from .quadrature_bus import QuadratureSource
from .stream_bus import StreamSink
from .streams import ImuStream

__all__ = ["CoreTB"]

CONTROL = ("arm", "stop", "sd", "enable_mask", "filter_cycles", "imu_timeout")


class CoreTB:
    """Clock, reset, configuration, sessions and record collection of one core.

    ``context`` starts every failure message (a scenario puts its seed there)."""

    def __init__(self, dut, *, clock_ns: float = 20, filter_cycles: int = 3,
                 imu_timeout: int = 3000, context: str = "") -> None:
        self.dut = dut
        self.n_odometers = len(dut.enc_a)
        self.clock_ns = clock_ns
        self.filter_cycles = filter_cycles
        self.imu_timeout = imu_timeout
        self.context = context
        Clock(dut.clk, clock_ns, unit="ns").start()
        self.encoders = QuadratureSource(dut, "enc", dut.clk)
        self.imu = ImuSource(dut, "imu", dut.clk)
        self.records = StreamSink(dut, "records", dut.clk, layout=RECORD_BEAT)
        self.n_cycles = 0
        self._arm_time = 0
        self._tasks: list = []

    def fail(self, message: str) -> AssertionError:
        return AssertionError(f"{self.context}: {message}" if self.context else message)

    def control(self, **values: int) -> None:
        """Write ``control__<name>`` for each of ``values``."""
        for name, value in values.items():
            if name not in CONTROL:
                raise KeyError(f"no control member {name!r}")
            getattr(self.dut, f"control__{name}").value = int(value)

    def status(self, name: str) -> int:
        """The value of ``status__<name>``."""
        return int(getattr(self.dut, f"status__{name}").value)

    async def reset(self) -> None:
        dut = self.dut
        dut.rst.value = 1
        self.control(arm=0, stop=0)
        dut.enc_a.value = 0
        dut.enc_b.value = 0
        await ClockCycles(dut.clk, 3)
        dut.rst.value = 0
        await RisingEdge(dut.clk)

    async def start(self, header: SessionHeader, waves: list[QuadratureWaveform], *,
                    imu: ImuStream | None = None, ready: np.ndarray | None = None,
                    filter_cycles: int | None = None, imu_timeout: int | None = None,
                    config_at: dict[int, dict[str, int]] | None = None) -> None:
        """Configure, arm (cycle 0) and start playing ``waves`` and ``imu``; the reader's
        ``ready`` per cycle from cycle 0 (None: always ready; ready after its end);
        ``config_at[t]``: control values written in cycle t of the session."""
        if self.status("busy") or self.status("armed"):
            raise self.fail("start: the core is not idle")
        self.encoders.load(waves)
        self.control(sd=header.sampling_distance, enable_mask=header.enable_mask,
                     filter_cycles=self.filter_cycles if filter_cycles is None
                     else filter_cycles,
                     imu_timeout=self.imu_timeout if imu_timeout is None else imu_timeout)
        await ClockCycles(self.dut.clk, 8)  # let the idle levels through the synchronisers
        await RisingEdge(self.dut.clk)
        self.control(arm=1)  # cycle 0
        self._arm_time = get_sim_time("ps")
        self.encoders.play()
        if imu is not None:
            self.imu.play(imu)
        if ready is not None:
            self.records.set_pause_generator(not r for r in np.asarray(ready, bool).tolist())
        if config_at:
            self._tasks.append(cocotb.start_soon(self._configure(config_at)))
        await RisingEdge(self.dut.clk)
        self.control(arm=0)

    async def _configure(self, config_at: dict[int, dict[str, int]]) -> None:
        now = 0
        for cycle in sorted(config_at):
            await ClockCycles(self.dut.clk, cycle - now)
            now = cycle
            self.control(**config_at[cycle])

    async def play_done(self) -> None:
        """Wait for the stimulus to end and its last counts to pass the decoders; sets
        ``n_cycles``, the length of the stream the golden model needs."""
        await self.encoders.wait()
        await self.imu.wait()
        for task in self._tasks:
            await task
        self._tasks = []
        lat = latency(int(self.dut.control__filter_cycles.value))
        await ClockCycles(self.dut.clk, lat + 4)
        self.n_cycles = self.encoders.last_cycle + lat + 8

    def cycle(self) -> int:
        """The current clock cycle of the session (call it after a rising edge)."""
        return round((get_sim_time("ps") - self._arm_time) / (self.clock_ns * 1000))

    async def stop(self, at: int | None = None) -> None:
        """Stop the session (one clock of ``stop``, in cycle ``at`` or in this one) and
        watch ``busy`` for its end beat."""
        if at is not None:
            now = self.cycle()
            if at < now:
                raise self.fail(f"stop at cycle {at}: it is cycle {now} already")
            if at > now:
                await ClockCycles(self.dut.clk, at - now)
        self._busy_fell = None
        self._busy_watch = cocotb.start_soon(self._watch_busy())
        self.control(stop=1)
        await RisingEdge(self.dut.clk)
        self.control(stop=0)

    async def _watch_busy(self) -> None:
        await FallingEdge(self.dut.status__busy)
        self._busy_fell = get_sim_time("ps")

    async def collect(self, header: SessionHeader, timeout_cycles: int = 400_000) -> np.ndarray:
        """Receive every record up to the session's end beat (after :meth:`stop`), check
        the stream's contract, and return the records."""
        task = cocotb.start_soon(self._collect(header.record.size))
        timer = Timer(timeout_cycles * self.clock_ns, unit="ns")
        if await First(task, timer) is timer:
            task.cancel()
            raise self.fail(f"the record stream did not end in {timeout_cycles} clocks")
        data = task.result()
        end_time = get_sim_time("ps")  # the edge that took the end beat
        await ReadOnly()
        if self._busy_fell != end_time:
            when = "never fell" if self._busy_fell is None else (
                f"fell at {self._busy_fell} ps, the end beat was taken at {end_time} ps")
            raise self.fail(f"busy must stay high until the end beat is taken: it {when}")
        if self.status("busy") or self.status("armed"):
            raise self.fail("busy or armed after the end beat")
        written = self.status("records_written")
        if len(data) != written * header.record.size:
            raise self.fail(f"{len(data)} bytes before the end beat, {written} records written")
        await RisingEdge(self.dut.clk)  # out of the read-only phase
        self.records.clear_pause_generator()
        return np.frombuffer(bytes(data), header.record.dtype)

    async def _collect(self, record_size: int) -> bytearray:
        data = bytearray()
        while True:
            beat = await self.records.recv()
            if beat["end"]:
                if len(data) % record_size or beat["last"] or beat["data"]:
                    raise self.fail(f"end beat {beat} after {len(data)} bytes: not after a "
                                    f"whole record, or it carries a record byte")
                if not self.records.empty():
                    raise self.fail("beats after the end beat")
                return data
            if beat["last"] != (len(data) % record_size == record_size - 1):
                raise self.fail(f"last = {beat['last']} on byte {len(data) % record_size} "
                                f"of record {len(data) // record_size} ({record_size} bytes)")
            data.append(beat["data"])

    async def finish(self, header: SessionHeader) -> np.ndarray:
        """Stop and collect the session's records."""
        await self.stop()
        return await self.collect(header)

    async def session(self, header: SessionHeader, waves: list[QuadratureWaveform],
                      **start) -> np.ndarray:
        """Arm, play ``waves`` (``start``: see :meth:`start`), stop and return the records
        received."""
        await self.start(header, waves, **start)
        await self.play_done()
        return await self.finish(header)
