"""NandController in amaranth.sim against the pin-level NAND model (sim/nand.py).

Every clock the bench reads the controller's pins and steps :class:`NandChip` twice:
at the clock edge (time ``cycle * 1e9 / clock_hz``) with the pins as they changed
there, and just before the next edge, whose output (IO, R/B#) is what the controller's
input flops capture at that edge. IO the chip does not drive (or whose data is not
valid) reads as a random byte. Any NandTimingError or NandProtocolError of the chip
fails the test.
"""

from __future__ import annotations

import numpy as np
import pytest
from amaranth.hdl import Cat
from amaranth.sim import Simulator

from odoscope.host import onfi
from odoscope.host.format import MT29F4G08ABADA, NandGeometry
from odoscope.host.onfi import ArrayTiming
from odoscope.rtl.nand_bus_engine import bus_timing
from odoscope.rtl.nand_controller import NandController
from odoscope.rtl.nand_interface import NandOp
from odoscope.sim.nand import NandChip

#: Busy times short enough for amaranth.sim (tPROG 4 us, tBERS 14 us, tR 0.5 us).
FAST = ArrayTiming().scaled(0.02)
#: A small chip: 2048 + 64 byte pages, 8 pages per block, 16 blocks (1 row cycle).
SMALL = NandGeometry(2048, 64, 8, 16)
#: Time before a clock edge at which the input flops see IO and R/B# (their setup).
SETUP_NS = 0.5
RAW = MT29F4G08ABADA.raw_page_size


class NotOnfi(NandChip):
    """A chip that answers READ ID 20h with something other than "ONFI"."""

    def _latch_address(self, t, a):
        super()._latch_address(t, a)
        if self._id_bytes == onfi.READ_ID_20:
            self._id_bytes = b"\x00\x00\x00\x00"


class Bench:
    """A NandController on a NandChip; ``run(script)`` runs ``script(bench, ctx)``."""

    def __init__(self, chip: NandChip | None = None, clock_hz: int = 50_000_000,
                 seed: int = 1, wp_forced_low: bool = False, **kwargs) -> None:
        self.chip = chip if chip is not None else NandChip(array=FAST, seed=seed)
        self.clock_hz = clock_hz
        self.dut = NandController(clock_hz, **kwargs)
        self.rng = np.random.default_rng(seed)
        self.wp_forced_low = wp_forced_low
        self.cycle = 0
        self.wp_trace: list[tuple[int, int]] = []  # (cycle, wp_n) at every change
        self.ready_cycle: int | None = None
        self.we_falls: list[int] = []  # cycles of WE# falling edges
        self.re_falls: list[int] = []

    async def _chip(self, ctx) -> None:
        p = self.dut.pins
        period = 1e9 / self.clock_hz
        last = None
        driven = (None, None)
        outputs = Cat(p.ce_n, p.cle, p.ale, p.we_n, p.re_n, p.wp_n, p.io_oe, p.io_o)
        ready = self.dut.info.ready
        while True:
            word = ctx.get(outputs)
            ce_n, cle, ale, we_n, re_n, wp_n, io_oe = ((word >> i) & 1 for i in range(7))
            io_o = word >> 7
            if not self.wp_trace or self.wp_trace[-1][1] != wp_n:
                self.wp_trace.append((self.cycle, wp_n))
            if last is not None:
                if last[3] and not we_n:
                    self.we_falls.append(self.cycle)
                if last[4] and not re_n:
                    self.re_falls.append(self.cycle)
            if self.ready_cycle is None and ctx.get(ready):
                self.ready_cycle = self.cycle
            pins = (ce_n, cle, ale, we_n, re_n, 0 if self.wp_forced_low else wp_n,
                    io_o if io_oe else None)
            t = self.cycle * period
            if pins != last:
                self.chip.step(t, *pins)
            last = pins
            out, rb_n = self.chip.step(t + period - SETUP_NS, *pins)
            if out is None:
                # a floating bus: a new random byte in every read cycle
                out = driven[0] if re_n and driven[0] is not None else int(
                    self.rng.integers(256))
            if (out, rb_n) != driven:
                ctx.set(p.io_i, out)
                ctx.set(p.rb_n, rb_n)
                driven = (out, rb_n)
            await ctx.tick()
            self.cycle += 1
            if self.cycle > self.limit:
                raise AssertionError(f"no end after {self.limit} clocks")

    def run(self, script, limit: int = 2_000_000) -> None:
        self.limit = limit
        async def main(ctx):
            await script(self, ctx)

        sim = Simulator(self.dut)
        sim.add_clock(1 / self.clock_hz)
        sim.add_testbench(self._chip, background=True)
        sim.add_testbench(main)
        sim.run()

    # ------------------------------------------------------------------ helpers

    async def start(self, ctx) -> None:
        """Until ``info.ready`` or ``info.failed``."""
        info = self.dut.info
        while not (ctx.get(info.ready) or ctx.get(info.failed)):
            await ctx.tick()

    async def command(self, ctx, op: NandOp, row: int = 0, column: int = 0,
                      length: int = 0, data: bytes = b"", rdata_ready=None):
        """One command; returns (result dict, bytes read)."""
        c = self.dut.command
        assert ctx.get(self.dut.info.ready), f"start-up did not end ready: {self.info(ctx)}"
        ctx.set(c.cmd.payload, {"op": op, "row": row, "column": column, "length": length})
        ctx.set(c.cmd.valid, 1)
        await ctx.tick().until(c.cmd.ready)
        ctx.set(c.cmd.valid, 0)
        sent, got, k = 0, bytearray(), 0
        ctx.set(c.result.ready, 1)
        ctx.set(c.rdata.ready, 1)
        last = (None, None)
        while True:
            w = (data[sent] if sent < len(data) else None,
                 1 if rdata_ready is None else int(rdata_ready(k)))
            if w != last:
                ctx.set(c.wdata.valid, w[0] is not None)
                ctx.set(c.wdata.payload, w[0] or 0)
                ctx.set(c.rdata.ready, w[1])
                last = w
            _, _, wv, wr, rv, rr, rp, sv, sp = await ctx.tick().sample(
                c.wdata.valid, c.wdata.ready, c.rdata.valid, c.rdata.ready, c.rdata.payload,
                c.result.valid, c.result.payload)
            k += 1
            sent += wv and wr
            if rv and rr:
                got.append(rp)
            if sv:
                ctx.set(c.result.ready, 0)
                ctx.set(c.wdata.valid, 0)
                return {"ok": sp.ok, "status": sp.status, "timeout": sp.timeout}, bytes(got)

    def info(self, ctx) -> dict:
        i = self.dut.info
        return {name: ctx.get(getattr(i, name)) for name in (
            "ready", "failed", "timeout", "onfi", "param_copy", "page_size", "spare_size",
            "pages_per_block", "blocks", "row_cycles", "column_cycles", "timing_modes",
            "timing_mode", "manufacturer_id", "device_id")}


def started(bench: Bench) -> dict:
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        out.update(b.info(ctx))

    bench.run(script)
    return out


CLOCKS = [50_000_000, 33_000_000, 2_000_000]


@pytest.mark.parametrize("max_mode", [0, 5])
@pytest.mark.parametrize("clock_hz", CLOCKS)
def test_start_up_reads_the_geometry(clock_hz, max_mode):
    bench = Bench(clock_hz=clock_hz, max_timing_mode=max_mode)
    info = started(bench)
    g = MT29F4G08ABADA
    assert info == {
        "ready": 1, "failed": 0, "timeout": 0, "onfi": 1, "param_copy": 0,
        "page_size": g.page_size, "spare_size": g.spare_size,
        "pages_per_block": g.pages_per_block, "blocks": g.blocks, "row_cycles": 3,
        "column_cycles": 2, "timing_modes": 0b111111, "timing_mode": max_mode,
        "manufacturer_id": 0x2C, "device_id": 0xDC}
    assert bench.chip.timing_mode == max_mode
    assert bench.chip.stats.resets == 1 and bench.chip.stats.parameter_page_reads == 1


def test_fastest_mode_both_support_is_chosen():
    chip = NandChip(array=FAST, timing_modes=0b000111)
    info = started(Bench(chip, max_timing_mode=4))
    assert info["timing_mode"] == 2 and chip.timing_mode == 2
    chip = NandChip(array=FAST, timing_modes=0b000001)
    info = started(Bench(chip, max_timing_mode=5))
    assert info["timing_mode"] == 0 and chip.timing_mode == 0 and info["ready"]


def test_corrupt_first_parameter_copy_falls_back_to_copy_1():
    chip = NandChip(array=FAST, corrupt_first_param_copy=True)
    info = started(Bench(chip))
    assert info["ready"] and info["param_copy"] == 1 and info["blocks"] == 4096


@pytest.mark.parametrize("bad", [[0], [0, 1], [0, 1, 2]])
def test_every_bad_copy_is_skipped_and_none_valid_fails(bad):
    chip = NandChip(array=FAST)
    raw = bytearray(chip.parameter_bytes)
    for copy in bad:
        raw[copy * 256 + 80] ^= 0x01  # page size: the CRC no longer matches
    chip.parameter_bytes = bytes(raw)
    info = started(Bench(chip))
    if len(bad) == 3:
        assert info["failed"] and not info["ready"] and not info["timeout"]
    else:
        assert info["ready"] and info["param_copy"] == len(bad)


def test_bad_signature_in_a_copy_is_refused():
    chip = NandChip(array=FAST)
    raw = bytearray(chip.parameter_bytes)
    raw[3] = ord("X")  # copy 0 says "ONFX": its CRC is recomputed to match
    raw[254:256] = onfi.crc16_onfi(bytes(raw[:254])).to_bytes(2, "little")
    chip.parameter_bytes = bytes(raw)
    assert started(Bench(chip))["param_copy"] == 1


def test_not_onfi_fails():
    info = started(Bench(NotOnfi(array=FAST)))
    assert info["failed"] and not info["onfi"] and not info["ready"]
    assert info["manufacturer_id"] == 0x2C


def test_geometry_beyond_the_limits_fails():
    info = started(Bench(max_blocks=1024))
    assert info["failed"] and not info["ready"] and info["onfi"]


def test_write_protect_is_low_until_ready():
    bench = Bench()
    started(bench)
    assert bench.wp_trace[0] == (0, 0)
    assert [w for _, w in bench.wp_trace] == [0, 1]
    assert bench.wp_trace[1][0] < bench.ready_cycle


def random_page(rng, n=RAW) -> bytes:
    return bytes(rng.integers(0, 256, n, dtype=np.uint8))


@pytest.mark.parametrize("max_mode", [0, 5])
@pytest.mark.parametrize("clock_hz", CLOCKS)
def test_erase_program_read_round_trip_of_a_full_page(clock_hz, max_mode):
    bench = Bench(clock_hz=clock_hz, max_timing_mode=max_mode)
    page = random_page(bench.rng)
    row = 5 * 64 + 3
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        out["erase"] = await b.command(ctx, NandOp.ERASE, row=row)
        out["program"] = await b.command(ctx, NandOp.PROGRAM, row=row, length=RAW, data=page)
        out["read"] = await b.command(ctx, NandOp.READ, row=row, length=RAW)
        out["status"] = await b.command(ctx, NandOp.STATUS)

    bench.run(script)
    ok = {"ok": 1, "status": 0xE0, "timeout": 0}
    assert out["erase"] == (ok, b"") and out["program"] == (ok, b"")
    assert out["read"] == ({"ok": 1, "status": 0, "timeout": 0}, page)
    assert out["status"] == (ok, b"")
    assert bench.chip.read_page(row) == page
    assert bench.chip.stats.programs == 1 and bench.chip.stats.erases == 1


def test_partial_program_of_one_byte_at_column_2048():
    bench = Bench(NandChip(SMALL, array=FAST))
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        out["program"] = await b.command(ctx, NandOp.PROGRAM, row=9, column=2048, length=1,
                                         data=b"\x00")
        out["read"] = await b.command(ctx, NandOp.READ, row=9, column=2047, length=3)
        out["info"] = b.info(ctx)

    bench.run(script)
    assert out["info"]["row_cycles"] == 1 and out["info"]["blocks"] == 16
    assert out["program"][0]["ok"]
    assert out["read"][1] == b"\xff\x00\xff"
    assert bench.chip.read_page(9) == b"\xff" * 2048 + b"\x00" + b"\xff" * 63


def test_injected_program_and_erase_failures_are_reported():
    chip = NandChip(SMALL, array=FAST, fail_program=[17], fail_erase=[3])
    bench = Bench(chip)
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        out["good"] = await b.command(ctx, NandOp.PROGRAM, row=16, length=4, data=b"abcd")
        out["program"] = await b.command(ctx, NandOp.PROGRAM, row=17, length=4, data=b"abcd")
        out["erase"] = await b.command(ctx, NandOp.ERASE, row=3 * 8)
        out["erase_ok"] = await b.command(ctx, NandOp.ERASE, row=4 * 8)

    bench.run(script)
    fail = onfi.STATUS_WP_N | onfi.STATUS_RDY | onfi.STATUS_ARDY | onfi.STATUS_FAIL
    assert out["good"][0] == {"ok": 1, "status": fail & ~onfi.STATUS_FAIL, "timeout": 0}
    assert out["program"][0] == {"ok": 0, "status": fail, "timeout": 0}
    assert out["erase"][0] == {"ok": 0, "status": fail, "timeout": 0}
    assert out["erase_ok"][0]["ok"] == 1


def test_program_with_wp_held_low_on_the_board_fails():
    bench = Bench(NandChip(SMALL, array=FAST), wp_forced_low=True)
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        out["program"] = await b.command(ctx, NandOp.PROGRAM, row=2, length=2, data=b"ab")

    bench.run(script)
    assert out["program"][0]["ok"] == 0
    assert not out["program"][0]["status"] & onfi.STATUS_WP_N
    assert bench.chip.stats.wp_rejections == 1
    assert bench.chip.read_page(2) == b"\xff" * SMALL.raw_page_size


def test_busy_timeout_gives_a_failed_result_and_reset_recovers():
    chip = NandChip(SMALL, array=ArrayTiming(t_prog_ns=1e9, t_bers_ns=1e9, t_r_ns=500,
                                             t_rst_ns=100, t_feat_ns=100))
    bench = Bench(chip, program_timeout_us=20, erase_timeout_us=30)
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        t0 = b.cycle
        out["program"] = await b.command(ctx, NandOp.PROGRAM, row=1, length=1, data=b"x")
        out["program_clocks"] = b.cycle - t0
        out["reset"] = await b.command(ctx, NandOp.RESET)
        out["erase"] = await b.command(ctx, NandOp.ERASE, row=8)
        out["reset2"] = await b.command(ctx, NandOp.RESET)
        out["read"] = await b.command(ctx, NandOp.READ, row=1, length=2)

    bench.run(script)
    assert out["program"] == ({"ok": 0, "status": 0, "timeout": 1}, b"")
    assert 20 * 50 <= out["program_clocks"] < 22 * 50
    assert out["erase"] == ({"ok": 0, "status": 0, "timeout": 1}, b"")
    assert out["reset"][0] == {"ok": 1, "status": 0, "timeout": 0}
    assert out["read"] == ({"ok": 1, "status": 0, "timeout": 0}, b"\xff\xff")


def test_start_up_timeout_fails():
    chip = NandChip(SMALL, array=ArrayTiming(t_rst_ns=1e9))
    info = started(Bench(chip, reset_timeout_us=10))
    assert info["failed"] and info["timeout"] and not info["ready"]


def test_read_with_back_pressure():
    bench = Bench(NandChip(SMALL, array=FAST))
    page = random_page(bench.rng, 300)
    pattern = bench.rng.integers(0, 2, 100_000)
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        await b.command(ctx, NandOp.PROGRAM, row=4, column=100, length=300, data=page)
        t0 = b.cycle
        out["fast"] = await b.command(ctx, NandOp.READ, row=4, column=100, length=300)
        out["fast_clocks"] = b.cycle - t0
        t0 = b.cycle
        out["slow"] = await b.command(ctx, NandOp.READ, row=4, column=100, length=300,
                                      rdata_ready=lambda k: pattern[k])
        out["slow_clocks"] = b.cycle - t0
        out["stalled"] = await b.command(ctx, NandOp.READ, row=4, column=100, length=300,
                                         rdata_ready=lambda k: k % 12 == 11)

    bench.run(script)
    assert out["fast"][1] == out["slow"][1] == out["stalled"][1] == page
    assert out["slow_clocks"] > out["fast_clocks"] + 100


def test_reset_command_restores_the_timing_mode():
    bench = Bench(NandChip(SMALL, array=FAST), max_timing_mode=4)
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        out["reset"] = await b.command(ctx, NandOp.RESET)
        out["mode"] = ctx.get(b.dut.info.timing_mode)
        out["chip_mode"] = b.chip.timing_mode
        out["read"] = await b.command(ctx, NandOp.READ, row=0, length=4)

    bench.run(script)
    assert out["reset"][0]["ok"] and out["mode"] == 4 and out["chip_mode"] == 4
    assert out["read"][1] == b"\xff" * 4
    assert bench.chip.stats.resets == 2


@pytest.mark.parametrize("max_mode", [0, 5])
def test_program_and_read_take_the_documented_clocks_per_byte(max_mode):
    bench = Bench(NandChip(SMALL, array=FAST), max_timing_mode=max_mode)
    timing = bus_timing(onfi.TIMING_MODES[max_mode], bench.clock_hz)
    page = random_page(bench.rng, 64)

    edges = {}

    async def script(b, ctx):
        await b.start(ctx)
        b.we_falls.clear()
        await b.command(ctx, NandOp.PROGRAM, row=3, length=64, data=page)
        edges["we"] = list(b.we_falls)
        b.re_falls.clear()
        await b.command(ctx, NandOp.READ, row=3, length=64)
        edges["re"] = list(b.re_falls)

    bench.run(script)
    data_we = edges["we"][1 + 2 + 1:][:64]  # after 80h, 2 column and 1 row cycle
    assert len(edges["we"]) == 4 + 64 + 2  # 10h, 70h
    assert set(np.diff(data_we)) == {timing.write_cycle}
    assert len(edges["re"]) == 64 and set(np.diff(edges["re"])) == {timing.read_cycle}


def test_bad_parameters_are_refused(refused):
    refused(lambda: NandController(0), "clock_hz must be an integer in 500000..250000000, "
            "not 0")
    refused(lambda: NandController(50e6), "clock_hz must be an integer in "
            "500000..250000000, not 50000000.0")
    refused(lambda: NandController(max_timing_mode=6),
            "max_timing_mode must be an integer in 0..5, not 6")
    refused(lambda: NandController(max_timing_mode=True),
            "max_timing_mode must be an integer in 0..5, not True")
    refused(lambda: NandController(read_timeout_us=0),
            "read_timeout_us must be an integer in 1..1000000, not 0")
    refused(lambda: NandController(erase_timeout_us=2_000_000),
            "erase_timeout_us must be an integer in 1..1000000, not 2000000")
    refused(lambda: NandController(reset_timeout_us="1"),
            "reset_timeout_us must be an integer in 1..1000000, not '1'")
    refused(lambda: NandController(program_timeout_us=-1),
            "program_timeout_us must be an integer in 1..1000000, not -1")
    refused(lambda: NandController(io_delay_ns=-1),
            "io_delay_ns must be a number in 0..1000, not -1")
    refused(lambda: NandController(max_page_size=0),
            "max_page_size must be an integer in 1..65535, not 0")
    refused(lambda: NandController(max_page_size=65000, max_spare_size=1000),
            "max_page_size + max_spare_size must fit the 16-bit column address, not 66000")
    refused(lambda: NandController(max_pages_per_block=0),
            "max_pages_per_block must be an integer in 1..65535, not 0")
    refused(lambda: NandController(max_blocks=1 << 32),
            "max_blocks must be an integer in 1..4294967295, not 4294967296")
    refused(lambda: NandController(max_row_cycles=4),
            "max_row_cycles must be an integer in 1..3, not 4")


def test_an_unknown_op_is_refused_and_the_next_command_runs():
    bench = Bench(NandChip(SMALL, array=FAST))
    out = {}

    async def script(b, ctx):
        await b.start(ctx)
        c = b.dut.command
        ctx.set(c.cmd.payload.as_value(), 7)  # op 7: none of NandOp
        ctx.set(c.cmd.valid, 1)
        await ctx.tick().until(c.cmd.ready)
        ctx.set(c.cmd.valid, 0)
        ctx.set(c.result.ready, 1)
        *_, payload = await ctx.tick().sample(c.result.payload).until(c.result.valid)
        out["refused"] = (payload.ok, payload.status, payload.timeout)
        out["status"] = await b.command(ctx, NandOp.STATUS)

    bench.run(script)
    assert out["refused"] == (0, 0, 0)
    assert out["status"][0]["ok"] == 1 and bench.chip.stats.commands == 5
