"""One odometer's long and short counters.

The long counter ``long`` is the signed total of all counts since arm (CntL, two's
complement wrap at its width). The short counter holds the counts since the last
sample. Both see this clock's ``count`` combinationally: ``long_next`` and
``short_next`` include it, so the trigger and the record latch act on the values of
the triggering clock. On ``sample`` the short counter is reset (this clock's count
and any overshoot are discarded); on ``arm`` both are reset and this clock's count is
dropped (arm is cycle 0 of a session).

Ref: paper sec. 2.3.1 (long counter CntL and short counter CntS per odometer).
"""

from __future__ import annotations

from amaranth.hdl import Module, Mux, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .core_interface import check_int

__all__ = ["OdometerCounters"]


class OdometerCounters(wiring.Component):
    """Long and short counter of one odometer.

    Parameters: ``long_width`` (2..64) and ``short_width`` (2..32) bits.

    Ports: ``count`` (-1/0/+1 from the decoder), ``enable`` (count at all: the core
    holds it low while disarmed), ``sample`` (reset the short counter), ``arm``
    (reset both); ``long``, ``long_next``, ``short_next``.
    """

    def __init__(self, long_width: int = 32, short_width: int = 20) -> None:
        self.long_width = check_int("long_width", long_width, 2, 64)
        self.short_width = check_int("short_width", short_width, 2, 32)
        super().__init__({
            "count": In(signed(2)),
            "enable": In(1),
            "sample": In(1),
            "arm": In(1),
            "long": Out(signed(long_width)),
            "long_next": Out(signed(long_width)),
            "short_next": Out(signed(short_width)),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        short = Signal(signed(self.short_width), name="short")
        step = Signal(signed(2))
        m.d.comb += [
            step.eq(Mux(self.enable, self.count, 0)),
            self.long_next.eq(self.long + step),
            self.short_next.eq(short + step),
        ]
        with m.If(self.arm):
            m.d.sync += [self.long.eq(0), short.eq(0)]
        with m.Else():
            m.d.sync += self.long.eq(self.long_next)
            with m.If(self.sample):
                m.d.sync += short.eq(0)
            with m.Else():
                m.d.sync += short.eq(self.short_next)
        return m
