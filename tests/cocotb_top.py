"""cocotb scenarios of the whole logger (``odoscope_top``, generated Verilog of rtl.top):
the host's command line, the IMU and the NAND pins, all at the pins.

Loaded inside the simulator by tests/test_cocotb_top.py; the top is built with
:data:`TOP`: a 7.3728 MHz clock, so a bit of the command line (921600 baud) is 8 clocks
and one of the IMU line (460800) 16. Nothing runs Python per clock: the UARTs
(sim.uart_bus), the MTi-30 (sim.mti30_bus), the NAND chip (sim.nand_bus) and the
encoders (sim.quadrature_bus) wake at their line and pin events only.

- The commands: every request and every error reply of the protocol at the RTL's pins,
  reply for reply against the reference logger (sim.device_model) fed the same bytes;
  garbage on the line, then a request that is answered.
- The IMU: an MTi-30 emulator from power-up (configured by the logger: STATUS flag
  IMU_CONFIGURED), a session whose records, read back through the link, are the golden
  model's with the packets the receiver took, and hold the emulator's last valid
  message; a corrupted IMU stream that never corrupts a record, with the STATUS IMU
  counters equal to the reference parse of the emulator's line.
- The full cycle with the real ``odoscope device`` commands on a pty (sim.pty_bridge):
  info, config --set, arm, encoders, stop, status, download; the image is the NAND
  chip's and decodes to the golden model's records; then erase --yes: every good block
  of the chip erased, the bad block's mark kept, the logger IDLE at the first good row.

SEED picks the random choices. Internal signals read (not driven) by the benches:
:data:`PROBES`.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cocotb
import numpy as np
from cocotb.clock import Clock
from cocotb.simtime import get_sim_time
from cocotb.triggers import ClockCycles, ReadOnly, RisingEdge, Timer

from odoscope.host import protocol as p
from odoscope.host import reader
from odoscope.host.format import PAGE_SIZE, NandGeometry, SessionHeader
from odoscope.host.image import FlashImage, write_image
from odoscope.host.onfi import READ_ID_00, ArrayTiming
from odoscope.rtl.quadrature import latency
from odoscope.sim import golden
from odoscope.sim.device_model import DeviceModel
from odoscope.sim.encoder import QuadratureWaveform, expected_stream, waves_for
from odoscope.sim.mti30 import Faults, Mti30
from odoscope.sim.mti30_bus import Mti30Bus
from odoscope.sim.nand import NandChip
from odoscope.sim.nand_bus import NandModel
from odoscope.sim.quadrature_bus import QuadratureSource
from odoscope.sim.streams import CountStream, ImuStream
from odoscope.sim.uart_bus import UartSink, UartSource

N = 3
SEED = int(os.environ.get("SEED", "1"))
#: FULL=0 (Icarus, about 7x slower on this design) runs a subset of each scenario: fewer
#: cases of each error, no page read-outs (a page is 170,000 clocks on the line).
FULL = os.environ.get("FULL", "1") == "1"
LINK_BAUD = 921_600
IMU_BAUD = 460_800
CLOCK_HZ = 8 * LINK_BAUD
PERIOD_PS = 2 * round(1e12 / CLOCK_HZ / 2)
PERIOD_S = PERIOD_PS * 1e-12
FIRMWARE_ID = 0x0D05C0DE
TIMING_MODE = 5
LED_SLOT = 64
#: The top's options in this build (tests/test_cocotb_top.py converts it).
TOP = {"n_odometers": N, "clock_hz": CLOCK_HZ, "timing_mode": TIMING_MODE,
       "link_baud": LINK_BAUD, "imu_baud": IMU_BAUD, "firmware_id": FIRMWARE_ID,
       "led_slot_cycles": LED_SLOT,
       "recorder": {"max_blocks": 64, "max_pages_per_block": 64,
                    "controller": {"reset_timeout_us": 100, "read_timeout_us": 50,
                                   "program_timeout_us": 40, "erase_timeout_us": 60}},
       "imu": {"ack_timeout_us": 2000, "boot_timeout_us": 5000}}
#: 4 pages per block, 32 blocks: 128 pages; block 5 is a factory bad block.
GEOMETRY = NandGeometry(2048, 64, 4, 32)
BAD_BLOCKS = {5: 0}
FAST = ArrayTiming().scaled(0.02)  # tPROG 4 us, tBERS 14 us, tR 0.5 us
REGISTERS = p.register_map(N)
REG = {r.name: r for r in REGISTERS}
FILTER = p.config_defaults(REGISTERS)["FILTER_CYCLES"]
LAT = latency(FILTER)
#: Longest a reply frame may take to start after the previous one (a page read).
FRAME_TIMEOUT_S = 40e-3
#: Quiet time after the expected replies in which no further reply may come (an extra
#: reply is also caught before the next request).
QUIET_S = 200e-6
#: Internal signals the benches read: the core's armed flag (the arm cycle) and the IMU
#: receiver's sample beats (the packets the core took), by their Verilog hierarchy.
PROBES = {"armed": ("recorder", "core", "status__armed"),
          "imu_valid": ("imu_receiver", "samples__valid"),
          "imu_payload": ("imu_receiver", "samples__payload")}


def rng(k: int) -> np.random.Generator:
    return np.random.default_rng([SEED, k])


def now_s() -> float:
    return get_sim_time("step") * 1e-12


def probe(dut, name: str):
    handle = dut
    for part in PROBES[name]:
        handle = getattr(handle, part)
    return handle


def chip() -> NandChip:
    return NandChip(GEOMETRY, array=FAST, seed=SEED, bad_blocks=BAD_BLOCKS)


def reference_logger() -> DeviceModel:
    """The reference logger with this build's identity and the chip's bad blocks."""
    return DeviceModel(N, flash=FlashImage(GEOMETRY, set(BAD_BLOCKS)), clock_hz=CLOCK_HZ,
                       firmware_id=FIRMWARE_ID, link_baud=LINK_BAUD,
                       timing_mode=TIMING_MODE, manufacturer_id=READ_ID_00[0],
                       device_id=READ_ID_00[1])


def split(data: bytes) -> list[bytes]:
    return p.FrameSplitter(p.MAX_REPLY_FRAME).feed(data)


def describe(frame: bytes) -> str:
    try:
        content = p.decode_frame(frame)
    except p.ProtocolError as e:
        return f"<garbled: {e.message}>"
    try:
        r = p.parse_reply(content)
    except p.ProtocolError:
        return f"content {content[:24].hex()}"
    command = r.command.name if isinstance(r.command, p.Command) else "NO_COMMAND"
    return f"{command} tag {r.tag} {r.status.name} data {r.data[:24].hex()}" + (
        f"... ({len(r.data)} bytes)" if len(r.data) > 24 else "")


class Link:
    """The host's end of the command line at the top's uart_rx/uart_tx pins."""

    def __init__(self, dut) -> None:
        self.source = UartSource(dut.uart_rx, LINK_BAUD)
        self.sink = UartSink(dut.uart_tx, LINK_BAUD)
        self.splitter = p.FrameSplitter(p.MAX_REPLY_FRAME)
        self.frames: collections.deque[bytes] = collections.deque()
        self.tag = 0

    def next_tag(self) -> int:
        self.tag = self.tag % 255 + 1
        return self.tag

    def _take(self) -> None:
        self.frames.extend(self.splitter.feed(self.sink.read_nowait()))

    async def frames_for(self, wire: bytes, count: int, *, quiet_s: float = 0.0,
                         timeout_s: float = FRAME_TIMEOUT_S) -> list[bytes]:
        """Send ``wire``; the next ``count`` reply frames (AssertionError when one does
        not come within ``timeout_s`` of the previous one), then none for ``quiet_s``."""
        self._take()
        if self.frames:
            raise AssertionError(f"unexpected reply before the request: "
                                 f"{describe(self.frames[0])}")
        self.source.write_nowait(wire)
        await self.source.wait()
        out: list[bytes] = []
        while len(out) < count:
            if self.frames:
                out.append(self.frames.popleft())
                continue
            if not await self.sink.wait(timeout_s * 1e9):
                raise AssertionError(f"reply {len(out) + 1} of {count} did not come within "
                                     f"{timeout_s * 1e3:g} ms (got {[describe(f) for f in out]})")
            self._take()
        if quiet_s:
            await Timer(quiet_s, unit="sec", round_mode="ceil")
        self._take()
        if self.frames:
            raise AssertionError(f"a reply more than the {count} expected: "
                                 f"{describe(self.frames[0])}")
        return out

    async def request(self, command: p.Command, args: bytes = b"", *, replies: int = 1,
                      quiet_s: float = 0.0) -> list[p.Reply]:
        tag = self.next_tag()
        frames = await self.frames_for(p.encode_request(command, tag, args), replies,
                                       quiet_s=quiet_s)
        out = [p.parse_reply(p.decode_frame(f)) for f in frames]
        for r in out:
            if (r.command, r.tag) != (command, tag):
                raise AssertionError(f"{command.name}: reply {describe(frames[0])}")
        return out

    async def ok(self, command: p.Command, args: bytes = b"") -> bytes:
        (r,) = await self.request(command, args)
        if r.status is not p.Status.OK:
            raise AssertionError(f"{command.name} refused: {r.status.name}")
        return r.data

    async def status(self) -> dict[str, int]:
        return p.unpack(p.STATUS, await self.ok(p.Command.STATUS))

    async def wait_state(self, state: p.State, limit_s: float = 0.2,
                         poll_s: float = 1e-3) -> dict[str, int]:
        t_end = now_s() + limit_s
        while True:
            st = await self.status()
            if st["state"] == state:
                return st
            if now_s() > t_end:
                raise AssertionError(f"state {p.State(st['state']).name}, not {state.name}, "
                                     f"after {limit_s} s")
            await Timer(poll_s, unit="sec", round_mode="ceil")

    async def wait_flag(self, flag: p.StatusFlag, limit_s: float,
                        poll_s: float = 2e-3) -> dict[str, int]:
        t_end = now_s() + limit_s
        while True:
            st = await self.status()
            if st["flags"] & flag:
                return st
            if now_s() > t_end:
                raise AssertionError(f"no {flag.name} after {limit_s} s (flags "
                                     f"{p.StatusFlag(st['flags'])!r})")
            await Timer(poll_s, unit="sec", round_mode="ceil")

    async def write_config(self, **values: int) -> None:
        await self.ok(p.Command.WRITE_CONFIG, p.pack_write_config(
            [(REG[k].address, v) for k, v in values.items()]))

    async def read_pages(self, start: int, count: int) -> list[bytes]:
        replies = await self.request(p.Command.READ_PAGES, p.pack(
            p.READ_PAGES_ARGS, {"start_row": start, "count": count}), replies=count)
        pages = []
        for k, r in enumerate(replies):
            if r.status is not p.Status.OK or int.from_bytes(r.data[:4], "little") != start + k:
                raise AssertionError(f"page reply {k}: {r.status.name}, row "
                                     f"{int.from_bytes(r.data[:4], 'little')}")
            pages.append(r.data[4:])
        return pages


class TB:
    """Clock, reset, the NAND chip on the nand_* pins, the encoders, the command line."""

    def __init__(self, dut, what: str) -> None:
        self.dut = dut
        self.what = f"{what} (seed {SEED})"
        self.chip = chip()
        Clock(dut.clk, PERIOD_PS, unit="ps").start()
        dut.rst.value = 1
        dut.odo_a.value = 0
        dut.odo_b.value = 0
        dut.imu_rx.value = 1
        self.nand = NandModel(dut, "nand", self.chip, sep="_", seed=SEED, start=False)
        self.encoders = QuadratureSource(dut, "odo", dut.clk)
        self.link = Link(dut)
        self.arm_edge_s: float | None = None
        self.imu_beats: list[tuple[float, int]] = []
        self._watchers = [cocotb.start_soon(self._watch_arm()),
                          cocotb.start_soon(self._watch_imu())]

    def fail(self, message: str) -> AssertionError:
        return AssertionError(f"{self.what}: {message}")

    async def reset(self) -> None:
        await ClockCycles(self.dut.clk, 4)
        self.nand.start()
        self.dut.rst.value = 0
        await RisingEdge(self.dut.clk)

    async def _watch_arm(self) -> None:
        armed = probe(self.dut, "armed")
        while True:
            await RisingEdge(armed)
            self.arm_edge_s = now_s()
            if self.encoders.waves:
                self.encoders.play()  # cycle 0 of the waves is the arm cycle + 1

    async def _watch_imu(self) -> None:
        valid, payload = probe(self.dut, "imu_valid"), probe(self.dut, "imu_payload")
        while True:
            await RisingEdge(valid)
            t = now_s()
            await ReadOnly()  # the payload of the same clock edge (Icarus: updated after)
            self.imu_beats.append((t, int(payload.value)))

    def imu_stream(self) -> ImuStream:
        """The packets the core took, in cycles from the arm cycle (ImuStream)."""
        assert self.arm_edge_s is not None
        rows = []
        for t, value in self.imu_beats:
            cycle = round((t - self.arm_edge_s) / PERIOD_S) + 1
            if cycle >= 0:
                rows.append((cycle, *unpack_imu(value)))
        if not rows:
            return ImuStream(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
        c, r, pi, y, n = zip(*rows, strict=True)
        bits = np.array([r, pi, y], np.uint32)
        return ImuStream(np.array(c), bits[0].view(np.float32), bits[1].view(np.float32),
                         bits[2].view(np.float32), np.array(n))

    def sample_time(self, timestamp: int) -> float:
        """Simulator time (s) of the start of cycle ``timestamp`` of the session."""
        assert self.arm_edge_s is not None
        return self.arm_edge_s + (timestamp - 1) * PERIOD_S

    async def led(self, periods: int = 2) -> str:
        """The LED over ``periods`` pattern periods, one character per slot, from a slot
        after an LED edge (``"1"``: on)."""
        led = self.dut.status_led
        await led.value_change
        await ClockCycles(self.dut.clk, LED_SLOT // 2)
        out = []
        for _ in range(16 * periods):
            out.append(str(int(led.value)))
            await ClockCycles(self.dut.clk, LED_SLOT)
        return "".join(out)

    def check_led(self, seen: str, pattern: str, what: str) -> None:
        doubled = pattern * 3
        if not all(seen[k:k + 16] in doubled for k in range(0, len(seen) - 15, 16)):
            raise self.fail(f"LED {what}: {seen}, not the pattern {pattern}")


def unpack_imu(value: int) -> tuple[int, int, int, int]:
    """roll, pitch, yaw bits and counter of an imu_struct() value."""
    return (value & 0xFFFFFFFF, (value >> 32) & 0xFFFFFFFF, (value >> 64) & 0xFFFFFFFF,
            (value >> 96) & 0xFFFF)


#: The LED patterns of docs/top.md, slot by slot from slot 0 (1: on).
LED_IDLE = "1" + "0" * 15
LED_LOGGING = "1" * 14 + "00"
LED_ERROR = "10" * 8
LED_BUSY = "1" * 8 + "0" * 8


# --------------------------------------------------------------------------- commands


class Both:
    """Requests to the RTL and to the reference logger; their replies compared."""

    def __init__(self, tb: TB, model: DeviceModel) -> None:
        self.tb, self.model = tb, model

    async def same(self, wire: bytes, what: str, *, compare=None) -> list[bytes]:
        """Both get ``wire``; the RTL's reply frames must be the model's, byte for byte,
        or with ``compare(got, want)`` on the decoded replies (command, tag and status
        always equal). Returns the RTL's frames."""
        # the model gets one frame at a time, as a line delivers them to a logger that
        # answers each before the next one is complete
        want = []
        for part in wire.split(b"\x00")[:-1]:
            want += split(self.model.feed(part + b"\x00"))
        tail = wire.rsplit(b"\x00", 1)[1] if b"\x00" in wire else wire
        want += split(self.model.feed(tail))
        got = await self.tb.link.frames_for(wire, len(want), quiet_s=0 if want else QUIET_S)
        for k, (g, w) in enumerate(zip(got, want, strict=True)):
            if g == w:
                continue
            gr, wr = p.parse_reply(p.decode_frame(g)), p.parse_reply(p.decode_frame(w))
            if compare is None or (gr.command, gr.tag, gr.status) != (wr.command, wr.tag,
                                                                        wr.status):
                raise self.tb.fail(f"{what}: reply {k}\n rtl   {describe(g)}\n "
                                   f"model {describe(w)}")
            compare(gr, wr)
        return got

    async def request(self, command: int, args: bytes = b"", what: str = "", **kw):
        tag = self.tb.link.next_tag()
        return await self.same(p.encode_request(command, tag, args),
                               what or f"{p.Command(command).name} {args.hex()}", **kw)


#: STATUS fields whose value is defined by what happened, not by when it was read.
DEFINED_STATUS = ("state", "session_id", "samples", "records", "overflows", "lost_records",
                  "data_pages", "pages_written", "append_row", "bad_blocks",
                  "program_failures", "erase_failures", "corrected_bits",
                  "uncorrectable_sectors", "qep_errors", "link_errors",
                  "link_framing_errors")
IMU_FLAGS = p.StatusFlag.IMU_CONFIGURED | p.StatusFlag.IMU_NO_ANSWER | p.StatusFlag.IMU_STALE


def status_compare(tb: TB, fields=DEFINED_STATUS):
    def compare(got: p.Reply, want: p.Reply) -> None:
        g, w = p.unpack(p.STATUS, got.data), p.unpack(p.STATUS, want.data)
        diff = {f: (g[f], w[f]) for f in fields if g[f] != w[f]}
        if g["flags"] & ~IMU_FLAGS != w["flags"] & ~IMU_FLAGS:
            diff["flags"] = (p.StatusFlag(g["flags"]), p.StatusFlag(w["flags"]))
        if diff:
            raise tb.fail(f"STATUS (rtl, model): {diff}")
    return compare


def frame(content: bytes) -> bytes:
    return p.encode_frame(content)


@cocotb.test()
async def test_every_command_and_error_reply_against_the_reference_logger(dut):
    tb = TB(dut, "commands")
    model = reference_logger()
    both = Both(tb, model)
    C = p.Command
    await tb.reset()
    await tb.link.wait_state(p.State.IDLE)

    # identity, configuration, atomic writes and their errors
    await both.request(C.IDENTIFY)
    await both.request(C.READ_CONFIG)
    write = [(REG["SAMPLING_DISTANCE"].address, 16), (REG["ENABLE_MASK"].address, 0b101),
             (REG["COUNTS_PER_M_1"].address, p.f32_bits(80010.0)),
             (REG["ANGLE_DEG_2"].address, p.f32_bits(-120.0)),
             (REG["PIPE_OUTER_DIAMETER"].address, 0)]
    await both.request(C.WRITE_CONFIG, p.pack_write_config(write))
    await both.request(C.READ_CONFIG)
    bad = [
        [(0, 20), (len(REGISTERS), 1)],                                 # BAD_REGISTER, pair 1
        [(0, 20), (1, 1), (200, 0)],                                    # BAD_REGISTER, pair 2
        [(REG["SAMPLING_DISTANCE"].address, 0)],                        # OUT_OF_RANGE
        [(0, 21), (REG["SAMPLING_DISTANCE"].address, 1 << 19)],         # OUT_OF_RANGE, pair 1
        [(REG["ENABLE_MASK"].address, 0b1000)],
        [(REG["IMU_BAUD"].address, 460801)],
        [(REG["IMU_TIMEOUT"].address, 0)],
        [(REG["FILTER_CYCLES"].address, 256)],
        [(REG["ODOMETER_RADIUS"].address, p.f32_bits(0.0))],            # positive: not +0
        [(REG["ODOMETER_RADIUS"].address, 0x7FC00000)],                 # NaN
        [(REG["PIPE_OUTER_DIAMETER"].address, 0x80000000)],             # non_negative: -0
        [(REG["ANGLE_DEG_0"].address, 0xFF800000)],                     # finite: -inf
        [(REG["COUNTS_PER_M_2"].address, p.f32_bits(-1.0))],
    ]
    for pairs in bad if FULL else bad[1:4] + bad[9:10]:
        await both.request(C.WRITE_CONFIG, p.pack_write_config(pairs))
    await both.request(C.READ_CONFIG, what="READ_CONFIG after refused writes")
    lengths = ((C.WRITE_CONFIG, b"\x00\x01\x00\x00"), (C.READ_PAGES, bytes(7)),
               (C.ARM, b"\x00"), (C.WRITE_CONFIG, b""), (C.WRITE_CONFIG, bytes(6)),
               (C.IDENTIFY, b"\x00"), (C.READ_CONFIG, b"\x01\x02"), (C.STOP, b"\x00"),
               (C.STATUS, b"\x00"), (C.READ_PAGES, bytes(9)), (C.ERASE_ALL, bytes(3)))
    for command, args in lengths if FULL else lengths[:3]:
        await both.request(command, args, what=f"BAD_LENGTH {command.name}")
    for code in (0x00, 0x09, 0x7E, 0x7F, 0x81, 0xFF) if FULL else (0x09, 0x81):
        await both.request(code, what=f"UNKNOWN_COMMAND 0x{code:02X}")

    # framing: CRC, COBS, short content, too long, empty frames
    good = p.encode_request(C.IDENTIFY, 99)
    body = bytearray(p.cobs.decode(good[:-1]))
    body[-1] ^= 0x01
    for wire, what in (
            (p.cobs.encode(bytes(body)) + b"\x00", "BAD_CRC"),
            (b"\x05\x01\x02\x00", "BAD_FRAME: COBS code past the end"),
            (frame(b"\x01"), "BAD_FRAME: content of 1 byte"),
            (p.cobs.encode(b"\x01\x02\x03") + b"\x00", "BAD_FRAME: body of 3 bytes"),
            (p.cobs.encode(bytes(rng(1).integers(0, 256, 300, dtype=np.uint8))) + b"\x00",
             "TOO_LONG: a body of 300 bytes"),
            (p.cobs.encode(bytes(rng(2).integers(1, 256, p.MAX_REQUEST_BODY + 1,
                                                 dtype=np.uint8))) + b"\x00",
             "TOO_LONG by one byte"),
            (b"\x00\x00\x00", "empty frames: no reply")):
        await both.same(wire, what)
    await both.request(C.IDENTIFY, what="IDENTIFY after the framing errors")

    # state rules while idle, read-out of the erased chip, erase token
    await both.request(C.STOP, what="NOT_LOGGING")
    pages = GEOMETRY.pages
    ranges = ((0, 0), (pages - 1, 2), (pages, 1), (0, p.MAX_READ_PAGES + 1), (0xFFFFFFFF, 2))
    for start, count in ranges if FULL else ranges[:2]:
        await both.request(C.READ_PAGES, p.pack(p.READ_PAGES_ARGS, {"start_row": start,
                                                                     "count": count}),
                           what=f"BAD_ADDRESS {start}+{count}")
    await both.request(C.ERASE_ALL, (p.ERASE_TOKEN ^ 1).to_bytes(4, "little"),
                       what="BAD_TOKEN")
    await both.request(C.STATUS, compare=status_compare(tb))

    # a session: arm, the refusals while logging, the header page as the model writes it
    await both.request(C.ARM)
    st = await tb.link.wait_flag(p.StatusFlag.HEADER_WRITTEN, 0.05)
    if st["state"] != p.State.LOGGING:
        raise tb.fail(f"state {p.State(st['state']).name} after ARM")
    tb.check_led(await tb.led(), LED_LOGGING, "logging")
    await both.request(C.STATUS, compare=status_compare(
        tb, ("state", "session_id", "bad_blocks", "link_errors")))
    await both.request(C.WRITE_CONFIG, p.pack_write_config([(0, 20)]), what="BUSY write")
    await both.request(C.WRITE_CONFIG, p.pack_write_config([(200, 20)]),
                       what="BUSY before BAD_REGISTER")
    await both.request(C.ARM, what="BUSY arm")
    await both.request(C.ERASE_ALL, p.ERASE_TOKEN.to_bytes(4, "little"), what="BUSY erase")
    await both.request(C.ERASE_ALL, bytes(4), what="BAD_TOKEN before BUSY")
    if FULL:  # a page is 2112 bytes on the line: 23 ms at 921600 baud
        await both.request(C.READ_PAGES, p.pack(p.READ_PAGES_ARGS, {"start_row": 0,
                                                                     "count": 1}),
                           what="the header page while logging")
    await both.request(C.READ_CONFIG, what="READ_CONFIG while logging")
    await both.request(C.STOP)
    await both.request(C.STOP, what="NOT_LOGGING after STOP")
    await tb.link.wait_state(p.State.IDLE)
    await both.request(C.STATUS, compare=status_compare(tb))
    if FULL:
        await both.request(C.READ_PAGES, p.pack(p.READ_PAGES_ARGS, {"start_row": 1,
                                                                     "count": 1}),
                           what="the session-end page")

    # erase-all
    await both.request(C.ERASE_ALL, p.ERASE_TOKEN.to_bytes(4, "little"))
    await tb.link.wait_state(p.State.IDLE)
    await both.request(C.STATUS, compare=status_compare(tb))
    if FULL:
        await both.request(C.READ_PAGES, p.pack(p.READ_PAGES_ARGS, {"start_row": 0,
                                                                     "count": 1}),
                           what="erased again")

    # a break on the line: one UART framing error, counted
    dut.uart_rx.value = 0
    await Timer(30, unit="us")
    dut.uart_rx.value = 1
    await Timer(20, unit="us")
    model.counters["link_framing_errors"] += 1
    await both.request(C.STATUS, compare=status_compare(tb), what="STATUS after a break")

    # garbage (zeros included), then a request: every frame answered as the model does
    r = rng(3)
    garbage = bytes(r.integers(0, 256, 200, dtype=np.uint8))
    garbage = bytes(b if r.random() > 0.05 else 0 for b in garbage)
    await both.same(garbage + b"\x00" + p.encode_request(C.IDENTIFY, 7), "garbage, IDENTIFY")
    await both.same(bytes(r.integers(1, 256, 40, dtype=np.uint8)) + b"\x00"
                    + p.encode_request(C.STATUS, 8), "garbage, STATUS",
                    compare=lambda g, w: None if g.command is not C.STATUS
                    else status_compare(tb)(g, w))
    # the LED: the IMU never answered, so idle shows the error pattern
    if not (await tb.link.status())["flags"] & p.StatusFlag.IMU_NO_ANSWER:
        raise tb.fail("no IMU on the line, but no IMU_NO_ANSWER")
    tb.check_led(await tb.led(), LED_ERROR, "idle without an IMU")


# --------------------------------------------------------------------------- sessions


def motion(samples: int, k: int, sd: int, span_cycles: int) -> CountStream:
    """About ``samples`` forward samples of Sd ``sd`` spread over ``span_cycles``, random
    speeds per odometer and a little reverse travel."""
    r = rng(k)
    counts_needed = samples * sd
    period = max(8, span_cycles * 3 // counts_needed)
    steps = span_cycles // period
    counts = r.integers(2, 5, (steps, N))
    back = r.random(steps) < 0.03
    counts[back] = -counts[back]
    return CountStream(counts, period)


def waves_from(stream: CountStream, start: int = 4) -> list[QuadratureWaveform]:
    return waves_for(stream, LAT, start)


def expected_counts(waves: list[QuadratureWaveform], n_cycles: int) -> CountStream:
    """The counts from the arm cycle: the waves play from the cycle after it."""
    counts = expected_stream(waves, n_cycles).counts
    return CountStream(np.vstack([np.zeros((1, N), np.int32), counts]), 1)


def records_of(path: Path, session_id: int) -> tuple[reader.SessionInfo, np.ndarray]:
    scan = reader.scan_image(path)
    found = [s for s in scan.sessions if s.session_id == session_id]
    assert len(found) == 1, [s.summary() for s in scan.sessions]
    chunks = list(scan.iter_records(found[0]))
    return found[0], (np.concatenate(chunks) if chunks else np.zeros(0))


def compare_records(tb: TB, got: np.ndarray, want: np.ndarray, what: str) -> None:
    for k, (g, w) in enumerate(zip(got, want, strict=False)):
        if g != w:
            t = int(g["timestamp"])
            beats = [(c, n) for c, n in zip(tb.imu_stream().cycle.tolist(),
                                            tb.imu_stream().counter.tolist(), strict=True)
                     if abs(c - t) < 40_000] if tb.arm_edge_s is not None else []
            raise AssertionError(f"{what}: record {k} differs\n flash  {g}\n golden {w}\n"
                          f" IMU packets taken near cycle {t} (cycle, counter): {beats}")
    if len(got) != len(want):
        raise tb.fail(f"{what}: {len(got)} records on the flash, golden {len(want)}")


async def logged_session(tb: TB, sd: int, samples: int, span_cycles: int, k: int
                         ) -> tuple[SessionHeader, list[QuadratureWaveform], int]:
    """Configure Sd, load the waves, ARM through the link, let them play, STOP; returns
    the header ARM wrote (as the registers give it), the waves and the cycles played."""
    link = tb.link
    await link.write_config(SAMPLING_DISTANCE=sd)
    waves = waves_from(motion(samples, k, sd, span_cycles))
    tb.encoders.load(waves)
    await ClockCycles(tb.dut.clk, 16)  # the start levels pass the synchronisers
    st = await link.status()
    await link.ok(p.Command.ARM)
    await tb.encoders.wait()
    n_cycles = tb.encoders.last_cycle + LAT + 8
    await ClockCycles(tb.dut.clk, LAT + 8)
    await link.ok(p.Command.STOP)
    await link.wait_state(p.State.IDLE)
    config = await link.ok(p.Command.READ_CONFIG)
    regs = {r.name: int.from_bytes(config[4 * r.address:4 * r.address + 4], "little")
            for r in REGISTERS}
    header = p.header_from_registers(REGISTERS, regs, clock_hz=CLOCK_HZ,
                                     firmware_id=FIRMWARE_ID, session_id=st["append_row"])
    return header, waves, n_cycles, regs


async def download(tb: TB, path: Path, rows: int) -> bytes:
    pages = await tb.link.read_pages(0, rows)
    image = b"".join(pages)
    path.write_bytes(image)
    if image != tb.chip.raw()[:rows * PAGE_SIZE]:
        raise tb.fail("the pages read through the link are not the chip's")
    return image


def check_header(tb: TB, info: reader.SessionInfo, h: SessionHeader) -> None:
    want = SessionHeader.unpack(h.pack())
    if info.header != want:
        raise tb.fail(f"header\n flash  {info.header}\n want   {want}")


# --------------------------------------------------------------------------- IMU


SETTLE_S = 100e-6


def truth(t):
    t = np.asarray(t, dtype=np.float64)
    return 40 * np.sin(3 * t) + 1, 15 * np.cos(5 * t) - 3, 175 * np.sin(0.9 * t + 2)


async def quiet_moment(mti: Mti30, ahead_s: float = 400e-6) -> float:
    """Wait for a time with no IMU message on the line now or within ``ahead_s``, the
    last one at least SETTLE_S old: a STATUS read then sees settled counters."""
    while True:
        t = now_s()
        nxt = mti.next_event()
        if all(e.t_end <= t - SETTLE_S or e.t_start > t + ahead_s for e in mti.log if e.wire) \
                and (nxt is None or nxt > t + ahead_s):
            return t
        await Timer(50, unit="us")


IMU_COUNTERS = {"imu_messages": "messages", "imu_bad_checksum": "bad_checksum",
                "imu_truncated": "truncated", "imu_unknown": "unknown"}


async def imu_session(dut, what: str, mti: Mti30, samples: int, span_cycles: int):
    """Power up with ``mti`` on the IMU pins until IMU_CONFIGURED, log ``samples`` samples
    over ``span_cycles``, read the session back (through the link; FULL=0: the chip's
    dump) and check the records, the packets taken and the STATUS IMU counters."""
    tb = TB(dut, what)
    Mti30Bus(dut, mti, prefix="imu")
    await tb.reset()
    st = await tb.link.wait_flag(p.StatusFlag.IMU_CONFIGURED, 0.1)
    if st["flags"] & p.StatusFlag.IMU_NO_ANSWER:
        raise tb.fail("IMU_NO_ANSWER with IMU_CONFIGURED")
    if (mti.state, mti.baud) != ("measurement", IMU_BAUD):
        raise tb.fail(f"the MTi is {mti.state} at {mti.baud}")
    await tb.link.wait_state(p.State.IDLE)
    t0 = await quiet_moment(mti)
    before = await tb.link.status()
    first = next((k for k, e in enumerate(mti.log) if e.t_start > t0), len(mti.log))
    header, waves, n_cycles, regs = await logged_session(tb, 16, samples, span_cycles, 10)
    t1 = await quiet_moment(mti)
    after = await tb.link.status()
    path = Path(tempfile.mkdtemp()) / "imu.img"
    if FULL:  # the header and data pages, through the link
        await download(tb, path, header.session_id + 1 + after["data_pages"])
    else:
        tb.chip.dump(path)
    info, got = records_of(path, header.session_id)
    check_header(tb, info, header)
    want = golden.run(header, expected_counts(waves, n_cycles), tb.imu_stream(),
                      imu_timeout_cycles=regs["IMU_TIMEOUT"])
    compare_records(tb, got, want, tb.what)
    if len(got) < samples // 2 or after["records"] != len(got):
        raise tb.fail(f"{len(got)} records, STATUS says {after['records']}")
    # the packets the core took: the emulator's valid messages with Euler angles, in
    # order, none missing, each taken within a few clocks of its end (mid stop bit)
    bit = 1 / IMU_BAUD
    done = [e for e in mti.log if e.kind == "data" and e.valid and e.sample is not None
            and e.sample.has_euler and e.t_end <= now_s() - 40 * PERIOD_S]
    taken = [unpack_imu(v) for _, v in tb.imu_beats]
    if taken[:len(done)] != [imu_of(e.sample) for e in done] or len(taken) > len(done) + 1:
        raise tb.fail(f"{len(taken)} packets taken, {len(done)} valid messages sent")
    for (t, _), e in zip(tb.imu_beats, done, strict=False):
        if not e.t_end - bit <= t <= e.t_end + 40 * PERIOD_S:
            raise tb.fail(f"packet {e.sample.packet_counter} taken at {t} s, its message "
                          f"ended at {e.t_end} s")
    # each record holds the last valid message completed after the arm and before its
    # sample, or nothing before the first (either of two when a message ended within a
    # few clocks of the arm or of the sample)
    assert tb.arm_edge_s is not None
    settle = 40 * PERIOD_S

    def last(after: float, before: float):
        found = [e.sample for e in done if after < e.t_end <= before]
        return imu_of(found[-1] if found else None)

    for rec in got:
        t = tb.sample_time(int(rec["timestamp"]))
        options = {last(tb.arm_edge_s + settle, t - settle),
                   last(tb.arm_edge_s - bit, t + bit)}
        if imu_fields(rec) not in options:
            raise tb.fail(f"record {int(rec['sample_index'])} at {t} s holds "
                          f"{imu_fields(rec)}, the last valid message is {options}")
    # the STATUS IMU counters between the two reads: the reference parse of the line,
    # and the emulator's log (each bad message counted once: no header corruption)
    _, ref = mti.reference_parse(20 / mti.line_baud, first=first, until=t1)
    delta = {k: after[k] - before[k] for k in IMU_COUNTERS}
    if delta != {k: ref[v] for k, v in IMU_COUNTERS.items()}:
        raise tb.fail(f"IMU counters {delta}, reference parse {ref}")
    sent = [e for e in mti.log[first:] if e.wire and e.t_end <= t1]
    log = {"imu_messages": sum(e.valid for e in sent),
           "imu_bad_checksum": sum(bool({"corrupt", "bad_checksum"} & set(e.faults))
                                   and "truncated" not in e.faults for e in sent),
           "imu_truncated": sum("truncated" in e.faults for e in sent), "imu_unknown": 0}
    if delta != log:
        raise tb.fail(f"IMU counters {delta}, the emulator's log {log}")
    for k in ("imu_framing_errors", "imu_overruns"):
        if after[k] != before[k]:
            raise tb.fail(f"{k}: {after[k] - before[k]} on the IMU line")
    return tb, mti, got


def imu_fields(rec) -> tuple[int, int, int, int]:
    """roll, pitch, yaw bits and the counter a record holds."""
    return (*(int(np.asarray(rec[f"imu_{n}"]).view(np.uint32)) for n in ("roll", "pitch",
                                                                         "yaw")),
            int(rec["imu_counter"]))


def imu_of(sample) -> tuple[int, int, int, int]:
    """What a record holds after ``sample`` (all 0 before any)."""
    if sample is None:
        return (0, 0, 0, 0)
    return (sample.roll_bits, sample.pitch_bits, sample.yaw_bits, sample.packet_counter)


@cocotb.test()
async def test_the_imu_is_configured_at_power_up_and_records_hold_its_messages(dut):
    """A factory-fresh MTi-30 (115200 baud, quaternions at 100 Hz) on the IMU pins from
    power-up: the logger configures it, and a session's records hold its messages."""
    mti = Mti30(attitude=truth, faults=Faults(seed=SEED))
    tb, mti, got = await imu_session(dut, "imu", mti, 36 if FULL else 20,
                                     150_000 if FULL else 70_000)
    if len({imu_fields(r) for r in got}) < (6 if FULL else 3):
        raise tb.fail("too few IMU messages in the records")
    tb.check_led(await tb.led(), LED_IDLE, "idle")


@cocotb.test()
async def test_a_corrupted_imu_stream_never_corrupts_a_record(dut):
    """Bad checksums, truncated and oversized messages, corrupted data bytes: no record
    holds anything but a valid message, and every counter is exact."""
    faults = Faults(seed=SEED, corrupt_rate=0.02, bad_checksum_rate=0.2, truncate_rate=0.2,
                    oversized_rate=0.1, oversized_len=300)
    mti = Mti30(attitude=truth, faults=faults, baud=IMU_BAUD)  # configured before
    tb, mti, _ = await imu_session(dut, "corrupted imu", mti, 36 if FULL else 20,
                                     300_000 if FULL else 150_000)
    counts = mti.counts()
    if min(counts[f] for f in ("corrupt", "bad_checksum", "truncated", "oversized")) < 1:
        raise tb.fail(f"not every fault happened: {counts}")


# --------------------------------------------------------------------------- the CLI


def cli() -> list[str]:
    exe = os.environ.get("ODOSCOPE_EXE")
    if exe:
        return [exe]
    return [sys.executable, "-m", "odoscope.host.cli"]


async def pump(bridge, link: Link, done) -> None:
    """Bytes between the pty and the top's command line until ``done()``; once the line
    has been idle a while, each poll also sleeps a little (wall time), so a client that
    is starting does not make the simulator race through idle time."""
    idle = 0
    report = time.monotonic() + 5
    while not done():
        if time.monotonic() > report:
            report += 5
            cocotb.log.info("pty: %d bytes from the client, %d to it; line: %d sent, %d "
                            "received", bridge.received, bridge.sent, link.source.sent,
                            link.sink.received)
        data = bridge.poll()
        if data:
            link.source.write_nowait(data)
        out = link.sink.read_nowait()
        if out:
            bridge.send(out)
        moving = data or out or not link.source.idle() or not link.sink.idle()
        idle = 0 if moving else idle + 1
        if idle > 20:
            time.sleep(0.002)
        await Timer(20, unit="us")


async def run_cli(tb: TB, bridge, *args: str, timeout_s: float = 600) -> str:
    """Run ``odoscope device ARGS --port PTY`` to its end while the simulation serves the
    pty; its stdout (AssertionError with its stderr when it fails)."""
    argv = [*cli(), "device", *args, "--port", bridge.port, "--timeout", "300"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    task = cocotb.start_soon(pump(bridge, tb.link, lambda: proc.poll() is not None))
    while proc.poll() is None:
        if time.monotonic() - start > timeout_s:
            proc.kill()
            raise tb.fail(f"{' '.join(args)}: still running after {timeout_s} s")
        await Timer(100, unit="us")
    await task
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise tb.fail(f"odoscope device {' '.join(args)} exited {proc.returncode}: {err}")
    return out


def check_erased(tb: TB, before: bytes, out: str, st: dict) -> None:
    """After ``odoscope device erase --yes``: every page of every good block is all FFh,
    main and spare area; each factory bad block is as it was (its mark kept); the logger
    is IDLE with its next row page 0 of the first good block (docs/nand.md, erase-all)."""
    g = GEOMETRY
    size = g.pages_per_block * g.raw_page_size
    raw = tb.chip.raw()
    for block in range(g.blocks):
        got = raw[block * size:(block + 1) * size]
        if block in BAD_BLOCKS:
            mark = BAD_BLOCKS[block] * g.raw_page_size + g.page_size
            if got != before[block * size:(block + 1) * size] or got[mark] != 0x00:
                raise tb.fail(f"erase: factory bad block {block} was altered")
        elif got != b"\xff" * size:
            page = next(i for i in range(g.pages_per_block)
                        if got[i * g.raw_page_size:(i + 1) * g.raw_page_size]
                        != b"\xff" * g.raw_page_size)
            raise tb.fail(f"erase: good block {block} page {page} is not erased")
    first = min(set(range(g.blocks)) - set(BAD_BLOCKS)) * g.pages_per_block
    if st["state"] != "IDLE" or st["append_row"] != first or f"row {first}" not in out:
        raise tb.fail(f"status after erase (next row {first} expected): {st}; {out}")


@cocotb.test(skip=os.environ.get("CLI_CYCLE") != "1")
async def test_the_real_cli_configures_arms_stops_and_downloads_through_a_pty(dut):
    """``odoscope device`` info, status (until the IMU is configured), config --set, arm,
    (the encoders move), stop, status and download as subprocesses on a pty bridged to
    the top's command line, a factory-fresh MTi-30 on the IMU pins: the image is the
    chip's and holds the golden model's records. Then ``erase --yes`` and ``status
    --json``: every good block erased, the logger IDLE at the first good block's first
    row (:func:`check_erased`). The image and the golden model's image go to CLI_OUT for
    ``odoscope analyze``."""
    from odoscope.sim.pty_bridge import PtyBridge

    tb = TB(dut, "cli cycle")
    mti = Mti30(attitude=truth, faults=Faults(seed=SEED))  # factory-fresh
    Mti30Bus(dut, mti, prefix="imu")
    await tb.reset()
    out_dir = Path(os.environ.get("CLI_OUT") or tempfile.mkdtemp())
    with PtyBridge() as bridge:
        info = await run_cli(tb, bridge, "info")
        if f"{FIRMWARE_ID:08X}".lower() not in info.lower():
            raise tb.fail(f"device info:\n{info}")
        for _ in range(20):  # as a user would: the IMU is configured before arming
            flags = json.loads(await run_cli(tb, bridge, "status", "--json"))["flags"]
            if "IMU_CONFIGURED" in flags:
                break
            await Timer(5, unit="ms")
        else:
            raise tb.fail(f"the IMU is not configured after 20 status polls: {flags}")
        sd = 12
        await run_cli(tb, bridge, "config", "--set", f"sd={sd}", "--set",
                      "counts_per_m_1=80010.5", "--set", "enable_mask=7")
        # FULL=0 (Icarus): one data page (42 records of 3 odometers), as a page takes
        # about 30 s of Icarus time on the line
        waves = waves_from(motion(220, 20, sd, 60_000) if FULL else motion(30, 20, sd, 12_000))
        tb.encoders.load(waves)
        await ClockCycles(tb.dut.clk, 16)
        out = await run_cli(tb, bridge, "arm")
        if "armed" not in out:
            raise tb.fail(f"device arm: {out}")
        await tb.encoders.wait()
        n_cycles = tb.encoders.last_cycle + LAT + 8
        await ClockCycles(tb.dut.clk, LAT + 8)
        stopped = await run_cli(tb, bridge, "stop")
        status = await run_cli(tb, bridge, "status", "--json")
        image = out_dir / "run.img"
        await run_cli(tb, bridge, "download", "-o", str(image), "--no-progress")
        before = tb.chip.raw()
        erased = await run_cli(tb, bridge, "erase", "--yes", "--erase-timeout", "300")
        after_erase = json.loads(await run_cli(tb, bridge, "status", "--json"))
    check_erased(tb, before, erased, after_erase)
    st = json.loads(status)
    if st["state"] != "IDLE" or "IMU_CONFIGURED" not in st["flags"]:
        raise tb.fail(f"status after stop: {st}")
    data = image.read_bytes()
    rows = len(data) // PAGE_SIZE
    if rows < st["append_row"] or data != before[:len(data)]:
        raise tb.fail(f"the download ({rows} rows) is not the chip's contents")
    values = {**p.config_defaults(REGISTERS), "SAMPLING_DISTANCE": sd,
              "COUNTS_PER_M_1": p.f32_bits(80010.5), "ENABLE_MASK": 7}
    header = p.header_from_registers(REGISTERS, values, clock_hz=CLOCK_HZ,
                                     firmware_id=FIRMWARE_ID, session_id=st["session_id"])
    info_, got = records_of(image, st["session_id"])
    check_header(tb, info_, header)
    want = golden.run(header, expected_counts(waves, n_cycles), tb.imu_stream(),
                      imu_timeout_cycles=values["IMU_TIMEOUT"])
    compare_records(tb, got, want, tb.what)
    if len(want) < (150 if FULL else 20) or st["records"] != len(want):
        raise tb.fail(f"{len(want)} golden records, STATUS says {st['records']}: {stopped}")
    write_image(out_dir / "golden.img", header, want)
