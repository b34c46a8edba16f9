"""The Verilator harness (sim/rtl_harness.cpp, odoscope.sim.rtl_harness).

- A small hand-written top (``odoscope_harness_loop`` below: UART outputs registered
  copies of the inputs, a step acceptor with a pseudo-random ready, strobes toggling the
  armed probe) checks the harness's own parts exactly: UART sources and sinks bit for
  bit and time for time at several bauds (fractional bit times included), a framing
  error flagged, the step feeder's handshakes and the IMU beat log, the fault strobes,
  the NAND change events, get/set and the refusals.
- The whole logger (``odoscope_top``, rtl/top.py) with the NAND model at its pins: the
  start-up ends IDLE, IDENTIFY equals the reference logger's (sim/device_model); an
  MTi-30 emulator from the factory state gets configured (IMU_CONFIGURED); a session
  (WRITE_CONFIG, ARM, STOP, no motion) gives the same chip, the same replies and the
  expected header page whether the chip is stepped at events (NandAtPins) or every clock.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from odoscope.host import protocol as p
from odoscope.host.format import NandGeometry
from odoscope.host.image import FlashImage, build_header_page
from odoscope.host.onfi import READ_ID_00, ArrayTiming
from odoscope.rtl.top import top_verilog
from odoscope.sim import hdl
from odoscope.sim.device_model import DeviceModel
from odoscope.sim.mti30 import Mti30
from odoscope.sim.nand import NandChip
from odoscope.sim.rtl_harness import (
    EventFlag,
    HarnessError,
    NandAtPins,
    RtlHarness,
    build_harness,
    parse_ports,
    run_with_nand,
)

N = 3
LINK_BAUD = 230_400
IMU_BAUD = 230_400
FIRMWARE_ID = 0x0D05C0DE
TIMING_MODE = 0


#: The full-system simulation's scaled clock (docs/system.md).
CLOCK_HZ = 921_600
#: Small limits as tests/cocotb_top.py uses.
OPTIONS = {"clock_hz": CLOCK_HZ, "link_baud": LINK_BAUD, "imu_baud": IMU_BAUD,
           "timing_mode": TIMING_MODE, "firmware_id": FIRMWARE_ID,
           "recorder": {"max_blocks": 64, "max_pages_per_block": 64,
                        "controller": {"reset_timeout_us": 100, "read_timeout_us": 50,
                                       "program_timeout_us": 40, "erase_timeout_us": 60}},
           "imu": {"ack_timeout_us": 2000, "boot_timeout_us": 5000}}
GEOMETRY = NandGeometry(2048, 64, 4, 32)
BAD_BLOCKS = {5: 0}
FAST = ArrayTiming().scaled(0.02)
REGS = p.register_map(N, imu_baud=IMU_BAUD)
REG = {r.name: r for r in REGS}


@pytest.fixture(scope="module")
def top_lib():
    hdl.require("verilator")
    text, _ = top_verilog(N, **OPTIONS)
    return build_harness(text, "odoscope_top", name="top-test")


# --------------------------------------------------------------------------- loop top

LOOP = """
module odoscope_harness_loop(clk, rst, imu_rx, imu_tx, uart_rx, uart_tx, nand_ce_n, nand_cle,
  nand_ale, nand_we_n, nand_re_n, nand_wp_n, nand_io_o, nand_io_oe, nand_io_i, nand_rb_n,
  status_led, steps_valid, steps_ready, steps_payload, steps_period, enc_glitch,
  enc_illegal, armed, imu_sample_valid, imu_sample_payload);
  input clk;
  input rst;
  input imu_rx;
  output imu_tx;
  input uart_rx;
  output uart_tx;
  output nand_ce_n;
  output nand_cle;
  output nand_ale;
  output nand_we_n;
  output nand_re_n;
  output nand_wp_n;
  output [7:0] nand_io_o;
  output nand_io_oe;
  input [7:0] nand_io_i;
  input nand_rb_n;
  output status_led;
  input steps_valid;
  output steps_ready;
  input [47:0] steps_payload;
  input [23:0] steps_period;
  input [2:0] enc_glitch;
  input [2:0] enc_illegal;
  output armed;
  output imu_sample_valid;
  output [71:0] imu_sample_payload;
  reg r_imu = 1'b1, r_uart = 1'b1, r_armed = 1'b0, r_valid = 1'b0, r_led = 1'b0;
  reg [15:0] lfsr = 16'hACE1;
  reg [71:0] r_payload = 72'd0;
  reg [7:0] r_io = 8'd0;
  reg r_oe = 1'b0;
  assign imu_tx = r_imu;
  assign uart_tx = r_uart;
  assign steps_ready = lfsr[0];
  assign armed = r_armed;
  assign imu_sample_valid = r_valid;
  assign imu_sample_payload = r_payload;
  assign status_led = r_led;
  assign nand_ce_n = 1'b1;
  assign nand_cle = 1'b0;
  assign nand_ale = 1'b0;
  assign nand_we_n = nand_rb_n;
  assign nand_re_n = 1'b1;
  assign nand_wp_n = 1'b0;
  assign nand_io_o = r_io;
  assign nand_io_oe = r_oe;
  always @(posedge clk) begin
    r_imu <= imu_rx;
    r_uart <= uart_rx;
    lfsr <= {lfsr[0] ^ lfsr[2] ^ lfsr[3] ^ lfsr[5], lfsr[15:1]};
    r_valid <= steps_valid & steps_ready;
    if (steps_valid & steps_ready) r_payload <= {steps_period, steps_payload};
    if (|enc_glitch) r_armed <= ~r_armed;
    r_led <= |enc_illegal;
    r_io <= nand_io_i;
    r_oe <= nand_io_i[7];
    if (rst) r_armed <= 1'b0;
  end
endmodule
"""
LOOP_HZ = 10_000_000


@pytest.fixture(scope="module")
def loop_lib():
    hdl.require("verilator")
    return build_harness(LOOP, "odoscope_harness_loop", name="loop-test")


def refuses(make, message: str) -> None:
    """``make()`` raises HarnessError with exactly ``message``."""
    with pytest.raises(HarnessError, match=f"^{re.escape(message)}$"):
        make()


def test_the_ports_come_from_the_module_header():
    ports = {q.name: q for q in parse_ports(LOOP, "odoscope_harness_loop")}
    assert ports["steps_payload"].width == 48 and ports["steps_payload"].direction == "input"
    assert ports["imu_sample_payload"].width == 72
    assert ports["armed"].direction == "output" and ports["armed"].width == 1
    refuses(lambda: parse_ports(LOOP, "nothing"), "no module nothing in the Verilog text")
    broken = LOOP.replace("  input rst;\n", "")
    refuses(lambda: parse_ports(broken, "odoscope_harness_loop"),
            "port rst of odoscope_harness_loop has no input/output declaration")
    lacking = LOOP.replace("nand_rb_n,\n  status_led", "\n  status_led").replace(
        "  input nand_rb_n;\n", "")
    refuses(lambda: build_harness(lacking, "odoscope_harness_loop", name="never"),
            "odoscope_harness_loop lacks the harness's ports nand_rb_n")


def expected_frames(data: bytes, start: float, bit: float) -> list[tuple[int, float]]:
    """(byte, time of the middle of its stop bit at the sink) for bytes sent back to back
    from ``start`` (cycles) with ``bit`` cycles per bit through the loop top: the source
    level for edge c + 1 is the line at c + 0.5, the loop's register shows it after edge
    c + 1, so a frame starting at s is seen from cycle ceil(s - 0.5) + 1."""
    out = []
    for k, byte in enumerate(data):
        s = start + 10 * k * bit
        seen = math.ceil(s - 0.5) + 1
        out.append((byte, seen + 9.5 * bit))
    return out


@pytest.mark.parametrize("clocks_per_bit", [4.0, 7.3, 16.0, 86.80555])
def test_uart_sources_and_sinks_are_exact(loop_lib, clocks_per_bit):
    baud = LOOP_HZ / clocks_per_bit
    rng = np.random.default_rng(int(clocks_per_bit * 100))
    with RtlHarness(loop_lib, LOOP_HZ) as h:
        h.reset(2)
        h.set_rx_baud("link", baud)
        h.set_rx_baud("imu", baud, events=False)
        sends = []
        t = 20.0
        for _ in range(4):
            data = bytes(rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8))
            start = t + float(rng.integers(0, 40))
            sends.append((data, start))
            h.send("link", data, start / LOOP_HZ, baud)
            h.send("imu", data, start / LOOP_HZ, baud)
            t = start + 10 * len(data) * clocks_per_bit + float(rng.integers(0, 3))
        want = []
        free = 0.0
        for data, start in sends:
            s = max(start, free)
            want += expected_frames(data, s, clocks_per_bit)
            free = s + 10 * len(data) * clocks_per_bit
        got, events = [], 0
        assert not h.line_idle("link")
        end = int(free) + 40
        while h.cycle < end:
            e = h.run(end)
            assert not e.flags & EventFlag.UART_IMU  # not watched for events
            if e.flags & EventFlag.UART_LINK:
                events += 1
                got += h.take_bytes("link")
        assert h.line_idle("link") and h.line_idle("imu")
        assert [(b.value, round(b.t_s * LOOP_HZ, 6)) for b in got] == \
            [(v, round(t, 6)) for v, t in want]
        assert not any(b.framing_error for b in got)
        assert events == len(want)
        assert [b.value for b in h.take_bytes("imu")] == [v for v, _ in want]
        assert h.rx_counters("link") == {"framing_errors": 0, "glitches": 0}


def test_a_break_is_a_zero_byte_with_a_framing_error_and_a_glitch_no_byte(loop_lib):
    with RtlHarness(loop_lib, LOOP_HZ) as h:
        h.set_rx_baud("link", LOOP_HZ / 10)
        h.run(10)
        h.set("uart_rx", 0)  # a break: 20 bit times low
        h.run(210)
        h.set("uart_rx", 1)
        h.run(300)
        (b,) = h.take_bytes("link")
        assert (b.value, b.framing_error, b.t_s * LOOP_HZ) == (0, True, 11 + 95)
        h.set("uart_rx", 0)  # low for 3 cycles: high again in the start bit's middle
        h.run(303)
        h.set("uart_rx", 1)
        h.run(500)
        assert h.take_bytes("link") == []
        assert h.rx_counters("link") == {"framing_errors": 1, "glitches": 1}
        h.send("link", b"\x55", h.t_s, LOOP_HZ / 10)  # and a good byte after both
        h.run(700)
        (b,) = h.take_bytes("link")
        assert (b.value, b.framing_error) == (0x55, False)


def test_steps_are_presented_until_taken_and_logged_as_beats(loop_lib):
    rng = np.random.default_rng(5)
    first = rng.integers(-32768, 32768, (40, N)).astype(np.int16)
    second = rng.integers(-5, 6, (25, N)).astype(np.int16)
    with RtlHarness(loop_lib, LOOP_HZ) as h:
        assert h.features == {"steps", "armed", "imu_samples"} and h.n_odometers == N
        h.load_steps(first, 1000, 50)
        h.load_steps(second, 77, 400)
        assert h.steps_left() == 65
        h.run(49)
        assert h.get("steps_valid") == 0
        h.run(2000)
        assert h.steps_left() == 0 and h.steps_taken() == 65
        cycles, words = h.imu_beats()
        values = RtlHarness.beat_values(words)
        want = []
        for block, period in ((first, 1000), (second, 77)):
            for row in block:
                payload = sum((int(v) & 0xFFFF) << (16 * i) for i, v in enumerate(row))
                want.append(payload | period << 48)
        assert values == want
        assert cycles.min() > 50 and np.all(np.diff(cycles) > 0)
        assert cycles[40] > 400  # the second block waits for its first cycle
        assert h.imu_beats()[0].size == 0  # read out once
    # the handshakes are those of the acceptor's ready: replay its LFSR
    lfsr, taken, j = 0xACE1, [], 0
    for c in range(2000):
        ready = lfsr & 1
        valid = j < 65 and c >= (50 if j < 40 else 400)
        if valid and ready:
            taken.append(c + 1)  # the register shows it after edge c + 1
            j += 1
        bit = (lfsr ^ (lfsr >> 2) ^ (lfsr >> 3) ^ (lfsr >> 5)) & 1
        lfsr = (lfsr >> 1) | (bit << 15)
    assert cycles.tolist() == taken


def test_strobes_last_one_cycle_and_nand_changes_return(loop_lib):
    with RtlHarness(loop_lib, LOOP_HZ) as h:
        h.strobe("glitch", 1, 30)
        h.strobe("illegal", 2, 30)
        h.strobe("glitch", 0, 45)
        e = h.run(100)
        assert (e.flags, e.cycle) == (EventFlag.ARMED, 31)
        assert h.get("status_led") == 1
        e = h.run(100)
        assert (e.flags, e.cycle) == (EventFlag.ARMED, 46)  # toggled back
        assert h.get("armed") == 0 and h.get("status_led") == 0
        assert h.run(100) == (EventFlag.DEADLINE, 100)
        refuses(lambda: h.strobe("glitch", 0, 99), "strobe at cycle 99: cycle 100 is past it")
        refuses(lambda: h.strobe("spike", 0, 200), "unknown strobe 'spike': glitch or illegal")
        refuses(lambda: h.strobe("glitch", 3, 200), "odometer must be in 0..2, not 3")
        # NAND: io_i comes back on io_o with io_oe = bit 7, rb_n on we_n
        h.set_nand_inputs(0x85, 1)
        e = h.run(200)
        assert (e.flags, e.cycle) == (EventFlag.NAND, 101)
        assert h.nand_outputs() == (1, 0, 0, 1, 1, 0, 0x85)
        h.set_nand_inputs(0x86, 1)  # io_o alone changes while io_oe is high
        e = h.run(200)
        assert (e.flags, e.cycle) == (EventFlag.NAND, 102)
        assert h.nand_outputs() == (1, 0, 0, 1, 1, 0, 0x86)
        h.set_nand_inputs(0x05, 0)  # we_n follows rb_n, io_oe falls at the next edge
        e = h.run(200)
        assert (e.flags, e.cycle) == (EventFlag.NAND, 103)
        assert h.nand_outputs() == (1, 0, 0, 0, 1, 0, None)
        h.set_nand_inputs(0x06, 0)  # io_o changes while io_oe is low: no event
        assert h.run(200) == (EventFlag.DEADLINE, 200)


def test_refusals(loop_lib):
    with RtlHarness(loop_lib, LOOP_HZ) as h:
        refuses(lambda: h.send("gps", b"x", 0, 9600), "unknown UART line 'gps': one of imu, link")
        refuses(lambda: h.set_rx_baud("imu", 0), "baud must be a positive number, not 0")
        refuses(lambda: h.load_steps(np.zeros((4, 2), np.int16), 10, 0),
                "counts must be k x 3, not 4x2")
        refuses(lambda: h.load_steps(np.full((1, 3), 40000), 10, 0), "counts must fit in int16")
        refuses(lambda: h.load_steps(np.zeros((1, 3), np.int16), -1, 0),
                "period must be in 0..16777215, not -1")
        refuses(lambda: h.set_odometers(0, 0), "set_odometers needs a top with odometers ports")
        refuses(lambda: h.get("odo_a"), "the top has no port 'odo_a'")
        refuses(lambda: h.set("armed", 1), "armed is not an input the harness lets you set")
        refuses(lambda: h.set("nand_io_i", 256), "nand_io_i is 8 bits wide: 256 does not fit")
        assert h.steps_left() == 0  # nothing refused was loaded
    refuses(lambda: RtlHarness(loop_lib, 0), "clock_hz must be positive, not 0")


# --------------------------------------------------------------------------- the logger


class TracedNand(NandAtPins):
    """NandAtPins that keeps the chip's outputs (io_i, rb_n) at each cycle they change."""

    def __init__(self, harness: RtlHarness, chip: NandChip) -> None:
        self.inputs: list[tuple[int, int, int]] = []
        super().__init__(harness, chip)

    def update(self) -> None:
        super().update()
        now = (self.harness.get("nand_io_i"), self.harness.get("nand_rb_n"))
        if not self.inputs or self.inputs[-1][1:] != now:
            self.inputs.append((self.harness.cycle, *now))


class Logger:
    """odoscope_top in the harness with the NAND model at its pins, the host's command
    line (frames of host.protocol) and optionally an MTi-30 on the IMU line."""

    def __init__(self, lib, mti: Mti30 | None = None) -> None:
        self.h = RtlHarness(lib, CLOCK_HZ)
        self.chip = NandChip(GEOMETRY, array=FAST, seed=1, bad_blocks=BAD_BLOCKS)
        self.h.reset(4)
        self.nand = TracedNand(self.h, self.chip)
        self.outputs: list[tuple[int, tuple]] = []  # NAND outputs at each change
        self.h.set_rx_baud("link", LINK_BAUD)
        self.splitter = p.FrameSplitter(p.MAX_REPLY_FRAME)
        self.frames: list[bytes] = []
        self.wire: list[tuple[int, float]] = []  # every link byte: value, time
        self.mti = mti
        self.tag = 0
        if mti is not None:
            mti.power_on(self.h.t_s)
            self._play()

    def close(self) -> None:
        self.h.close()

    def _play(self) -> None:
        for e in self.mti.pop_emissions():
            if e.wire:
                self.h.send("imu", e.wire, e.t_start, e.baud)
        self.h.set_rx_baud("imu", self.mti.line_baud)

    def _deadline(self) -> int | None:
        if self.mti is None:
            return None
        nxt = self.mti.next_event()
        return None if nxt is None else math.ceil(nxt * CLOCK_HZ)

    def _on_event(self, e) -> bool:
        if e.flags & EventFlag.NAND:
            self.outputs.append((e.cycle, self.h.nand_outputs()))
        if e.flags & EventFlag.UART_LINK:
            got = self.h.take_bytes("link")
            self.wire += [(b.value, b.t_s) for b in got]
            self.frames += self.splitter.feed(bytes(b.value for b in got if not b.framing_error))
        if self.mti is not None:
            if e.flags & EventFlag.UART_IMU:
                for b in self.h.take_bytes("imu"):
                    if not b.framing_error:
                        self.mti.feed(bytes([b.value]), b.t_s)
            nxt = self.mti.next_event()
            if nxt is not None and nxt <= self.h.t_s:
                self.mti.advance(self.h.t_s)
            self._play()
        return bool(self.frames)

    def run_to(self, cycle: int) -> None:
        while self.h.cycle < cycle:
            run_with_nand(self.h, self.nand, cycle, lambda e: self._on_event(e) and False,
                          self._deadline)

    def request(self, command: p.Command, args: bytes = b"", limit_s: float = 0.05
                ) -> p.Reply:
        self.tag = self.tag % 255 + 1
        self.h.send("link", p.encode_request(command, self.tag, args), self.h.t_s, LINK_BAUD)
        end = self.h.cycle + int(limit_s * CLOCK_HZ)
        while not self.frames and self.h.cycle < end:
            run_with_nand(self.h, self.nand, end, self._on_event, self._deadline)
        assert self.frames, f"no reply to {command.name} within {limit_s} s"
        reply = p.parse_reply(p.decode_frame(self.frames.pop(0)))
        assert (reply.command, reply.tag) == (command, self.tag)
        return reply

    def status(self) -> dict[str, int]:
        return p.unpack(p.STATUS, self.request(p.Command.STATUS).data)


def reference_logger() -> DeviceModel:
    return DeviceModel(N, flash=FlashImage(GEOMETRY, set(BAD_BLOCKS)), clock_hz=CLOCK_HZ,
                       firmware_id=FIRMWARE_ID, link_baud=LINK_BAUD, imu_baud=IMU_BAUD,
                       timing_mode=TIMING_MODE, manufacturer_id=READ_ID_00[0],
                       device_id=READ_ID_00[1])


def wait_idle(log: Logger, limit_s: float = 0.1) -> dict[str, int]:
    end = log.h.cycle + int(limit_s * CLOCK_HZ)
    while log.h.cycle < end:
        st = log.status()
        if st["state"] == p.State.IDLE:
            return st
        log.run_to(log.h.cycle + int(1e-3 * CLOCK_HZ))
    raise AssertionError(f"not IDLE after {limit_s} s: {st}")


def test_the_logger_starts_idle_and_identifies_as_the_reference(top_lib):
    log = Logger(top_lib)
    try:
        st = wait_idle(log)
        assert st["bad_blocks"] == len(BAD_BLOCKS)
        assert log.chip.stats.resets == 1 and log.chip.stats.parameter_page_reads == 1
        got = log.request(p.Command.IDENTIFY)
        model = reference_logger()
        (frame,) = p.FrameSplitter(p.MAX_REPLY_FRAME).feed(
            model.feed(p.encode_request(p.Command.IDENTIFY, log.tag)))
        want = p.parse_reply(p.decode_frame(frame))
        assert got == want
        # the chip was stepped at events only, not every clock (at 921.6 kHz the start-up
        # changes a NAND pin about every second clock)
        assert log.nand.steps < 0.6 * log.h.cycle
    finally:
        log.close()


def test_a_factory_fresh_mti30_gets_configured(top_lib):
    mti = Mti30()
    log = Logger(top_lib, mti)
    try:
        wait_idle(log)
        end = log.h.cycle + int(1.5 * CLOCK_HZ)
        while True:
            st = log.status()
            if st["flags"] & p.StatusFlag.IMU_CONFIGURED:
                break
            assert log.h.cycle < end, f"not configured: flags {p.StatusFlag(st['flags'])!r}"
            log.run_to(log.h.cycle + int(5e-3 * CLOCK_HZ))
        assert (mti.state, mti.baud) == ("measurement", IMU_BAUD)
        log.run_to(log.h.cycle + int(20e-3 * CLOCK_HZ))
        assert log.status()["imu_messages"] > 0
    finally:
        log.close()


def session(lib, per_clock_from: int | None) -> tuple:
    """WRITE_CONFIG, ARM, STOP at fixed times after a fixed start-up, no motion; from
    cycle ``per_clock_from`` the chip is stepped at every clock. Returns the chip, the
    link's bytes with their times, the replies, the NAND outputs at each change and the
    chip's outputs (io_i, rb_n) at each change, with their cycles."""
    log = Logger(lib)
    try:
        t0 = int(0.02 * CLOCK_HZ)
        log.run_to(t0)  # the start-up (its own test checks it ends IDLE)
        schedule = [(0.0, p.Command.WRITE_CONFIG, p.pack_write_config(
                        [(REG["SAMPLING_DISTANCE"].address, 24),
                         (REG["ENABLE_MASK"].address, 0b011)])),
                    (1.5e-3, p.Command.ARM, b""), (12e-3, p.Command.STOP, b"")]
        for k, (dt, command, args) in enumerate(schedule):
            log.h.send("link", p.encode_request(command, k + 1, args), t0 / CLOCK_HZ + dt,
                       LINK_BAUD)
        end = t0 + int(26e-3 * CLOCK_HZ)  # after the session-end page (programs >= 2 below)
        if per_clock_from is not None:
            log.run_to(per_clock_from)
            while log.h.cycle < end:
                log._on_event(log.h.run(log.h.cycle + 1))
                log.nand.update()
        else:
            log.run_to(end)
        replies = [p.parse_reply(p.decode_frame(f)) for f in log.frames]
        return log.chip, log.wire, replies, log.outputs, log.nand.inputs
    finally:
        log.close()


def test_stepping_at_events_equals_stepping_every_clock(top_lib):
    t0 = int(0.02 * CLOCK_HZ)
    chip_a, wire_a, replies_a, out_a, in_a = session(top_lib, None)
    chip_b, wire_b, replies_b, out_b, in_b = session(top_lib, t0)
    assert [(r.command, r.status) for r in replies_a] == [
        (p.Command.WRITE_CONFIG, p.Status.OK), (p.Command.ARM, p.Status.OK),
        (p.Command.STOP, p.Status.OK)]
    assert wire_a == wire_b and replies_a == replies_b
    assert out_a == out_b and len(out_a) > 10_000
    assert in_a == in_b
    assert chip_a.raw() == chip_b.raw()
    assert chip_a.stats == chip_b.stats and chip_a.stats.programs >= 2
    values = {**p.config_defaults(REGS), "SAMPLING_DISTANCE": 24, "ENABLE_MASK": 0b011}
    header = p.header_from_registers(REGS, values, clock_hz=CLOCK_HZ, firmware_id=FIRMWARE_ID,
                                     session_id=0)
    page = np.frombuffer(chip_a.read_page(0), np.uint8)
    assert np.array_equal(page[:len(build_header_page(header))], build_header_page(header))
