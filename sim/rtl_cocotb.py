# Ref: docs/system.md "Icarus" (this engine: how it works, its speed).
# Ref: docs/harness.md (the API and the time base and event rules this harness keeps).
# Ref: TIA/EIA-232 asynchronous framing as UARTs use it (8N1: idle high, start bit low,
# Ref:   8 data bits LSB first, stop bit high; a receiver samples each bit in its middle).
"""The RTL engine on a cocotb simulation of ``odoscope_system`` (Icarus Verilog, or
Verilator through cocotb): ``odoscope simulate --engine rtl-icarus``.

:class:`CocotbHarness` has the API and the semantics of the Verilator harness
(:class:`~odoscope.sim.rtl_harness.RtlHarness`, docs/harness.md): ``cycle``, ``t_s``,
``reset``, ``run(until) -> Event``, the NAND pins, the UART sources and sinks, the encoder
step feeder, the fault strobes, the IMU beat log and any port by name. So
:class:`~odoscope.sim.rtl_engine.SystemBench` and the engine's session
(:func:`odoscope.sim.rtl_engine.run_rtl`) run on it unchanged: the engine is synchronous
and runs in a thread started with :func:`cocotb.task.bridge`; the methods that advance the
simulation (:meth:`CocotbHarness.run`, :meth:`CocotbHarness.reset`, reading a port that
is not cached) are :func:`cocotb.task.resume` coroutines; everything the engine asks for
between two of them (the NAND outputs, ``armed``, the cycle, the bytes, the beats) is a
snapshot taken when the simulation last stopped, and everything it sets (the NAND
inputs, UART sends, baud changes, steps, strobes) is applied when the simulation next
runs, at the same simulated instant. Nothing runs Python per clock:

- the clock is a cocotb :class:`~cocotb.clock.Clock` (the GPI's, in C);
- the UART lines are :class:`~odoscope.sim.uart_bus.UartSource` /
  :class:`~odoscope.sim.uart_bus.UartSink` (they wake at line edges and bit middles);
- NAND changes, ``armed`` and the step handshake wake at their signals' value changes;
  the IMU beats at ``imu_sample_valid``'s rising edge.

Time base (as the Verilator harness): rising edge c of the clock is at simulator time
c x P (P the clock period in simulator steps, even; the first at P), and ``cycle`` is c
between edge c and edge c + 1. Python drives every input strictly between two rising
edges, so edge c + 1 samples what was set in cycle c; a UART source's edges are placed at
the falling edge before the rising edge that must see them: a level the Verilator
harness shows edge c + 1 (its line at c + 0.5 cycles) is the level here at edge c + 1,
exactly, for every bit time that is a whole number of clocks (all of the engine's lines:
4 and 8 clocks at 921,600 Hz). A sink samples bit k just after rising edge
start + floor((k + 0.5) x bit) (its simulated bit is a fortieth of a clock longer, so
that the sample never falls on a clock edge) and a byte's time is the middle of its
stop bit in the harness's cycles. Differences from the Verilator harness: a sink drops a
byte whose stop bit reads low (counted in ``rx_counters``, never returned: the engine
drops those anyway), bit times that are not whole clocks (an MTi-30 baud error) are
played to the nearest simulator step, and there is no ``bare_loop``.

:func:`run_cocotb` (``run_rtl(simulator="icarus")``) builds the Verilog with
:func:`odoscope.sim.hdl.build`, runs the cocotb test :func:`rtl_engine_session` of this
module (it unpickles the run and its options from the file named by
``ODOSCOPE_RTL_JOB``, runs the engine's session and pickles the chip's raw dump, the
header, the golden records, the STATUS, the clocks and the IMU stream back) and returns
an :class:`~odoscope.sim.rtl_engine.RtlResult` like the Verilator path's.
"""

from __future__ import annotations

import functools
import math
import os
import pickle
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cocotb
import numpy as np
from cocotb.clock import Clock
from cocotb.simtime import get_sim_time
from cocotb.task import bridge, resume
from cocotb.triggers import Event as CocotbEvent
from cocotb.triggers import First, ReadOnly, ReadWrite, RisingEdge, Timer

from .rtl_harness import (
    LINES,
    Event,
    EventFlag,
    HarnessError,
    Port,
    RtlHarness,
    RxByte,
    checked_steps,
    need_feature,
    parse_ports,
)
from .uart_bus import UartSink, UartSource, step_seconds

__all__ = ["JOB_ENV", "SIMULATORS", "TOP", "CocotbHarness", "rtl_engine_session",
           "run_cocotb"]

#: The environment variable naming the job file of :func:`rtl_engine_session`.
JOB_ENV = "ODOSCOPE_RTL_JOB"
#: The cocotb simulators :func:`run_cocotb` runs on.
SIMULATORS = ("icarus", "verilator")
TOP = "odoscope_system"
#: The NAND outputs in the order of :meth:`CocotbHarness.nand_outputs` (io_o and io_oe
#: last: io is io_o while io_oe is high).
NAND_OUT = ("nand_ce_n", "nand_cle", "nand_ale", "nand_we_n", "nand_re_n", "nand_wp_n",
            "nand_io_o", "nand_io_oe")
#: A simulated sink's bit is this fraction of a clock longer than the line's (the
#: samples of one byte then lie 1/80 to 19/80 of a clock after a rising edge, or after
#: a falling edge for an odd number of clocks per bit).
SINK_SKEW = 1 / 40
#: Where in a clock Python drives inputs and deadlines fire: 7/8 of the way from the
#: rising edge (after every sink sample of that clock, before the next edge).
DRIVE_AT = 7 / 8
_STROBES = {"glitch": "enc_glitch", "illegal": "enc_illegal"}


def _reader(handle: Any, idle: int = 0) -> Callable[[], int]:
    """A function that reads ``handle`` as an int (``idle`` while X or Z)."""
    raw = getattr(getattr(handle, "_handle", None), "get_signal_val_binstr", None)
    if raw is not None:
        def read() -> int:
            try:
                return int(raw(), 2)
            except ValueError:
                return idle
    else:  # pragma: no cover - another cocotb
        def read() -> int:
            value = handle.value
            return int(value) if value.is_resolvable else idle
    return read


class _Block:
    def __init__(self, counts: np.ndarray, period: int, first_cycle: int) -> None:
        self.counts = counts
        self.period = period
        self.first_cycle = first_cycle
        self.next = 0


class CocotbHarness:
    """``dut`` (a top with the Verilator harness's ports, described by ``ports``, from
    :func:`~odoscope.sim.rtl_harness.parse_ports`) at ``clock_hz``, with the API of
    :class:`~odoscope.sim.rtl_harness.RtlHarness`. Made and started in the simulator's
    context (``await harness.start()`` at time 0, before anything else drives the top);
    used from a :func:`cocotb.task.bridge` thread."""

    def __init__(self, dut: Any, clock_hz: float, ports: list[Port]) -> None:
        if not clock_hz > 0:
            raise HarnessError(f"clock_hz must be positive, not {clock_hz!r}")
        self.dut = dut
        self.clock_hz = float(clock_hz)
        self.step_s = step_seconds()
        #: The clock period in simulator steps (even: the falling edge is a whole step).
        self.period = 2 * max(1, round(1.0 / (self.clock_hz * self.step_s) / 2))
        self.drive = round(self.period * DRIVE_AT)
        self.ports = {p.name: (i, p) for i, p in enumerate(ports)}
        names = set(self.ports)
        missing = [n for n in (*NAND_OUT, "clk", "rst", "nand_io_i", "nand_rb_n",
                               *(x for pair in LINES.values() for x in pair)) if n not in names]
        if missing:
            raise HarnessError(f"the top lacks the harness's ports {', '.join(missing)}")
        self.features = {f for f, port in (("steps", "steps_valid"), ("odometers", "odo_a"),
                                           ("armed", "armed"),
                                           ("imu_samples", "imu_sample_valid"))
                         if port in names}
        n = 1
        if "enc_glitch" in names:
            n = self.ports["enc_glitch"][1].width
        elif "odo_a" in names:
            n = self.ports["odo_a"][1].width
        self.n_odometers = n
        self.imu_sample_words = ((self.ports["imu_sample_payload"][1].width + 31) // 32
                                 if "imu_samples" in self.features else 0)
        self.rx_baud: dict[str, float | None] = dict.fromkeys(LINES)
        self._read_nand = [_reader(getattr(dut, name)) for name in NAND_OUT]
        self._read_armed = _reader(dut.armed) if "armed" in self.features else None
        # the snapshot of the last stop (read from the bridge thread)
        self._cycle = 0
        self._nand: tuple = (1, 0, 0, 1, 1, 0, None)
        self._nand_last: tuple = self._nand
        self._armed = 0
        self._armed_last = 0
        # what the bridge thread set, applied when the simulation next runs
        self._ops: list[Callable[[], None]] = []
        self._wake: CocotbEvent | None = None
        self._uart_flags = 0
        # UART
        self._sources: dict[str, UartSource] = {}
        self._free_at = dict.fromkeys(LINES, 0.0)  # end of the last send, cycles
        self._sinks: dict[str, UartSink | None] = dict.fromkeys(LINES)
        self._sink_bit: dict[str, float] = dict.fromkeys(LINES, 0.0)
        self._events = dict.fromkeys(LINES, True)
        self._rx: dict[str, list[RxByte]] = {line: [] for line in LINES}
        self._rx_dropped = {line: [0, 0] for line in LINES}  # framing, glitches (old sinks)
        # steps, strobes, beats
        self._blocks: deque[_Block] = deque()
        self._feed_wake: CocotbEvent | None = None
        self._taken = 0
        self._loading = 0  # rows of load_steps calls not applied yet
        self._take_at: int | None = None  # the edge of a handshake not yet counted
        self._strobe_bits = {name: {} for name in _STROBES.values()}
        self._beats: list[tuple[int, int]] = []
        self._tasks: list[Any] = []
        self.started = False

    # ------------------------------------------------------------------ the sim side

    async def start(self) -> None:
        """Drive the inputs idle, start the clock (first rising edge at one period) and
        the watchers; returns at half a period, before the first edge."""
        d = self.dut
        d.clk.value = 0
        d.rst.value = 0
        d.nand_rb_n.value = 1
        d.nand_io_i.value = 0
        if "steps" in self.features:
            d.steps_valid.value = 0
            d.steps_period.value = 0
            d.steps_payload.value = 0
            d.enc_glitch.value = 0
            d.enc_illegal.value = 0
        if "odometers" in self.features:
            d.odo_a.value = 0
            d.odo_b.value = 0
        # a source's line is free one step after it is made
        self._sources = {line: UartSource(getattr(d, LINES[line][0]), 1.0 / self.step_s)
                         for line in LINES}
        self._wake = CocotbEvent()
        self._feed_wake = CocotbEvent()
        await Timer(self.period // 2, unit="step")
        Clock(d.clk, self.period, unit="step").start(start_high=False)
        self._nand = self._nand_last = self._nand_now()
        if self._read_armed is not None:
            self._armed = self._armed_last = self._read_armed()
        for name in NAND_OUT:
            self._tasks.append(cocotb.start_soon(self._watch(getattr(d, name))))
        if "armed" in self.features:
            self._tasks.append(cocotb.start_soon(self._watch(d.armed)))
        if "imu_samples" in self.features:
            self._tasks.append(cocotb.start_soon(self._watch_beats()))
        if "steps" in self.features:
            self._tasks.append(cocotb.start_soon(self._feed()))
        self.started = True

    def _now(self) -> int:
        return get_sim_time("step")

    def _now_cycle(self) -> int:
        return self._now() // self.period

    async def _until_drive(self, cycle: int) -> None:
        """To the drive point of ``cycle`` (at once when it has passed)."""
        wait = cycle * self.period + self.drive - self._now()
        if wait > 0:
            await Timer(wait, unit="step")

    def _nand_now(self) -> tuple:
        v = [r() for r in self._read_nand]
        return v[0], v[1], v[2], v[3], v[4], v[5], (v[6] if v[7] else None)

    async def _watch(self, handle: Any) -> None:
        while True:
            await handle.value_change
            self._wake.set()

    async def _watch_beats(self) -> None:
        valid = self.dut.imu_sample_valid
        payload = _reader(self.dut.imu_sample_payload)
        clk = self.dut.clk
        while True:
            await RisingEdge(valid)
            await ReadOnly()
            while valid.value == 1:  # logged every clock it reads high
                self._beats.append((self._now_cycle(), payload()))
                await RisingEdge(clk)
                await ReadOnly()

    def _flush(self) -> None:
        ops, self._ops = self._ops, []
        for op in ops:
            op()

    def _snapshot(self) -> None:
        self._cycle = self._now_cycle()
        self._nand = self._nand_now()
        if self._read_armed is not None:
            self._armed = self._read_armed()

    async def _run(self, until: int) -> int:
        self._flush()
        while True:
            self._snapshot()
            flags = self._uart_flags
            if self._nand != self._nand_last:
                flags |= EventFlag.NAND
            if self._armed != self._armed_last:
                flags |= EventFlag.ARMED
            if flags:
                break
            if self._cycle >= until:
                flags = EventFlag.DEADLINE
                break
            self._wake.clear()
            deadline = Timer(until * self.period + self.drive - self._now(), unit="step")
            if await First(self._wake.wait(), deadline) is not deadline:
                await ReadWrite()  # the other outputs of this edge
        self._nand_last = self._nand
        self._armed_last = self._armed
        self._uart_flags = 0
        return int(flags)

    async def _reset(self, cycles: int) -> None:
        self._flush()
        self.dut.rst.value = 1
        await self._until_drive(self._now_cycle() + cycles)
        self.dut.rst.value = 0
        self._snapshot()

    async def _get(self, name: str) -> int:
        self._flush()
        return _reader(getattr(self.dut, name))()

    # ------------------------------------------------------------------ the bridge side

    run_resumed = resume(_run)
    reset_resumed = resume(_reset)
    get_resumed = resume(_get)

    def close(self) -> None:
        """Nothing to free (the simulation ends with the cocotb test)."""

    def __enter__(self) -> CocotbHarness:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def cycle(self) -> int:
        """Rising clock edges since the start (at the last stop of the simulation)."""
        return self._cycle

    @property
    def t_s(self) -> float:
        return self._cycle / self.clock_hz

    def cycle_of(self, t_s: float) -> float:
        return t_s * self.clock_hz

    def reset(self, cycles: int) -> None:
        """Hold ``rst`` high for ``cycles`` clocks."""
        self.reset_resumed(int(cycles))

    def run(self, until_cycle: int) -> Event:
        """As :meth:`RtlHarness.run`: to ``until_cycle`` or the first cycle with an event."""
        flags = self.run_resumed(max(0, int(until_cycle)))
        return Event(EventFlag(flags), self._cycle)

    def bare_loop(self, n: int) -> None:
        raise HarnessError("bare_loop is the Verilator harness's (no cocotb equivalent)")

    # NAND

    def nand_outputs(self) -> tuple[int, int, int, int, int, int, int | None]:
        """(ce_n, cle, ale, we_n, re_n, wp_n, io): io is io_o when io_oe, else None."""
        return self._nand

    def set_nand_inputs(self, io_i: int, rb_n: int) -> None:
        d, io_i, rb_n = self.dut, int(io_i) & 0xFF, int(rb_n) & 1

        def apply() -> None:
            d.nand_io_i.value = io_i
            d.nand_rb_n.value = rb_n

        self._ops.append(apply)

    # UART

    def send(self, line: str, data: bytes, start_s: float, baud: float) -> None:
        """As :meth:`RtlHarness.send`."""
        RtlHarness._line(line)
        bit = self.clock_hz / RtlHarness._baud(baud)
        data = bytes(data)
        if not data:
            return
        start = max(float(start_s) * self.clock_hz, float(self._cycle), self._free_at[line])
        self._free_at[line] = start + float(len(data) * 10) * bit
        # the harness shows a level to edge c + 1 from its line at c + 0.5: the first edge
        # that sees this start bit is ceil(start + 0.5); it goes on the line at the
        # falling edge before it
        first_edge = math.ceil(start + 0.5)
        start_step = (2 * first_edge - 1) * (self.period // 2)
        source = self._sources[line]
        sim_baud = 1.0 / (bit * self.period * self.step_s)
        self._ops.append(lambda: source.write_nowait(
            data, start_ns=start_step * self.step_s * 1e9, baud=sim_baud))

    def line_idle(self, line: str) -> bool:
        RtlHarness._line(line)
        return self._sources[line].idle() and self._free_at[line] <= self._cycle

    def set_rx_baud(self, line: str, baud: float | None, *, events: bool = True) -> None:
        """As :meth:`RtlHarness.set_rx_baud` (a new bit time drops a byte being read)."""
        RtlHarness._line(line)
        bit = 0.0 if baud is None else self.clock_hz / RtlHarness._baud(baud)
        self.rx_baud[line] = None if baud is None else float(baud)
        self._events[line] = bool(events)
        if bit == self._sink_bit[line]:
            return
        self._sink_bit[line] = bit
        self._ops.append(lambda: self._new_sink(line, bit))

    def _new_sink(self, line: str, bit: float) -> None:
        old = self._sinks[line]
        if old is not None:
            old._task.cancel()
            self._rx_dropped[line][0] += old.framing_errors
            self._rx_dropped[line][1] += old.glitches
        self._sinks[line] = None
        if bit == 0.0:
            return
        sim_bit = (bit + SINK_SKEW) * self.period  # steps
        stop_sample = round(9.5 * sim_bit)
        flag = EventFlag.UART_IMU if line == "imu" else EventFlag.UART_LINK

        def on_byte(value: int, t_ns: float) -> None:
            start = round((self._now() - stop_sample) / self.period)
            self._rx[line].append(RxByte(value, (float(start) + 9.5 * bit) / self.clock_hz,
                                         False))
            if self._events[line]:
                self._uart_flags |= flag
                self._wake.set()

        self._sinks[line] = UartSink(getattr(self.dut, LINES[line][1]),
                                     1.0 / (sim_bit * self.step_s), on_byte=on_byte)

    def take_bytes(self, line: str) -> list[RxByte]:
        RtlHarness._line(line)
        got, self._rx[line] = self._rx[line], []
        return got

    def rx_counters(self, line: str) -> dict[str, int]:
        RtlHarness._line(line)
        sink = self._sinks[line]
        framing, glitches = self._rx_dropped[line]
        if sink is not None:
            framing += sink.framing_errors
            glitches += sink.glitches
        return {"framing_errors": framing, "glitches": glitches}

    # encoders

    def _need(self, feature: str, what: str) -> None:
        need_feature(self.features, feature, what)

    def load_steps(self, counts: np.ndarray, period: int, first_cycle: int) -> None:
        """As :meth:`RtlHarness.load_steps`."""
        self._need("steps", "load_steps")
        block = _Block(checked_steps(counts, period, self.n_odometers).copy(), int(period),
                       int(first_cycle))

        def apply() -> None:
            self._loading -= len(block.counts)
            self._blocks.append(block)
            self._feed_wake.set()

        self._loading += len(block.counts)
        self._ops.append(apply)

    def steps_left(self) -> int:
        """Steps loaded and not taken yet."""
        left = sum(len(b.counts) - b.next for b in self._blocks) + self._loading
        return left - (1 if self._take_counted() else 0)

    def _take_counted(self) -> bool:
        return self._take_at is not None and self._cycle >= self._take_at

    def steps_taken(self) -> int:
        return self._taken + (1 if self._take_counted() else 0)

    def _row(self) -> tuple[np.ndarray, _Block] | None:
        while self._blocks and self._blocks[0].next >= len(self._blocks[0].counts):
            self._blocks.popleft()
        if not self._blocks:
            return None
        b = self._blocks[0]
        return b.counts[b.next], b

    async def _feed(self) -> None:
        """The step feeder: a step on the stream from its block's first cycle, the next
        from the clock after each handshake (valid and ready at an edge)."""
        d = self.dut
        valid = False
        while True:
            row = self._row()
            if row is None:
                if valid:
                    d.steps_valid.value = valid = 0
                self._feed_wake.clear()
                await self._feed_wake.wait()
                continue
            counts, block = row
            if self._now_cycle() < block.first_cycle:
                if valid:
                    d.steps_valid.value = valid = 0
                await self._until_drive(block.first_cycle)
                continue
            word = 0
            for i, c in enumerate(counts):
                word |= (int(c) & 0xFFFF) << (16 * i)
            d.steps_payload.value = word
            d.steps_period.value = block.period
            d.steps_valid.value = valid = 1
            await ReadOnly()
            while d.steps_ready.value != 1:
                await RisingEdge(d.steps_ready)
                await ReadOnly()
            edge = self._now_cycle() + 1  # taken by this edge
            self._take_at = edge
            await self._until_drive(edge)
            block.next += 1
            self._taken += 1
            self._take_at = None

    def strobe(self, name: str, odometer: int, at_cycle: int) -> None:
        """As :meth:`RtlHarness.strobe`: bit ``odometer`` of enc_glitch / enc_illegal high
        for the one cycle ``at_cycle``."""
        self._need("steps", "strobe")
        if name not in _STROBES:
            raise HarnessError(f"unknown strobe {name!r}: glitch or illegal")
        if not 0 <= odometer < self.n_odometers:
            raise HarnessError(f"odometer must be in 0..{self.n_odometers - 1}, not "
                               f"{odometer}")
        at = int(at_cycle)
        if at < self._cycle:
            raise HarnessError(f"strobe at cycle {at_cycle}: cycle {self._cycle} is past it")
        port = _STROBES[name]
        bits = self._strobe_bits[port]
        bits[at] = bits.get(at, 0) | 1 << odometer
        self._ops.append(lambda: self._tasks.append(cocotb.start_soon(self._strobe(port, at))))

    async def _strobe(self, port: str, at: int) -> None:
        bits, handle = self._strobe_bits[port], getattr(self.dut, port)
        await self._until_drive(at)
        handle.value = bits.get(at, 0)
        await self._until_drive(at + 1)
        handle.value = bits.get(at + 1, 0)
        bits.pop(at, None)

    def set_odometers(self, a_bits: int, b_bits: int) -> None:
        self._need("odometers", "set_odometers")
        self.set("odo_a", a_bits)
        self.set("odo_b", b_bits)

    # probes

    def imu_beats(self) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`RtlHarness.imu_beats`: (cycles int64, payload words uint32)."""
        self._need("imu_samples", "imu_beats")
        beats, self._beats = self._beats, []
        nw = self.imu_sample_words
        words = np.array([[(v >> (32 * k)) & 0xFFFFFFFF for k in range(nw)]
                          for _, v in beats], np.uint32).reshape(-1, nw)
        return np.array([c for c, _ in beats], np.int64), words

    beat_values = staticmethod(RtlHarness.beat_values)

    # any port

    def _port(self, name: str) -> Port:
        if name not in self.ports:
            raise HarnessError(f"the top has no port {name!r}")
        return self.ports[name][1]

    def get(self, name: str) -> int:
        """The port's value (``armed`` and the NAND outputs from the last stop's
        snapshot; any other port read in the simulation)."""
        self._port(name)
        if name == "armed" and self._read_armed is not None:
            return self._armed
        return self.get_resumed(name)

    def set(self, name: str, value: int) -> None:
        """Set an input port (applied when the simulation next runs, in this cycle)."""
        port = self._port(name)
        if port.direction != "input" or name == "clk":
            raise HarnessError(f"{name} is not an input the harness lets you set")
        if not 0 <= int(value) < 1 << port.width:
            raise HarnessError(f"{name} is {port.width} bits wide: {value} does not fit")
        handle, value = getattr(self.dut, name), int(value)

        def apply() -> None:
            handle.value = value

        self._ops.append(apply)


# ---------------------------------------------------------------------- the engine


@functools.cache
def system_text(n: int, clock_hz: int, firmware_id: int, glitch_cycles: int
                ) -> tuple[str, tuple]:
    """The Verilog of ``odoscope_system`` for these options and its register map (once
    per process)."""
    from .rtl_engine import IMU_BAUD, LINK_BAUD
    from .rtl_system import system_verilog

    text, system = system_verilog(n, clock_hz=clock_hz, link_baud=LINK_BAUD,
                                  imu_baud=IMU_BAUD, firmware_id=firmware_id,
                                  glitch_cycles=glitch_cycles)
    return text, tuple(system.top.link.regs)


@cocotb.test()
async def rtl_engine_session(dut) -> None:
    """The engine's session (:func:`odoscope.sim.rtl_engine.run_rtl`'s body) on
    :class:`CocotbHarness`: the job from the file named by ``ODOSCOPE_RTL_JOB``, the
    result pickled to its ``out`` path."""
    from .rtl_engine import EngineError, run_session

    job = pickle.loads(Path(os.environ[JOB_ENV]).read_bytes())
    harness = CocotbHarness(dut, job["options"].clock_hz,
                            parse_ports(Path(job["verilog"]).read_text(), TOP))
    await harness.start()
    progress_path = job.get("progress")

    def progress(fraction: float) -> None:
        if progress_path is not None:
            Path(progress_path).write_text(f"{fraction:.6f}")

    def body() -> dict:
        try:
            result = run_session(job["run"], job["options"], harness, job["regs"],
                            time.perf_counter(), progress=progress, download=job["download"])
        except EngineError as e:
            return {"error": str(e)}
        except Exception as e:  # a model's error (say a NAND timing violation): raised again
            try:
                pickle.dumps(e)
            except Exception:
                return {"error": f"{type(e).__name__}: {e}"}
            return {"exception": e}
        return {"raw": result.chip.raw(), "header": result.header, "golden": result.golden,
                "status": result.status, "clocks": result.clocks, "imu": result.imu,
                "imu_valid": result.imu_valid}

    out = await bridge(body)()
    Path(job["out"]).write_bytes(pickle.dumps(out))


def run_cocotb(run, options, simulator: str = "icarus", *,
               progress: Callable[[float], None] | None = None,
               download: Path | None = None):
    """:func:`odoscope.sim.rtl_engine.run_rtl` on a cocotb simulation (``simulator``
    "icarus" or "verilator"): build, run :func:`rtl_engine_session`, return its
    :class:`~odoscope.sim.rtl_engine.RtlResult` (``wall_s`` around all of it, the chip
    rebuilt from the raw dump). EngineError as the Verilator path."""
    from . import hdl
    from .nand import NandChip
    from .rtl_engine import EngineError, RtlResult

    if simulator not in SIMULATORS:
        raise EngineError(f"unknown simulator {simulator!r} (one of {', '.join(SIMULATORS)})")
    o = options
    t_wall = time.perf_counter()
    n = run.header.n_odometers
    text, regs = system_text(n, o.clock_hz, o.firmware_id, o.glitch_cycles)
    runner, build_dir = hdl.build(simulator, text, TOP, f"system{n}")
    with tempfile.TemporaryDirectory(prefix="odoscope-rtl-") as tmp:
        tmp = Path(tmp)
        job = {"run": run, "options": o, "regs": regs, "verilog": str(build_dir / f"{TOP}.v"),
               "download": None if download is None else Path(download).resolve(),
               "out": str(tmp / "result.pickle"),
               "progress": str(tmp / "progress") if progress is not None else None}
        (tmp / "job.pickle").write_bytes(pickle.dumps(job))
        done = threading.Event()
        watcher = None
        if progress is not None:
            progress(0.0)
            watcher = threading.Thread(target=_poll_progress,
                                       args=(tmp / "progress", progress, done), daemon=True)
            watcher.start()
        try:
            hdl.run(runner, build_dir, TOP, "odoscope.sim.rtl_cocotb", build_dir,
                    {JOB_ENV: str(tmp / "job.pickle")}, testcase="rtl_engine_session")
        except (RuntimeError, SystemExit) as e:
            raise EngineError(f"the {simulator} simulation failed ({e}); its log: "
                              f"{build_dir / 'odoscope.sim.rtl_cocotb.log'}") from None
        finally:
            done.set()
            if watcher is not None:
                watcher.join()
        out_path = tmp / "result.pickle"
        if not out_path.exists():
            raise EngineError(f"the {simulator} simulation ended without a result; its log: "
                              f"{build_dir / 'odoscope.sim.rtl_cocotb.log'}")
        out = pickle.loads(out_path.read_bytes())
    if "error" in out:
        raise EngineError(out["error"])
    if "exception" in out:
        raise out["exception"]
    chip = NandChip(o.geometry, array=o.array, seed=o.seed,
                    bad_blocks=list(o.factory_bad_blocks),
                    fail_program=list(o.program_failures))
    chip.load(out["raw"])
    if progress is not None:
        progress(1.0)
    return RtlResult(chip, out["header"], out["golden"], out["status"], out["clocks"],
                     time.perf_counter() - t_wall, out["imu"], out["imu_valid"])


def _poll_progress(path: Path, progress: Callable[[float], None], done: threading.Event
                   ) -> None:
    while not done.wait(0.5):
        try:
            progress(float(path.read_text()))
        except (OSError, ValueError):
            pass
