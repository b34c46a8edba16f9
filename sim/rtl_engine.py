# Ref: docs/system.md (the full-system simulation through the RTL).
"""The RTL engine of ``odoscope simulate``: a simulated PIG run through the whole
gateware (:mod:`odoscope.sim.rtl_system` in the Verilator harness of
:mod:`odoscope.sim.rtl_harness`), the NAND chip model at its pins, an MTi-30 emulator on
its IMU line and the host's command link on its serial line.

One run (:func:`run_rtl`):

1. the logger starts (NAND reset, parameter page, bad-block scan) and configures the
   factory-fresh MTi-30; the engine polls STATUS over the link until the scan is done and
   the IMU is configured;
2. WRITE_CONFIG with the run's session parameters (Sd, calibration, angles, radius, pipe
   diameter, an IMU timeout of 10 ms as the golden model's default), then ARM;
3. when ``armed`` rises (cycle A), the encoder emulator is given the run's count steps so
   that the counts reach the counters one step after the arm: the golden model's
   stimulus is then exactly one step of no motion followed by the run's
   :class:`~odoscope.sim.streams.CountStream`;
4. after the last step and a margin, STOP, and STATUS until the logger is IDLE (the last
   page written).

The golden model's records for the stimulus the RTL got (those counts, the IMU packets in
the cycle the core took them, the header the logger built from its registers) are
returned with the chip; they must equal the records decoded from the chip.

Everything is deterministic for a run and its options: the simulated time of every host
request is fixed (no wall-clock waits), the MTi-30 emulator is seeded.
"""

from __future__ import annotations

import functools
import gc
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..host import protocol as p
from ..host.format import MT29F4G08ABADA, NandGeometry, SessionHeader
from ..host.onfi import ArrayTiming
from ..rtl.quadrature import latency
from . import golden
from .mti30 import Faults, Mti30
from .nand import NandChip
from .pig import SimRun
from .rtl_harness import EventFlag, NandAtPins, RtlHarness, build_harness, run_with_nand
from .rtl_system import system_verilog
from .streams import CountStream, ImuStream

__all__ = ["CLOCK_HZ", "IMU_BAUD", "LINK_BAUD", "STEP_S", "EngineError", "RtlOptions",
           "RtlResult", "SimSerial", "SystemBench", "run_rtl", "run_session"]

#: The scaled clock of the simulated logger: every timing of the gateware follows it and
#: the session header records it (timestamps are cycles of this clock).
CLOCK_HZ = 921_600
#: The IMU line and the command line (UART divisor 4 at CLOCK_HZ).
IMU_BAUD = 230_400
LINK_BAUD = 230_400
#: The run simulator's step (one 400 Hz IMU period): 2304 cycles of CLOCK_HZ.
STEP_S = 0.0025
FIRMWARE_ID = 0x0D05C0DE


class EngineError(Exception):
    """The simulated logger did not do what the run needs (message says what)."""


@dataclass
class RtlOptions:
    """Options of one RTL run. ``geometry``, ``factory_bad_blocks``,
    ``program_failures`` (pages whose PROGRAM reports FAIL, sim.nand), ``array`` (the chip's
    busy times): the NAND chip; ``imu_faults``: the MTi-30 emulator's faults;
    ``imu_bursts``: (start, end) windows in seconds of the run in which ``imu_faults``
    apply (empty: all the time), the MTi-30 sending clean messages outside them (its
    output is produced 20 ms ahead, so a window acts about 20 ms late);
    ``glitches``: (odometer, step) pairs: a glitch (``glitch_cycles`` long, shorter than
    the decoder's filter) in the middle of that step of the run; ``seed``: the chip's
    and the emulator's random choices."""

    clock_hz: int = CLOCK_HZ
    geometry: NandGeometry = MT29F4G08ABADA
    factory_bad_blocks: Sequence[int] = ()
    program_failures: Sequence[int] = ()
    array: ArrayTiming = field(default_factory=ArrayTiming)
    imu_faults: Faults | None = None
    imu_bursts: Sequence[tuple[float, float]] = ()
    glitches: Sequence[tuple[int, int]] = ()
    glitch_cycles: int = 2
    seed: int = 1
    firmware_id: int = FIRMWARE_ID


@dataclass
class RtlResult:
    """A finished RTL run: the chip as the logger left it, the header the logger wrote,
    the golden model's records for the stimulus the RTL got, the final STATUS, and the
    cost (clocks simulated, wall seconds)."""

    chip: NandChip
    header: SessionHeader
    golden: np.ndarray
    status: dict[str, int]
    clocks: int
    wall_s: float
    imu: ImuStream
    #: The MTi-30 emulator's MTData2 messages that went on the line intact (its valid
    #: ones): every IMU packet the core took must be one of them.
    imu_valid: list = field(default_factory=list)


_ARMED, _UART_LINK, _UART_IMU = (int(EventFlag.ARMED), int(EventFlag.UART_LINK),
                                 int(EventFlag.UART_IMU))


class SystemBench:
    """``odoscope_system`` in the harness with ``chip`` at its NAND pins, ``mti`` on its
    IMU line (fed the logger's bytes, its emissions played at their times) and the host's
    end of the command line (:meth:`request`). Python runs only at events."""

    def __init__(self, lib: Path, n_odometers: int, chip: NandChip, mti: Mti30, *,
                 clock_hz: int = CLOCK_HZ, link_baud: int = LINK_BAUD) -> None:
        # lib: the harness library, or a harness object with its API (sim.rtl_cocotb)
        self.h = RtlHarness(lib, clock_hz) if isinstance(lib, (str, Path)) else lib
        self.n = n_odometers
        self.clock_hz = clock_hz
        self.link_baud = link_baud
        self.chip = chip
        self.mti = mti
        self.h.reset(4)
        self.nand = NandAtPins(self.h, chip)
        self.h.set_rx_baud("link", link_baud)
        self.splitter = p.FrameSplitter(p.MAX_REPLY_FRAME)
        self.frames: list[bytes] = []
        self.tag = 0
        self.arm_cycle: int | None = None
        self._serial_rx: bytearray | None = None  # the link's bytes, while serial() is used
        self.lookahead_s = 0.0  # how far ahead the MTi's output is produced
        self._imu_rx_baud: float | None = None
        self._mti_next: float | None = None
        mti.power_on(self.h.t_s)
        self._mti_changed()

    def close(self) -> None:
        self.h.close()

    def __enter__(self) -> SystemBench:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ events

    def _mti_changed(self) -> None:
        """After the emulator was powered, fed or advanced: play what it sent, follow its
        baud, note its next own event (its state changes only then)."""
        for e in self.mti.pop_emissions():
            if e.wire:
                self.h.send("imu", e.wire, e.t_start, e.baud)
        baud = self.mti.line_baud
        if baud != self._imu_rx_baud:
            self.h.set_rx_baud("imu", baud)
            self._imu_rx_baud = baud
        self._mti_next = self.mti.next_event()

    def _deadline(self) -> int | None:
        nxt = self._mti_next
        if nxt is None:
            return None
        return max(self.h.cycle + 1, math.ceil((nxt - self.lookahead_s) * self.clock_hz))

    def _on_event(self, e) -> bool:
        flags = int(e.flags)
        if flags & _ARMED and self.arm_cycle is None and self.h.get("armed"):
            self.arm_cycle = e.cycle
        if flags & _UART_LINK:
            got = bytes(b.value for b in self.h.take_bytes("link") if not b.framing_error)
            if self._serial_rx is not None:
                self._serial_rx += got
                return True
            self.frames += self.splitter.feed(got)
        touched = False
        if flags & _UART_IMU:
            for b in self.h.take_bytes("imu"):
                if not b.framing_error:
                    self.mti.feed(bytes([b.value]), max(b.t_s, self.mti.now))
                    touched = True
            if touched:
                self._mti_next = self.mti.next_event()
        ahead = e.cycle / self.clock_hz + self.lookahead_s
        if self._mti_next is not None and self._mti_next <= ahead:
            self.mti.advance(ahead)
            touched = True
        if touched:
            self._mti_changed()
        return bool(self.frames) or (flags & _ARMED) != 0

    def run_to(self, cycle: int, stop: Callable[[], bool] | None = None) -> None:
        """Run until ``cycle`` (or until ``stop()``, checked first and after events)."""
        if stop is not None and stop():
            return
        while self.h.cycle < cycle:
            run_with_nand(self.h, self.nand, cycle, self._on_event, self._deadline)
            if stop is not None and stop():
                return

    def run_for(self, seconds: float) -> None:
        self.run_to(self.h.cycle + max(1, round(seconds * self.clock_hz)))

    # ------------------------------------------------------------------ the link

    def request(self, command: p.Command, args: bytes = b"", limit_s: float = 0.5
                ) -> p.Reply:
        """One request on the command line and its reply (EngineError when none comes
        within ``limit_s`` of simulated time)."""
        self.tag = self.tag % 255 + 1
        self.frames.clear()
        self.h.send("link", p.encode_request(command, self.tag, args), self.h.t_s,
                    self.link_baud)
        end = self.h.cycle + int(limit_s * self.clock_hz)
        while self.h.cycle < end:
            run_with_nand(self.h, self.nand, end, self._on_event, self._deadline)
            while self.frames:
                reply = p.parse_reply(p.decode_frame(self.frames.pop(0)))
                if (reply.command, reply.tag) == (command, self.tag):
                    return reply
        raise EngineError(f"no reply to {command.name} within {limit_s} s")

    def ok(self, command: p.Command, args: bytes = b"") -> bytes:
        reply = self.request(command, args)
        if reply.status is not p.Status.OK:
            raise EngineError(f"{command.name} refused: {reply.status.name}")
        return reply.data

    def status(self) -> dict[str, int]:
        return p.unpack(p.STATUS, self.ok(p.Command.STATUS))

    def wait_status(self, ok: Callable[[dict[str, int]], bool], what: str,
                    limit_s: float, poll_s: float = 5e-3) -> dict[str, int]:
        """Poll STATUS every ``poll_s`` until ``ok(status)``; EngineError after
        ``limit_s`` of simulated time."""
        end = self.h.t_s + limit_s
        while True:
            st = self.status()
            if ok(st):
                return st
            if self.h.t_s > end:
                raise EngineError(f"{what} not reached after {limit_s} s (state "
                                  f"{p.State(st['state']).name}, flags "
                                  f"{p.StatusFlag(st['flags'])!r})")
            self.run_for(poll_s)

    def write_config(self, regs: Sequence[p.Register], values: dict[str, int]) -> None:
        by = {r.name: r for r in regs}
        pairs = [(by[k].address, v) for k, v in values.items()]
        for k in range(0, len(pairs), p.MAX_WRITES):
            self.ok(p.Command.WRITE_CONFIG, p.pack_write_config(pairs[k:k + p.MAX_WRITES]))

    def serial(self, poll_s: float = 2e-3) -> SimSerial:
        """A pyserial-like port on the command line for :class:`~odoscope.host.device.
        Device`: a read runs the simulation (up to ``poll_s`` of simulated time) until
        the logger has sent something. While it is open, :meth:`request` is not used."""
        return SimSerial(self, poll_s)

    def imu_stream(self) -> ImuStream:
        """The IMU packets the core took, in the golden model's cycles (arm = 0)."""
        cycles, words = self.h.imu_beats()
        values = self.h.beat_values(words)
        assert self.arm_cycle is not None
        keep = [(int(c) - self.arm_cycle + IMU_BEAT_SHIFT, v) for c, v in zip(cycles, values,
                                                                              strict=True)]
        keep = [(c, v) for c, v in keep if c >= 0]
        bits = np.array([[v & 0xFFFFFFFF, (v >> 32) & 0xFFFFFFFF, (v >> 64) & 0xFFFFFFFF]
                         for _, v in keep], np.uint32).reshape(-1, 3)
        return ImuStream(np.array([c for c, _ in keep], np.int64),
                         bits[:, 0].view(np.float32), bits[:, 1].view(np.float32),
                         bits[:, 2].view(np.float32),
                         np.array([(v >> 96) & 0xFFFF for _, v in keep], np.uint16))


class SimSerial:
    """The host's end of the simulated command line as a pyserial-like object (see
    :meth:`SystemBench.serial`): the real host client runs against the RTL in the same
    thread, and the simulation advances only while the client waits for bytes."""

    def __init__(self, bench: SystemBench, poll_s: float) -> None:
        self.bench = bench
        self.poll_cycles = max(1, round(poll_s * bench.clock_hz))
        bench._serial_rx = bytearray()
        # no return per byte: the bytes are collected after each poll
        bench.h.set_rx_baud("link", bench.link_baud, events=False)

    @property
    def in_waiting(self) -> int:
        return len(self.bench._serial_rx or b"")

    def write(self, data: bytes) -> int:
        b = self.bench
        b.h.send("link", bytes(data), b.h.t_s, b.link_baud)
        return len(data)

    def flush(self) -> None:
        pass

    def read(self, size: int = 1) -> bytes:
        b = self.bench
        buf = b._serial_rx
        assert buf is not None, "the port is closed"
        if not buf:
            b.run_to(b.h.cycle + self.poll_cycles)
            buf += bytes(x.value for x in b.h.take_bytes("link") if not x.framing_error)
        out = bytes(buf[:size])
        del buf[:size]
        return out

    def reset_input_buffer(self) -> None:
        if self.bench._serial_rx is not None:
            self.bench._serial_rx.clear()

    def close(self) -> None:
        self.bench._serial_rx = None
        self.bench.h.set_rx_baud("link", self.bench.link_baud)


#: Cycle numbering. The harness's cycle c is the clock cycle after rising edge c; the
#: ARMED event comes at the cycle A in which ``armed`` first reads high. The golden
#: model's cycle 0 is the arm cycle, the one whose closing edge sets ``armed``: harness
#: cycle A - 1. So golden cycle g is harness cycle A - 1 + g, and:
#: - an IMU beat logged in harness cycle c (valid in that cycle, taken by the core at
#:   its closing edge) is golden cycle c - A + IMU_BEAT_SHIFT;
#: - the emulator takes step 0 in harness cycle T (docs/encoder_emulator.md: its counts
#:   reach the counters in cycles T + 1 + latency + s, s the CountStream's cycles);
#:   for them to be golden cycles P + s (one step of no motion after the arm),
#:   T = A - 1 + P - 1 - latency = A + P - 1 - latency + TAKE_SHIFT.
IMU_BEAT_SHIFT = 1
TAKE_SHIFT = -1


def registers_for(header: SessionHeader, regs: Sequence[p.Register], clock_hz: int
                  ) -> dict[str, int]:
    """The register values that make the logger write ``header``'s session parameters
    (and an IMU timeout of 10 ms, the golden model's default)."""
    values = {"SAMPLING_DISTANCE": header.sampling_distance,
              "ENABLE_MASK": header.enable_mask if header.enable_mask is not None
              else 2**header.n_odometers - 1,
              "ODOMETER_RADIUS": p.f32_bits(header.odometer_radius_m),
              "PIPE_OUTER_DIAMETER": p.f32_bits(header.pipe_outer_diameter_m),
              "IMU_TIMEOUT": clock_hz // 100}
    for i in range(header.n_odometers):
        values[f"COUNTS_PER_M_{i}"] = p.f32_bits(header.counts_per_m[i])
        values[f"ANGLE_DEG_{i}"] = p.f32_bits(header.angle_deg[i])
    names = {r.name for r in regs}
    return {k: v for k, v in values.items() if k in names}


def _attitude(run: SimRun, t0: list[float]) -> Callable:
    """The MTi-30's attitude at simulated time t: the run's IMU sample at or before
    t - t0 (the run's time 0 is the first step's start), its first before that."""
    times = run.imu.cycle / run.header.clock_hz
    roll, pitch, yaw = run.imu.roll, run.imu.pitch, run.imu.yaw

    def attitude(t: np.ndarray):
        k = np.clip(np.searchsorted(times, np.asarray(t) - t0[0], "right") - 1, 0,
                    max(len(times) - 1, 0))
        if not len(times):
            return np.zeros(len(k)), np.zeros(len(k)), np.zeros(len(k))
        return roll[k], pitch[k], yaw[k]

    return attitude


@functools.cache
def _system_build(n: int, clock_hz: int, firmware_id: int, glitch_cycles: int
                  ) -> tuple[Path, tuple[p.Register, ...]]:
    """The harness library of ``odoscope_system`` for these options and its register map
    (the Verilog is generated once per process; the library is cached on disk)."""
    text, system = system_verilog(n, clock_hz=clock_hz, link_baud=LINK_BAUD,
                                  imu_baud=IMU_BAUD, firmware_id=firmware_id,
                                  glitch_cycles=glitch_cycles)
    return build_harness(text, "odoscope_system", name=f"system{n}"), system.top.link.regs


def run_rtl(run: SimRun, options: RtlOptions | None = None, *,
            progress: Callable[[float], None] | None = None,
            download: Path | None = None, simulator: str = "verilator") -> RtlResult:
    """Record ``run`` (made with ``clock_hz`` = the options' clock and a step of a whole
    number of cycles) with the gateware in Verilator. ``progress(fraction)`` is called
    now and then. ``download``: after the session, the host client
    (:class:`~odoscope.host.device.Device`) downloads the flash over the simulated command
    line to this file, as ``odoscope device download`` does. EngineError when the logger
    does not start, configure, arm or stop. ``simulator`` "icarus": the same session on
    a cocotb simulation in Icarus Verilog (:mod:`odoscope.sim.rtl_cocotb`; "cocotb-
    verilator": Verilator through cocotb)."""
    o = options or RtlOptions()
    h = run.header
    if h.clock_hz != o.clock_hz:
        raise EngineError(f"the run was simulated at {h.clock_hz} Hz, the logger runs at "
                          f"{o.clock_hz} Hz")
    if simulator != "verilator":
        from .rtl_cocotb import run_cocotb

        return run_cocotb(run, o, simulator.removeprefix("cocotb-"), progress=progress,
                          download=download)
    t_wall = time.perf_counter()
    lib, regs = _system_build(h.n_odometers, o.clock_hz, o.firmware_id, o.glitch_cycles)
    # the event loop allocates only short-lived objects: without the cyclic garbage
    # collector's passes it runs faster (they were 6 % of a run's time)
    enabled = gc.isenabled()
    gc.disable()
    try:
        return run_session(run, o, lib, regs, t_wall, progress=progress, download=download)
    finally:
        if enabled:
            gc.enable()


def run_session(run: SimRun, o: RtlOptions, lib, regs: Sequence[p.Register],
                t_wall: float, *, progress: Callable[[float], None] | None = None,
                download: Path | None = None) -> RtlResult:
    """:func:`run_rtl`'s session on ``lib`` (the harness library, or a harness object
    with its API: sim.rtl_cocotb); ``wall_s`` from ``t_wall``."""
    h = run.header
    n = h.n_odometers
    period = run.counts.period_cycles
    chip = NandChip(o.geometry, array=o.array, seed=o.seed,
                    bad_blocks=list(o.factory_bad_blocks),
                    fail_program=list(o.program_failures))
    t0 = [0.0]
    faults = o.imu_faults or Faults(seed=o.seed)
    clean = Faults(seed=faults.seed)  # the same random draws, no fault
    mti = Mti30(attitude=_attitude(run, t0), faults=clean if o.imu_bursts else faults)
    with SystemBench(lib, n, chip, mti, clock_hz=o.clock_hz) as bench:
        bench.wait_status(lambda st: st["state"] != p.State.STARTING, "the flash scan", 5.0)
        values = registers_for(h, regs, o.clock_hz)
        bench.write_config(regs, values)
        bench.wait_status(lambda st: st["flags"] & p.StatusFlag.IMU_CONFIGURED,
                          "the IMU configuration", 5.0)
        bench.ok(p.Command.ARM)
        bench.run_to(bench.h.cycle + o.clock_hz, lambda: bench.arm_cycle is not None)
        if bench.arm_cycle is None:
            raise EngineError("ARM accepted but the core did not arm within 1 s")
        a = bench.arm_cycle
        if bench.h.cycle > a + period // 2:
            raise EngineError(f"the arm at cycle {a} was seen at cycle {bench.h.cycle}: too "
                              f"late to start the encoders one step after it")
        lat = latency(values.get("FILTER_CYCLES", p.config_defaults(regs)["FILTER_CYCLES"]))
        take = a + period - 1 - lat + TAKE_SHIFT
        t0[0] = (a + period) / o.clock_hz
        bench.lookahead_s = 0.02
        counts = np.asarray(run.counts.counts, np.int16)
        bench.h.load_steps(counts, period, take)
        for odometer, step in o.glitches:
            bench.h.strobe("glitch", odometer, take + step * period + period // 2)
        end = take + (len(counts) + 1) * period + lat + 8
        chunk = max(period, o.clock_hz // 2)
        edges = sorted({take + round(t * o.clock_hz) for burst in o.imu_bursts for t in burst})
        while bench.h.cycle < end:
            stop = min([end, bench.h.cycle + chunk, *(c for c in edges if c > bench.h.cycle)])
            bench.run_to(stop)
            if o.imu_bursts:  # the MTi's faults follow the burst windows of the run
                now_s = (bench.h.cycle - take) / o.clock_hz
                inside = any(lo <= now_s < hi for lo, hi in o.imu_bursts)
                mti.faults = faults if inside else clean
            if progress is not None:
                progress(min(1.0, (bench.h.cycle - take) / max(end - take, 1)))
        if bench.h.steps_left():
            raise EngineError(f"{bench.h.steps_left()} encoder steps were not taken")
        bench.ok(p.Command.STOP)
        status = bench.wait_status(lambda st: st["state"] == p.State.IDLE,
                                   "the end of the session", 5.0)
        imu = bench.imu_stream()
        if download is not None:
            from ..host.device import Device

            with Device("simulated logger", baud=LINK_BAUD, timeout=60.0,
                        serial=bench.serial()) as dev:
                dev.download(download)
        clocks = bench.h.cycle
    header = p.header_from_registers(regs, values, clock_hz=o.clock_hz,
                                     firmware_id=o.firmware_id,
                                     session_id=status["session_id"])
    stream = CountStream(np.concatenate([np.zeros((1, n), np.int32), run.counts.counts]),
                         period)
    want = golden.run(header, stream, imu, imu_timeout_cycles=values["IMU_TIMEOUT"])
    valid = [(e.t_end, e.sample) for e in mti.log
             if e.kind == "data" and e.valid and e.sample is not None]
    return RtlResult(chip, header, want, status, clocks, time.perf_counter() - t_wall, imu,
                     valid)
