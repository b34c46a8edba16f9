"""Bad-block table: one bit per block of the NAND, in block RAM.

The flash manager (:mod:`odoscope.rtl.flash_manager`) writes every block's entry during
the start-up scan (the factory marks) and sets it when a program or erase fails; the
table is then what the manager consults before it erases or programs a block. Block RAM
is not cleared by a reset, so the scan writes every entry, good or bad, before any is
read.

Ports: ``r_addr`` (the block to look up; ``bad`` holds its entry from the next clock
on), ``w_en``, ``w_addr``, ``w_bad`` (write one entry). A write and a read of the same
block in one clock read the new value (transparent read port).
"""

from __future__ import annotations

from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from .core_interface import check_int

__all__ = ["BadBlockTable"]


class BadBlockTable(wiring.Component):
    """``max_blocks`` entries (1 .. 2**20), one bit each: 1 = bad."""

    def __init__(self, max_blocks: int = 4096) -> None:
        self.max_blocks = check_int("max_blocks", max_blocks, 1, 1 << 20)
        super().__init__({
            "r_addr": In(range(max_blocks)),
            "bad": Out(1),
            "w_en": In(1),
            "w_addr": In(range(max_blocks)),
            "w_bad": In(1),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.mem = mem = Memory(shape=1, depth=self.max_blocks, init=[])
        wr = mem.write_port()
        rd = mem.read_port(transparent_for=(wr,))
        m.d.comb += [
            wr.addr.eq(self.w_addr),
            wr.data.eq(self.w_bad),
            wr.en.eq(self.w_en),
            rd.addr.eq(self.r_addr),
            self.bad.eq(rd.data),
        ]
        return m
