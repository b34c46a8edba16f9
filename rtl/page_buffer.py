"""Page buffer: two data pages in block RAM, and the assembly of a whole page for PAGE
PROGRAM: header, body, FFh padding, CRC-32, BCH parity, spare area.

The fill port (``w_en``, ``w_buf``, ``w_addr``, ``w_data``) writes record bytes into
one of the two 2048-byte main areas while the other is being sent, so records keep
flowing while a page programs. Only the record bytes are stored; everything else of a
page is made while it is sent.

``start`` sends page ``buf``: 2112 bytes on the ``page`` stream, byte i being

- ``i < head_len``: ``head_data``, asked for by ``head_addr`` = i (the page writer's
  header fields; combinational, sampled one clock after ``head_addr`` shows i);
- ``head_len <= i < body_end``: the stored byte i of buffer ``buf``;
- up to 2043: FFh;
- 2044..2047: the CRC-32 (``zlib.crc32``) of bytes 0..2043, least significant first;
- 2048, 2049: FFh (bad-block marker of a good block);
- 2050 + 13 k .. 2062 + 13 k: the BCH parity of main bytes 512 k .. 512 k + 511
  (:class:`~odoscope.rtl.bch.BchEncoder`, ``odoscope.host.bch`` convention);
- 2102..2111: FFh.

The CRC and the parity are computed from the bytes as they go out. After each sector
the stream pauses (``valid`` low) for the 13 clocks it takes to shift that sector's
parity out of the encoder into a small RAM; the controller takes ``wdata`` at its own
pace anyway. ``start`` again sends the same page again from the start (a page
programmed again after a failure).
``head_len``, ``body_end`` and ``buf`` are taken at ``start``.
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Mux, Signal
from amaranth.lib import crc, enum, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from odoscope.host.format import (
    CRC_SIZE,
    ECC_BYTES,
    ECC_OFFSET,
    ECC_SECTOR_SIZE,
    ECC_SECTORS,
    ERASED,
    PAGE_DATA_SIZE,
    PAGE_SIZE,
)

from .bch import BchEncoder

__all__ = ["HEAD_MAX", "PageBuffer"]

#: Longest header the page buffer asks for (``head_len`` is below this).
HEAD_MAX = 256
CRC_START = PAGE_DATA_SIZE - CRC_SIZE
PARITY_START = PAGE_DATA_SIZE + ECC_OFFSET
PARITY_END = PARITY_START + ECC_SECTORS * ECC_BYTES


class _Sel(enum.Enum, shape=3):
    HEAD = 0
    RAM = 1
    FF = 2
    CRC = 3
    PARITY = 4


class PageBuffer(wiring.Component):
    """Ports: fill ``w_en``, ``w_buf``, ``w_addr``, ``w_data``; send ``start``, ``buf``,
    ``head_len``, ``body_end``, ``head_addr`` / ``head_data``, ``page`` (stream of the
    2112 bytes), ``busy`` (a page is being sent)."""

    def __init__(self) -> None:
        super().__init__({
            "w_en": In(1),
            "w_buf": In(1),
            "w_addr": In(range(PAGE_DATA_SIZE)),
            "w_data": In(8),
            "start": In(1),
            "buf": In(1),
            "head_len": In(range(HEAD_MAX)),
            "body_end": In(range(PAGE_DATA_SIZE + 1)),
            "head_addr": Out(range(HEAD_MAX)),
            "head_data": In(8),
            "page": Out(stream.Signature(8)),
            "busy": Out(1),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.ram = ram = Memory(shape=8, depth=2 * PAGE_DATA_SIZE, init=[])
        wr = ram.write_port()
        rd = ram.read_port()
        m.d.comb += [
            wr.addr.eq(Cat(self.w_addr, self.w_buf)),
            wr.data.eq(self.w_data),
            wr.en.eq(self.w_en),
        ]
        m.submodules.parity_ram = pram = Memory(shape=8, depth=ECC_SECTORS * ECC_BYTES, init=[])
        pwr = pram.write_port()
        prd = pram.read_port()
        m.submodules.crc = crc32 = crc.catalog.CRC32_ISO_HDLC(8).create()
        m.submodules.bch = bch = BchEncoder()

        buf = Signal()
        head_len = Signal.like(self.head_len)
        body_end = Signal.like(self.body_end)
        pos = Signal(range(PAGE_SIZE + 1))  # next byte to fetch
        active = Signal()  # bytes left to fetch
        s1_valid = Signal()  # the output register holds byte s1_pos
        s1_pos = Signal(range(PAGE_SIZE))
        s1_sel = Signal(_Sel)
        s1_head = Signal(8)
        copying = Signal()  # a sector's parity goes to the parity RAM
        wait = Signal()  # (while copying) the sector's last byte enters the encoder
        copy_index = Signal(range(ECC_BYTES))
        p_waddr = Signal(range(ECC_SECTORS * ECC_BYTES))

        fire = Signal()
        advance = Signal()
        m.d.comb += [
            self.page.valid.eq(s1_valid & ~copying & ~self.start),
            fire.eq(self.page.valid & self.page.ready),
            advance.eq(active & (~s1_valid | fire)),
            self.busy.eq(active | s1_valid | copying),
            # held still outside the header: the header mux settles once
            self.head_addr.eq(Mux(pos < head_len, pos, 0)),
            rd.addr.eq(Cat(pos[:11], buf)),
            rd.en.eq(advance),
            prd.addr.eq(pos - PARITY_START),
            prd.en.eq(advance),
        ]

        sel = Signal(_Sel)
        with m.If(pos < head_len):
            m.d.comb += sel.eq(_Sel.HEAD)
        with m.Elif(pos < body_end):
            m.d.comb += sel.eq(_Sel.RAM)
        with m.Elif(pos < CRC_START):
            m.d.comb += sel.eq(_Sel.FF)
        with m.Elif(pos < PAGE_DATA_SIZE):
            m.d.comb += sel.eq(_Sel.CRC)
        with m.Elif((pos >= PARITY_START) & (pos < PARITY_END)):
            m.d.comb += sel.eq(_Sel.PARITY)
        with m.Else():
            m.d.comb += sel.eq(_Sel.FF)

        with m.If(self.start):
            m.d.sync += [buf.eq(self.buf), head_len.eq(self.head_len),
                         body_end.eq(self.body_end), pos.eq(0), active.eq(1),
                         s1_valid.eq(0), copying.eq(0), wait.eq(0), p_waddr.eq(0)]
        with m.Elif(advance):
            m.d.sync += [s1_valid.eq(1), s1_pos.eq(pos), s1_sel.eq(sel),
                         s1_head.eq(self.head_data), pos.eq(pos + 1)]
            with m.If(pos == PAGE_SIZE - 1):
                m.d.sync += active.eq(0)
        with m.Elif(fire):
            m.d.sync += s1_valid.eq(0)

        with m.Switch(s1_sel):
            with m.Case(_Sel.HEAD):
                m.d.comb += self.page.payload.eq(s1_head)
            with m.Case(_Sel.RAM):
                m.d.comb += self.page.payload.eq(rd.data)
            with m.Case(_Sel.CRC):
                m.d.comb += self.page.payload.eq(crc32.crc.word_select(s1_pos[:2], 8))
            with m.Case(_Sel.PARITY):
                m.d.comb += self.page.payload.eq(prd.data)
            with m.Default():
                m.d.comb += self.page.payload.eq(ERASED)

        # CRC of bytes 0..2043, BCH parity of each 512-byte sector, as they go out
        # (the encoder takes each byte a clock after it went out: a register between the
        # output mux and its XOR network)
        in_main = s1_pos < PAGE_DATA_SIZE
        bch_data = Signal(8)
        bch_valid = Signal()
        m.d.sync += [bch_data.eq(self.page.payload), bch_valid.eq(fire & in_main & ~self.start)]
        m.d.comb += [
            crc32.start.eq(self.start),
            crc32.data.eq(self.page.payload),
            crc32.valid.eq(fire & (s1_pos < CRC_START)),
            bch.start.eq(self.start),
            bch.data.eq(bch_data),
            bch.valid.eq(bch_valid & ~self.start),
        ]
        sector_end = fire & in_main & (s1_pos[:9] == ECC_SECTOR_SIZE - 1)
        with m.If(sector_end & ~self.start):
            m.d.sync += [wait.eq(1), copying.eq(1), copy_index.eq(0)]
        with m.If(wait):
            m.d.sync += wait.eq(0)
        with m.If(copying & ~wait & ~self.start):
            m.d.comb += [
                pwr.en.eq(1),
                pwr.addr.eq(p_waddr),
                pwr.data.eq(bch.parity_byte),
                bch.shift.eq(1),
            ]
            m.d.sync += [copy_index.eq(copy_index + 1), p_waddr.eq(p_waddr + 1)]
            with m.If(copy_index == ECC_BYTES - 1):
                m.d.sync += copying.eq(0)
        return m
