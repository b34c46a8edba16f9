"""The logger on a board: ``odoscope_top`` between the board's pins and its PLL.

::

    clk12 / clk25 --> PLL --> sync clock (Board.clock_hz, as close as the PLL gets)
    PLL lock, button 0 --> ResetSynchronizer --> power-on hold --> sync reset
    odometer a/b, imu rx, uart rx --> input flip-flop in the IO cell --> Top
    Top --> nand ce_n cle ale we_n re_n wp_n (output buffers), nand io (tristate:
            io_o, io_oe, io_i), imu tx, uart tx, led 0

The clock is the PLL's output; the logger is built for the frequency the PLL really
gives (``clock_hz`` of its configuration), so every baud divisor and timing count is
right. nextpnr derives the clock's timing constraint from the oscillator's (the board
resource's frequency) and the PLL's dividers, so the PLL's real output is what timing is
checked against. The reset is asynchronous in (the PLL not locked or the board's button 0 held)
and leaves synchronously, then holds the logger in reset ``POWER_ON_CYCLES`` clocks more
(iCE40 block RAM reads as zero for a few microseconds after configuration).

The encoder pins and both UART inputs go through an input flip-flop in the IO cell (one
clock of latency, taken before the logger's own synchronisers and glitch filter: the
counts are the same, one clock later). The NAND pins use plain buffers: the NAND
controller's cycle timing is defined at its ports (docs/nand.md), and a register on the
way out and another on the way back would shift the read data by two clocks.

Ref: docs/boards.md; Amaranth 0.5 ``lib.io`` (Buffer, FFBuffer).
"""

from __future__ import annotations

from amaranth.hdl import ClockDomain, Elaboratable, Module
from amaranth.lib import io

from ..core_interface import check_int
from ..top import Top
from .ecp5_pll import Ecp5Pll, ecp5_pll_config
from .ice40_pll import Ice40Pll, ice40_pll_config
from .power_on_reset import PowerOnReset
from .resources import Board, logger_resources

__all__ = ["POWER_ON_CYCLES", "BoardTop"]

#: Clocks the logger stays in reset after the PLL locks (1.3 ms at 50 MHz).
POWER_ON_CYCLES = 2**16


class BoardTop(Elaboratable):
    """``odoscope_top`` on ``board`` with ``n_odometers`` (default: the board's), the
    PLL aimed at ``clock_hz`` (default: the board's), and ``top_options`` passed to
    :class:`~odoscope.rtl.top.Top` (``timing_mode``, ``link_baud``, ``imu_baud``,
    ``firmware_id``, ``autostart``, ...). The PLL configuration is chosen here
    (ValueError when none is within 1 %), and ``self.top`` is the logger, built for the
    PLL's real frequency ``self.clock_hz``. :meth:`add_resources` adds the logger's pins
    to a platform of the board."""

    def __init__(self, board: Board, n_odometers: int | None = None,
                 clock_hz: int | None = None, **top_options) -> None:
        self.board = board
        n = board.default_odometers if n_odometers is None else n_odometers
        logger_resources(board, n)  # checks n against the board's headers
        self.n_odometers = n
        target = board.clock_hz if clock_hz is None else check_int(
            "clock_hz", clock_hz, 1, 10**9)
        if board.family == "ice40":
            self.pll_config = ice40_pll_config(board.clock_in_hz, target)
        else:
            self.pll_config = ecp5_pll_config(board.clock_in_hz, target)
        self.clock_hz = self.pll_config.clock_hz
        self.top = Top(n, clock_hz=self.clock_hz, **top_options)

    def add_resources(self, platform) -> None:
        """Add the logger's resources for this build to ``platform``."""
        platform.add_resources(logger_resources(self.board, self.n_odometers))

    def elaborate(self, platform) -> Module:
        m = Module()
        board, n = self.board, self.n_odometers

        # Clock: the board oscillator through the PLL.
        m.domains.sync = cd_sync = ClockDomain("sync")
        if board.family == "ice40":
            m.submodules.pll = pll = Ice40Pll(
                self.pll_config, pad=platform.request(board.clock, dir="-"))
        else:
            m.submodules.pll = pll = Ecp5Pll(self.pll_config)
            osc = platform.request(board.clock, dir="-")
            m.submodules.osc = osc_buf = io.Buffer("i", osc)
            m.d.comb += pll.clk_in.eq(osc_buf.i)
        m.d.comb += cd_sync.clk.eq(pll.clk_out)

        # Reset: asynchronous in, synchronous out, then held POWER_ON_CYCLES more.
        button = platform.request("button", 0, dir="-")
        m.submodules.button = button_buf = io.Buffer("i", button)
        m.submodules.reset = reset = PowerOnReset(POWER_ON_CYCLES)
        m.d.comb += [
            reset.locked.eq(pll.locked),
            reset.button.eq(button_buf.i),
            cd_sync.rst.eq(reset.rst),
        ]

        m.submodules.logger = top = self.top

        # Inputs that come from outside the board: an input flip-flop each.
        def register_in(name: str, port, target) -> None:
            buf = io.FFBuffer("i", port)
            m.submodules[name] = buf
            m.d.comb += target.eq(buf.i)

        for i in range(n):
            odo = platform.request("odometer", i, dir={"a": "-", "b": "-"})
            register_in(f"odo{i}_a", odo.a, top.odo_a[i])
            register_in(f"odo{i}_b", odo.b, top.odo_b[i])
        imu = platform.request("imu_uart", 0, dir={"rx": "-", "tx": "-"})
        register_in("imu_rx", imu.rx, top.imu_rx)
        uart = platform.request("host_uart", 0, dir={"rx": "-", "tx": "-"})
        register_in("uart_rx", uart.rx, top.uart_rx)

        def drive(name: str, port, source) -> None:
            buf = io.Buffer("o", port)
            m.submodules[name] = buf
            m.d.comb += buf.o.eq(source)

        drive("imu_tx", imu.tx, top.imu_tx)
        drive("uart_tx", uart.tx, top.uart_tx)
        drive("led", platform.request("led", 0, dir="-"), top.status_led)

        # NAND: plain buffers; the data bus is the tristate.
        nand = platform.request("nand", 0, dir={
            "io": "-", "ce_n": "-", "cle": "-", "ale": "-", "we_n": "-", "re_n": "-",
            "wp_n": "-", "rb_n": "-"})
        for name in ("ce_n", "cle", "ale", "we_n", "re_n", "wp_n"):
            drive(f"nand_{name}", getattr(nand, name), getattr(top, f"nand_{name}"))
        m.submodules.nand_rb_n = rb = io.Buffer("i", nand.rb_n)
        m.d.comb += top.nand_rb_n.eq(rb.i)
        m.submodules.nand_io = bus = io.Buffer("io", nand.io)
        m.d.comb += [
            bus.o.eq(top.nand_io_o),
            bus.oe.eq(top.nand_io_oe),
            top.nand_io_i.eq(bus.i),
        ]
        return m
