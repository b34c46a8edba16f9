"""The any-odometer distance trigger.

In every clock: ``forward`` when an enabled odometer's candidate short count reaches
``+Sd`` or more, ``reverse`` when one reaches ``-Sd`` or less; ``sample`` when either
(one sample however many odometers reached it), ``mask`` = the enabled odometers that
reached ``|Sd|``. Forward wins when both happen in one clock. All combinational: the
counters reset their short counters in the same clock (see
:class:`~odoscope.rtl.counters.OdometerCounters` and :mod:`odoscope.sim.golden`).

Ref: paper sec. 2.3.1 and Fig. 14 (any odometer reaching Sd triggers one sample and
     resets all short counters).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .core_interface import MAX_ODOMETERS, check_int

__all__ = ["DistanceTrigger"]


class DistanceTrigger(wiring.Component):
    """Parameters: ``n_odometers`` (1..16), ``short_width`` (2..32, the width of the
    candidates; ``sd`` has one bit less).

    Ports: ``short_next`` (array of N signed candidates), ``enable_mask`` (N bits),
    ``sd`` (unsigned, counts; 0 never triggers), ``active`` (the core is armed); ``sample``,
    ``forward``, ``reverse``, ``mask``."""

    def __init__(self, n_odometers: int, short_width: int = 20) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.short_width = check_int("short_width", short_width, 2, 32)
        super().__init__({
            "short_next": In(signed(short_width)).array(n_odometers),
            "enable_mask": In(n_odometers),
            "sd": In(short_width - 1),
            "active": In(1),
            "sample": Out(1),
            "forward": Out(1),
            "reverse": Out(1),
            "mask": Out(n_odometers),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        up, down = [], []
        for i, c in enumerate(self.short_next):
            en = self.enable_mask[i] & self.active & (self.sd != 0)
            up.append(en & (c >= self.sd))
            down.append(en & (c <= -self.sd))
        up, down = Cat(*up), Cat(*down)
        m.d.comb += [
            self.forward.eq(up.any()),
            self.reverse.eq(~up.any() & down.any()),
            self.sample.eq(up.any() | down.any()),
            self.mask.eq(up | down),
        ]
        return m
