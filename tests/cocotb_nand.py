"""cocotb testbench of the NAND controller's generated Verilog against sim.nand_bus.

Loaded inside the simulator by tests/test_cocotb_nand.py; the top is
``odoscope_nand_controller`` built with :data:`CONTROLLER` (imported by the pytest
side). Parameters through the environment: SEED. Each test powers on a fresh
:class:`~odoscope.sim.nand.NandChip` (small geometry, busy times scaled down), resets
the controller and drives its command streams with the sim.stream_bus models; any
timing or protocol error of the chip ends the test.
"""

from __future__ import annotations

import os

import cocotb
import numpy as np
from cocotb.clock import Clock
from cocotb.triggers import ClockCycles, RisingEdge

from odoscope.host import onfi
from odoscope.host.format import NandGeometry
from odoscope.host.onfi import ArrayTiming
from odoscope.rtl.nand_interface import NAND_COMMAND, NAND_RESULT, NandOp
from odoscope.sim.nand import NandChip
from odoscope.sim.nand_bus import NandModel
from odoscope.sim.stream_bus import StreamSink, StreamSource

#: The controller's parameters in this build (tests/test_cocotb_nand.py converts it).
CONTROLLER = {"clock_hz": 50_000_000, "max_timing_mode": 5, "reset_timeout_us": 100,
              "read_timeout_us": 50, "program_timeout_us": 40, "erase_timeout_us": 60}
PERIOD_NS = 1e9 / CONTROLLER["clock_hz"]
SEED = int(os.environ.get("SEED", "1"))
#: 2048 + 64 byte pages, 8 pages per block, 32 blocks: 2 column and 1 row cycle.
GEOMETRY = NandGeometry(2048, 64, 8, 32)
FAST = ArrayTiming().scaled(0.02)  # tPROG 4 us, tBERS 14 us, tR 0.5 us, tRST 0.1 us
RAW = GEOMETRY.raw_page_size
OK_STATUS = onfi.STATUS_WP_N | onfi.STATUS_RDY | onfi.STATUS_ARDY


class NotOnfi(NandChip):
    """A chip that answers READ ID 20h with something other than "ONFI"."""

    def _latch_address(self, t, a):
        super()._latch_address(t, a)
        if self._id_bytes == onfi.READ_ID_20:
            self._id_bytes = b"JEDC"


class TB:
    """Clock, reset, the chip on the pins, the four command streams."""

    def __init__(self, dut, chip: NandChip) -> None:
        self.dut = dut
        self.chip = chip
        Clock(dut.clk, PERIOD_NS, unit="ns").start()
        dut.rst.value = 1
        self.model: NandModel | None = None
        self.cmd = StreamSource(dut, "command__cmd", dut.clk, dut.rst, layout=NAND_COMMAND)
        self.wdata = StreamSource(dut, "command__wdata", dut.clk, dut.rst)
        self.rdata = StreamSink(dut, "command__rdata", dut.clk, dut.rst)
        self.result = StreamSink(dut, "command__result", dut.clk, dut.rst, layout=NAND_RESULT)

    async def start(self, limit: int = 100_000) -> dict:
        """Reset, then until ``info.ready`` or ``info.failed``; the info fields."""
        dut = self.dut
        await ClockCycles(dut.clk, 4)
        # the chip sees the pins from here: in reset they are idle (Verilator starts
        # every signal at 0 before the initialisers, which would look like a WE# edge)
        self.model = NandModel(dut, "pins", self.chip, seed=SEED)
        await ClockCycles(dut.clk, 2)
        dut.rst.value = 0
        for _ in range(limit):
            await RisingEdge(dut.clk)
            if int(dut.info__ready.value) or int(dut.info__failed.value):
                break
        else:
            raise AssertionError(f"no ready or failed in {limit} clocks")
        names = ("ready", "failed", "timeout", "onfi", "param_copy", "page_size",
                 "spare_size", "pages_per_block", "blocks", "row_cycles", "column_cycles",
                 "timing_mode", "manufacturer_id", "device_id")
        return {n: int(getattr(dut, f"info__{n}").value) for n in names}

    async def command(self, op: NandOp, row: int = 0, column: int = 0, length: int = 0,
                      data: bytes = b"") -> tuple[dict, bytes]:
        """One command: (result fields, bytes read)."""
        self.cmd.send_nowait({"op": op.value, "row": row, "column": column,
                              "length": length})
        for b in data:
            self.wdata.send_nowait(b)
        result = await self.result.recv()
        got = bytearray()
        while not self.rdata.empty():
            got.append(self.rdata.recv_nowait())
        return result, bytes(got)


def rng(k: int) -> np.random.Generator:
    return np.random.default_rng([SEED, k])


def ok(status: int = OK_STATUS) -> dict:
    return {"ok": 1, "status": status, "timeout": 0}


@cocotb.test()
async def test_start_up_and_round_trip(dut):
    tb = TB(dut, NandChip(GEOMETRY, array=FAST, seed=SEED))
    info = await tb.start()
    assert info == {"ready": 1, "failed": 0, "timeout": 0, "onfi": 1, "param_copy": 0,
                    "page_size": 2048, "spare_size": 64, "pages_per_block": 8, "blocks": 32,
                    "row_cycles": 1, "column_cycles": 2, "timing_mode": 5,
                    "manufacturer_id": 0x2C, "device_id": 0xDC}, info
    assert tb.chip.timing_mode == 5
    page = bytes(rng(1).integers(0, 256, RAW, dtype=np.uint8))
    row = 3 * 8 + 5
    assert await tb.command(NandOp.ERASE, row=row) == (ok(), b"")
    assert await tb.command(NandOp.PROGRAM, row=row, length=RAW, data=page) == (ok(), b"")
    assert await tb.command(NandOp.READ, row=row, length=RAW) == (ok(0), page)
    assert tb.chip.read_page(row) == page
    # a partial program: 1 byte at column 2048 of an erased page
    assert await tb.command(NandOp.PROGRAM, row=row + 1, column=2048, length=1,
                            data=b"\x00") == (ok(), b"")
    assert await tb.command(NandOp.READ, row=row + 1, column=2046, length=4) == (
        ok(0), b"\xff\xff\x00\xff")
    assert await tb.command(NandOp.STATUS) == (ok(), b"")


@cocotb.test()
async def test_program_and_erase_failures(dut):
    tb = TB(dut, NandChip(GEOMETRY, array=FAST, seed=SEED, fail_program=[9],
                          fail_erase=[2]))
    assert (await tb.start())["ready"]
    failed = {"ok": 0, "status": OK_STATUS | onfi.STATUS_FAIL, "timeout": 0}
    assert await tb.command(NandOp.PROGRAM, row=9, length=3, data=b"abc") == (failed, b"")
    assert await tb.command(NandOp.PROGRAM, row=10, length=3, data=b"abc") == (ok(), b"")
    assert await tb.command(NandOp.ERASE, row=2 * 8) == (failed, b"")
    assert await tb.command(NandOp.ERASE, row=3 * 8) == (ok(), b"")


@cocotb.test()
async def test_busy_timeout_and_reset(dut):
    array = ArrayTiming(t_prog_ns=1e9, t_bers_ns=1e9, t_r_ns=500, t_rst_ns=100,
                        t_feat_ns=200)
    tb = TB(dut, NandChip(GEOMETRY, array=array, seed=SEED))
    assert (await tb.start())["ready"]
    timeout = {"ok": 0, "status": 0, "timeout": 1}
    assert await tb.command(NandOp.PROGRAM, row=1, length=2, data=b"xy") == (timeout, b"")
    assert await tb.command(NandOp.RESET) == (ok(0), b"")
    assert int(dut.info__timing_mode.value) == 5 and tb.chip.timing_mode == 5
    assert await tb.command(NandOp.ERASE, row=8) == (timeout, b"")
    assert await tb.command(NandOp.RESET) == (ok(0), b"")
    assert await tb.command(NandOp.READ, row=1, length=2) == (ok(0), b"\xff\xff")


@cocotb.test()
async def test_start_up_timeout(dut):
    tb = TB(dut, NandChip(GEOMETRY, array=ArrayTiming(t_rst_ns=1e9), seed=SEED))
    info = await tb.start()
    assert info["failed"] and info["timeout"] and not info["ready"], info


@cocotb.test()
async def test_corrupt_first_parameter_copy(dut):
    tb = TB(dut, NandChip(GEOMETRY, array=FAST, seed=SEED, corrupt_first_param_copy=True))
    info = await tb.start()
    assert info["ready"] and info["param_copy"] == 1 and info["blocks"] == 32, info


@cocotb.test()
async def test_no_valid_parameter_copy_fails(dut):
    chip = NandChip(GEOMETRY, array=FAST, seed=SEED)
    raw = bytearray(chip.parameter_bytes)
    for copy in range(onfi.PARAMETER_PAGE_COPIES):
        raw[copy * onfi.PARAMETER_PAGE_SIZE + 254] ^= 0x01
    chip.parameter_bytes = bytes(raw)
    tb = TB(dut, chip)
    info = await tb.start()
    assert info["failed"] and not info["ready"] and not info["timeout"], info


@cocotb.test()
async def test_not_onfi_fails(dut):
    tb = TB(dut, NotOnfi(GEOMETRY, array=FAST, seed=SEED))
    info = await tb.start()
    assert info["failed"] and not info["onfi"] and not info["ready"], info
    assert tb.chip.stats.parameter_page_reads == 0


@cocotb.test()
async def test_mode_0_chip_and_read_back_pressure(dut):
    tb = TB(dut, NandChip(GEOMETRY, array=FAST, seed=SEED, timing_modes=0b1))
    info = await tb.start()
    assert info["ready"] and info["timing_mode"] == 0 and tb.chip.timing_mode == 0, info
    data = bytes(rng(2).integers(0, 256, 500, dtype=np.uint8))
    assert await tb.command(NandOp.PROGRAM, row=7, column=100, length=500,
                            data=data) == (ok(), b"")
    tb.rdata.set_pause_generator(bool(x) for x in rng(3).integers(0, 2, 5000))
    assert await tb.command(NandOp.READ, row=7, column=100, length=500) == (ok(0), data)
