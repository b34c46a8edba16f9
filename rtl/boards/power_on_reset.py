"""The board's reset: asynchronous in, synchronous out, held a while after it ends.

``rst`` (of the domain the component is elaborated in; its clock is the PLL's output)
rises at once, without a clock edge, when ``locked`` is low (the PLL has not locked)
or ``button`` is high (the board's reset button), and falls synchronously: two
flip-flops of :class:`amaranth.lib.cdc.ResetSynchronizer`, then ``hold_cycles`` more
clocks (iCE40 block RAM reads as zero for a few microseconds after configuration; an
ONFI NAND chip takes no command in its first 100 us after power-up: the board tops hold
2**16 clocks, 1.6 ms at 40 MHz and 2.7 ms at 24 MHz, before the NAND controller's first
RESET, and the controller then waits for R/B# itself).

Ref: docs/boards.md; Amaranth 0.5 ``lib.cdc.ResetSynchronizer``; iCE40 Technology
     Library ("SB_RAM40_4K": RAM not accessible for 3 us after configuration); ONFI 1.0
     ("Power-on initialization": 100 us before the first command, RESET first).
"""

from amaranth.hdl import ClockDomain, ClockSignal, Module, Signal
from amaranth.lib import wiring
from amaranth.lib.cdc import ResetSynchronizer
from amaranth.lib.wiring import In, Out

from ..core_interface import check_int

__all__ = ["PowerOnReset"]


class PowerOnReset(wiring.Component):
    """Reset generator (module docstring). ``hold_cycles``: 1 .. 2**32 - 1 clocks of
    reset after the synchroniser releases. Ports: ``locked``, ``button`` (in,
    asynchronous), ``rst`` (out, of the domain ``domain``, default ``"sync"``, whose
    clock drives this component; the component itself runs in a private domain on that
    clock, so ``rst`` may be that domain's reset)."""

    locked: In(1)
    button: In(1)
    rst: Out(1)

    def __init__(self, hold_cycles: int = 2**16, *, domain: str = "sync") -> None:
        self.hold_cycles = check_int("hold_cycles", hold_cycles, 1, 2**32 - 1)
        self.domain = domain
        super().__init__()

    def elaborate(self, platform) -> Module:
        m = Module()
        m.domains.por = cd_por = ClockDomain("por", async_reset=True, local=True)
        m.d.comb += cd_por.clk.eq(ClockSignal(self.domain))
        m.submodules.sync = ResetSynchronizer(~self.locked | self.button, domain="por")
        count = Signal(range(self.hold_cycles + 1))
        with m.If(count != self.hold_cycles):
            m.d.por += count.eq(count + 1)
        m.d.comb += self.rst.eq(count != self.hold_cycles)
        return m
