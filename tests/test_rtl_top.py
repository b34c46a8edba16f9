"""Top: parameter checks, the pins and their Verilog names, autostart and the status LED
(amaranth.sim, with the NAND model of sim/nand.py stepped at the pins). The whole top
runs on Icarus and Verilator in tests/test_cocotb_top.py; its Verilog export and lint
are in tests/test_rtl_export.py."""

import re

import numpy as np
import pytest
from amaranth.lib import wiring
from amaranth.sim import Simulator

from odoscope.host import protocol as p
from odoscope.host.format import PAGE_SIZE, NandGeometry
from odoscope.host.image import build_header_page
from odoscope.host.onfi import ArrayTiming
from odoscope.rtl.top import Top, top_verilog
from odoscope.sim.nand import NandChip

#: The pins of docs/top.md: name -> (direction, width; None: one per odometer).
PINS = {
    "odo_a": ("input", None), "odo_b": ("input", None),
    "imu_rx": ("input", 1), "imu_tx": ("output", 1),
    "uart_rx": ("input", 1), "uart_tx": ("output", 1),
    "nand_ce_n": ("output", 1), "nand_cle": ("output", 1), "nand_ale": ("output", 1),
    "nand_we_n": ("output", 1), "nand_re_n": ("output", 1), "nand_wp_n": ("output", 1),
    "nand_io_o": ("output", 8), "nand_io_oe": ("output", 1), "nand_io_i": ("input", 8),
    "nand_rb_n": ("input", 1), "status_led": ("output", 1),
}



def test_parameters_are_checked(refused):
    refused(lambda: Top(0), "n_odometers must be an integer in 1..16, not 0")
    refused(lambda: Top(3, clock_hz=499_999),
            "clock_hz must be an integer in 500000..250000000, not 499999")
    refused(lambda: Top(3, timing_mode=6), "timing_mode must be an integer in 0..5, not 6")
    refused(lambda: Top(3, link_baud=0), "link_baud must be an integer in 1200..50000000, not 0")
    refused(lambda: Top(3, clock_hz=2_000_000, link_baud=921600),
            "921600 baud at 2000000 Hz needs a divisor of at least 4, not 2")
    refused(lambda: Top(3, clock_hz=10_000_000, link_baud=1_500_000),
            "1500000 baud at 10000000 Hz: divisor 7 is 4.76 % off (more than 2 %)")
    refused(lambda: Top(3, imu_baud=9600),
            "imu_baud must be one of 115200, 230400, 460800, 921600, not 9600")
    refused(lambda: Top(3, clock_hz=921_600, link_baud=230_400),
            "IMU baud 460800 has no UART divisor at 921600 Hz (at least 4, within 2 %); "
            "reachable: 115200, 230400")
    refused(lambda: Top(3, clock_hz=500_000, link_baud=125_000, imu_baud=115_200),
            "the factory IMU baud 115200 has no UART divisor at 500000 Hz (at least 4, "
            "within 2 %)")
    refused(lambda: Top(3, imu={"bauds": (115200,)}),
            "imu options must not set bauds: it is a parameter of the top")
    refused(lambda: Top(3, link={"imu_bauds": (115200,)}),
            "link options must not set imu_bauds: it is a parameter of the top")
    refused(lambda: Top(3, firmware_id=2**32),
            "firmware_id must be an integer in 0..4294967295, not 4294967296")
    refused(lambda: Top(3, autostart=1), "autostart must be True or False, not 1")
    refused(lambda: Top(3, led_slot_cycles=0),
            "led_slot_cycles must be an integer in 1..4294967295, not 0")
    refused(lambda: Top(3, recorder={"clock_hz": 1}),
            "recorder options must not set clock_hz: it is a parameter of the top")
    refused(lambda: Top(3, imu={"baud": 115200}),
            "imu options must not set baud: it is a parameter of the top")
    refused(lambda: Top(3, link={"max_blocks": 8}),
            "link options must not set max_blocks: it is a parameter of the top")
    refused(lambda: Top(3, recorder="fast"), "recorder options must be a dict, not 'fast'")
    refused(lambda: Top(3, recorder={"max_blocks": 0}),
            "max_blocks must be an integer in 1..1048576, not 0")


def test_the_parts_share_one_configuration(unused):
    top = Top(4, clock_hz=40_000_000, timing_mode=4, link_baud=2_500_000,
              firmware_id=0x1234, recorder={"max_blocks": 128, "filter_width": 6})
    assert top.recorder.clock_hz == 40_000_000 and top.recorder.max_timing_mode == 4
    assert top.imu.clock_hz == 40_000_000
    assert top.link.clock_hz == 40_000_000 and top.link.firmware_id == 0x1234
    assert top.link.link_baud == 2_500_000 and top.link_divisor == 16
    assert top.link.n_odometers == 4
    assert top.led_slot_cycles == 40_000_000 // 16
    # the link was built for the recorder's widths: its ports connect to it
    link_sig = top.link.signature.members
    assert link_sig["recorder_status"].signature.flip() == \
        top.recorder.signature.members["status"].signature
    assert link_sig["recorder"].signature == \
        top.recorder.signature.members["control"].signature.flip()


@pytest.mark.parametrize("n", [1, 8])
def test_the_pins_have_their_board_names(n, unused):
    top = Top(n)
    members = top.signature.members
    assert set(members) == set(PINS)
    for name, (direction, width) in PINS.items():
        assert members[name].flow == (wiring.In if direction == "input" else wiring.Out), name
        assert members[name].shape == (n if width is None else width), name
    text, _ = top_verilog(n)
    header = re.search(r"^module odoscope_top\((.*?)\);", text, re.M | re.S)
    assert header is not None
    assert set(header.group(1).replace(" ", "").split(",")) == set(PINS) | {"clk", "rst"}
    for name, (direction, width) in PINS.items():
        w = n if width is None else width
        decl = f"{direction} [{w - 1}:0] {name};" if w > 1 else f"{direction} {name};"
        assert re.search(rf"^\s*{re.escape(decl)}", text, re.M), decl


def test_imu_baud_is_the_imu_baud_registers_reset(unused):
    for baud in p.IMU_BAUDS:
        top = Top(3, imu_baud=baud)
        assert top.link.by_name["IMU_BAUD"].reset == baud
        assert top.imu.baud == baud


# --------------------------------------------------------------------------- simulation

CLOCK_HZ = 3_686_400
PERIOD_NS = 1e9 / CLOCK_HZ
GEOMETRY = NandGeometry(2048, 64, 2, 8)
LED_SLOT = 4
#: The LED patterns of docs/top.md, slot 0 first (1: on).
LED_BUSY = "1" * 8 + "0" * 8
LED_IDLE = "1" + "0" * 15
LED_LOGGING = "1" * 14 + "00"


def small_top(autostart: bool) -> Top:
    return Top(3, clock_hz=CLOCK_HZ, link_baud=115200, firmware_id=0xF00D, autostart=autostart,
               led_slot_cycles=LED_SLOT,
               recorder={"max_blocks": 8, "max_pages_per_block": 2,
                         "controller": {"reset_timeout_us": 200, "read_timeout_us": 100,
                                        "program_timeout_us": 100, "erase_timeout_us": 100}})


def simulate(top: Top, chip: NandChip, script, max_cycles: int):
    """Run ``script(ctx, cycle)`` (an async function of the cycle count) with the chip
    stepped at the top's NAND pins at every clock and wherever its outputs change
    between two clocks."""
    sim = Simulator(top)
    sim.add_clock(PERIOD_NS * 1e-9)
    pins = [top.nand_ce_n, top.nand_cle, top.nand_ale, top.nand_we_n, top.nand_re_n,
            top.nand_wp_n]
    result = {}

    async def bench(ctx):
        ctx.set(top.uart_rx, 1)
        ctx.set(top.imu_rx, 1)
        for cycle in range(max_cycles):
            await ctx.tick()
            t = cycle * PERIOD_NS
            levels = [ctx.get(s) for s in pins]
            io = ctx.get(top.nand_io_o) if ctx.get(top.nand_io_oe) else None
            out, rb_n = chip.step(t, *levels, io)
            nxt = chip.next_event_ns(t)
            while nxt is not None and nxt < t + PERIOD_NS / 2:
                t = nxt
                out, rb_n = chip.step(t, *levels, io)
                nxt = chip.next_event_ns(t)
            ctx.set(top.nand_io_i, 0xA5 if out is None else out)
            ctx.set(top.nand_rb_n, rb_n)
            done = await script(ctx, cycle)
            if done:
                result["cycles"] = cycle
                return
        raise AssertionError(f"not done after {max_cycles} cycles")

    sim.add_testbench(bench)
    sim.run()
    return result["cycles"]


class Led:
    """The LED, one character per cycle."""

    def __init__(self) -> None:
        self.trace: list[str] = []

    def sample(self, ctx, top: Top) -> None:
        self.trace.append(str(ctx.get(top.status_led)))

    def slots(self, first: int, count: int) -> str:
        """One character per slot for ``count`` slots from cycle ``first``."""
        return "".join(self.trace[first + k * LED_SLOT + LED_SLOT // 2] for k in range(count))


def is_pattern(seen: str, pattern: str) -> bool:
    return len(seen) >= 16 and all(seen[k:k + 16] in pattern * 3 for k in range(len(seen) - 15))


@pytest.mark.parametrize("autostart", [True, False])
def test_autostart_arms_after_the_scan_with_the_reset_configuration(autostart):
    top = small_top(autostart)
    chip = NandChip(GEOMETRY, array=ArrayTiming().scaled(0.02), seed=3)
    st = top.recorder.status
    led = Led()
    marks: dict[str, int] = {}

    async def script(ctx, cycle):
        led.sample(ctx, top)
        if "ready" not in marks:
            if ctx.get(st.core.armed):
                raise AssertionError(f"armed in cycle {cycle}, before the scan ended")
            if ctx.get(st.storage.ready):
                marks["ready"] = cycle
            return False
        if ctx.get(st.core.armed) and "armed" not in marks:
            marks["armed"] = cycle
        if not autostart:
            return cycle >= marks["ready"] + 40 * LED_SLOT
        return "armed" in marks and ctx.get(st.storage.header_written) and \
            cycle >= marks["armed"] + 40 * LED_SLOT

    simulate(top, chip, script, 60_000)
    scan_slots = (marks["ready"] - 16) // LED_SLOT - 1
    assert scan_slots >= 32, marks  # the scan lasts two LED periods at least
    assert is_pattern(led.slots(16, 32), LED_BUSY), led.slots(16, 32)
    if not autostart:
        assert "armed" not in marks
        assert is_pattern(led.slots(marks["ready"] + 4 * LED_SLOT, 32), LED_IDLE)
        return
    # armed within a few clocks of the scan's end, with the header of the reset values
    assert marks["armed"] - marks["ready"] <= 4, marks
    assert is_pattern(led.slots(marks["armed"] + 4 * LED_SLOT, 32), LED_LOGGING)
    regs = p.register_map(3)
    header = p.header_from_registers(regs, p.config_defaults(regs), clock_hz=CLOCK_HZ,
                                     firmware_id=0xF00D, session_id=0)
    page = np.frombuffer(chip.read_page(0), np.uint8)
    assert len(page) == PAGE_SIZE
    assert np.array_equal(page, build_header_page(header)), "session header page"


def test_the_imu_bauds_are_those_the_clock_reaches(unused):
    """A slow clock (921.6 kHz, the full-system simulation's) builds with the IMU bauds
    it reaches, 115200 and 230400: the IMU receiver's divisors and the IMU_BAUD
    register's choices; a default build keeps all four and the register map of
    host.protocol's defaults."""
    slow = Top(3, clock_hz=921_600, link_baud=230_400, imu_baud=230_400)
    assert slow.imu_bauds == (115_200, 230_400) and slow.link_divisor == 4
    assert slow.imu.bauds == (115_200, 230_400)
    assert slow.imu.divisors == {115_200: 8, 230_400: 4}
    reg = slow.link.by_name["IMU_BAUD"]
    assert (reg.choices, reg.lo, reg.hi, reg.reset) == ((115_200, 230_400), 115_200,
                                                        230_400, 230_400)
    assert [reg.check(b) for b in p.IMU_BAUDS] == [True, True, False, False]
    default = Top(3)
    assert default.imu_bauds == p.IMU_BAUDS and default.imu.bauds == p.IMU_BAUDS
    assert default.link.regs == p.register_map(3)
    assert default.link.by_name["IMU_BAUD"].choices == p.IMU_BAUDS
    assert set(default.imu.divisors) == set(p.IMU_BAUDS)


@pytest.mark.parametrize("clock_hz, baud", [*((CLOCK_HZ, b) for b in p.IMU_BAUDS),
                                            (921_600, 230_400), (921_600, 115_200)])
def test_the_imu_is_first_addressed_at_the_imu_baud_option(clock_hz, baud):
    """From power-up the configurator's first message (GoToConfig, FA FF 30 00 D1) goes
    out at the build's ``imu_baud``: FA's start bit and bit 0 make a low pulse of two
    bit times on ``imu_tx`` (also at 921.6 kHz, whose IMU bauds are 115200 and
    230400)."""
    top = Top(3, clock_hz=clock_hz, imu_baud=baud, link_baud=115200 if clock_hz ==
              CLOCK_HZ else 230_400)
    divisor = round(clock_hz / baud)
    sim = Simulator(top)
    sim.add_clock(1 / clock_hz)
    seen: dict[str, int] = {}

    async def bench(ctx):
        ctx.set(top.uart_rx, 1)
        ctx.set(top.imu_rx, 1)
        ctx.set(top.nand_rb_n, 1)
        low = None
        for cycle in range(400_000):
            await ctx.tick()
            level = ctx.get(top.imu_tx)
            if low is None and not level:
                low = cycle
            elif low is not None and level:
                seen["low"] = cycle - low
                seen["baud_register"] = ctx.get(top.link.imu_control.baud)
                return
        raise AssertionError("nothing sent to the IMU")

    sim.add_testbench(bench)
    sim.run()
    assert seen["baud_register"] == baud
    assert seen["low"] == 2 * divisor, (seen, divisor)
