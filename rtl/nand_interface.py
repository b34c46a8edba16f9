"""Signatures shared by the NAND controller and its users (page writer, command link).

- :class:`NandPins`: the chip's asynchronous interface as the controller drives it. The
  IO bus is split into output, output-enable and input: the tristate buffer belongs to
  a board top, not to the controller.
- :class:`NandCommandSignature`: one operation at a time, as ``cmd`` (a stream of
  :data:`NAND_COMMAND`), ``wdata`` (bytes to program), ``rdata`` (bytes read) and
  ``result`` (one :data:`NAND_RESULT` per command, in order).
- :class:`NandInfoSignature`: what the controller learnt at start-up (RESET, READ ID,
  READ PARAMETER PAGE): ready/failed, geometry, timing mode.

Ref: ONFI 1.0 (asynchronous interface); Micron MT29F4G08ABADA datasheet.
"""

from __future__ import annotations

from amaranth.hdl import unsigned
from amaranth.lib import data, enum, stream, wiring
from amaranth.lib.wiring import In, Out

__all__ = ["NAND_COMMAND", "NAND_RESULT", "NandCommandSignature", "NandInfoSignature",
           "NandOp", "NandPins"]

#: Widths of the address fields: a row (page) address of up to 3 cycles, a column
#: address of 2 cycles.
ROW_WIDTH = 24
COLUMN_WIDTH = 16


class NandOp(enum.Enum, shape=unsigned(3)):
    """Operations of a :data:`NAND_COMMAND`."""

    #: BLOCK ERASE (60h, row cycles, D0h) of the block containing ``row``.
    ERASE = 0
    #: PAGE PROGRAM (80h, column, row, ``length`` bytes from ``wdata``, 10h) at
    #: ``column`` of page ``row``.
    PROGRAM = 1
    #: PAGE READ (00h, column, row, 30h, wait for R/B#, ``length`` bytes to ``rdata``)
    #: from ``column`` of page ``row``.
    READ = 2
    #: READ STATUS (70h): the status byte in ``result.status``.
    STATUS = 3
    #: RESET (FFh) and wait for ready.
    RESET = 4


#: One command. ``length`` is the number of data bytes of PROGRAM and READ (1 up to a
#: page with its spare area).
NAND_COMMAND = data.StructLayout({
    "op": NandOp,
    "row": unsigned(ROW_WIDTH),
    "column": unsigned(COLUMN_WIDTH),
    "length": unsigned(COLUMN_WIDTH),
})

#: The outcome of one command: ``ok`` is status bit 0 (FAIL) clear after ERASE and
#: PROGRAM, 1 for the others; ``status`` is the status byte read at the end (READ
#: STATUS after ERASE/PROGRAM/STATUS; 0 otherwise); ``timeout``: the chip stayed busy
#: beyond the controller's limit (``ok`` is 0, a READ sent no ``rdata`` bytes).
NAND_RESULT = data.StructLayout({
    "ok": unsigned(1),
    "status": unsigned(8),
    "timeout": unsigned(1),
})


class NandPins(wiring.Signature):
    """The NAND pins, from the controller's side (``Out`` drives the chip)."""

    def __init__(self) -> None:
        super().__init__({
            "ce_n": Out(1, init=1),
            "cle": Out(1),
            "ale": Out(1),
            "we_n": Out(1, init=1),
            "re_n": Out(1, init=1),
            "wp_n": Out(1),
            "io_o": Out(8),
            "io_oe": Out(1),
            "io_i": In(8),
            "rb_n": In(1),
        })


class NandCommandSignature(wiring.Signature):
    """The command port, from the controller's side (``In`` is what users send)."""

    def __init__(self) -> None:
        super().__init__({
            "cmd": In(stream.Signature(NAND_COMMAND)),
            "wdata": In(stream.Signature(8)),
            "rdata": Out(stream.Signature(8)),
            "result": Out(stream.Signature(NAND_RESULT)),
        })


class NandInfoSignature(wiring.Signature):
    """Start-up results, from the controller's side. Valid once ``ready`` or ``failed``
    is high; ``cmd`` is accepted only while ``ready``.

    ``failed``: no ONFI chip, no valid parameter page copy, a geometry beyond the
    controller's limits, or (``timeout``) a chip that stayed busy; the chip is then
    never written. ``param_copy``: the parameter page copy used; ``blocks``: blocks of
    LUN 0; ``timing_modes``: the parameter page's timing mode bits (bit m = mode m);
    ``timing_mode``: the mode the controller and the chip run in."""

    def __init__(self) -> None:
        super().__init__({
            "ready": Out(1),
            "failed": Out(1),
            "timeout": Out(1),
            "onfi": Out(1),
            "param_copy": Out(2),
            "page_size": Out(16),
            "spare_size": Out(16),
            "pages_per_block": Out(16),
            "blocks": Out(32),
            "row_cycles": Out(3),
            "column_cycles": Out(3),
            "timing_modes": Out(6),
            "timing_mode": Out(3),
            "manufacturer_id": Out(8),
            "device_id": Out(8),
        })
