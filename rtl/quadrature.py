"""Quadrature decoder: synchroniser, glitch filter, 4x decoding, illegal-transition flag.

Pipeline, per channel A and B:

1. two-flop synchroniser (the encoder is asynchronous to the system clock);
2. glitch filter: the filtered level takes a new value only after the synchronised input
   has held that value for ``filter_cycles`` consecutive clocks (0 and 1 both mean no
   filtering: one clock). Pulses shorter than that are ignored;
3. 4x decoder: compares the filtered (A, B) with its value one clock earlier. One
   channel changed: one count, ``+1`` when A leads B (00 -> 10 -> 11 -> 01 -> 00),
   else ``-1``. Both changed in the same clock: an illegal transition; no count, the
   ``error`` strobe, the sticky ``error_flag`` and the saturating ``error_count``.

``count`` is valid in the clock in which the filtered level changes: a pin edge that
is sampled by the first synchroniser flop at clock edge k counts in the cycle after
edge ``k + 1 + max(filter_cycles, 1)``, that is ``latency(filter_cycles)`` clocks
later (see :func:`latency`).

Maximum input rate: a channel's level must hold ``F = max(filter_cycles, 1)`` clocks to
pass the filter, and two edges must not reach the decoder in the same clock, so edges
must be at least ``F`` clocks apart on one channel and one clock apart on the two
channels. A steady encoder (edges evenly spaced, A and B alternating) is therefore
counted without loss up to one edge every ``max(F / 2, 1)`` clocks, whatever its phase
to the clock: 33 M counts/s at 50 MHz with a 3-clock filter, 50 M with the filter off
(``bench/count_rate.py`` measures it, docs/BENCHMARKS.md). At that limit there is no
margin: an encoder whose quadrature phase error makes one channel's level last less
than F clocks loses that pulse (and with it the counts of both its edges), so choose F
at most twice the shortest edge spacing expected, with margin for the encoder's phase
error. Reversing at full speed makes one pulse half as long: below the filter length
that pulse is dropped as a glitch together with its counterpart, so one count each way
vanishes and the net count stays exact.

Ref: Mesa hostmot2 qcountersf.vhd and the OpenCores quad_decoder (input filter, 4x
     decode, quadrature error flag QERR).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Mux, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.cdc import FFSynchronizer
from amaranth.lib.wiring import In, Out

from .core_interface import check_int

__all__ = ["QuadratureDecoder", "latency"]


def latency(filter_cycles: int) -> int:
    """Clocks from the first synchroniser flop sampling a pin edge to the count."""
    return 2 + max(filter_cycles, 1)


class QuadratureDecoder(wiring.Component):
    """One odometer's quadrature decoder.

    Parameters: ``filter_width`` (1..16) bits of the runtime ``filter_cycles`` register
    (filter up to ``2**filter_width - 1`` clocks); ``error_width`` (1..32) bits of the
    saturating error counter.

    Ports: ``a``, ``b`` (asynchronous encoder inputs); ``filter_cycles``; ``clear``
    (clears ``error_flag`` and ``error_count``); ``track_errors`` (default 1: errors
    update the flag and the counter only while it is high; the ``error`` strobe always
    fires); ``count`` (-1, 0 or +1 in this clock);
    ``error`` (illegal transition in this clock); ``error_flag`` (sticky);
    ``error_count`` (saturating).
    """

    def __init__(self, filter_width: int = 8, error_width: int = 16) -> None:
        self.filter_width = check_int("filter_width", filter_width, 1, 16)
        self.error_width = check_int("error_width", error_width, 1, 32)
        super().__init__({
            "a": In(1),
            "b": In(1),
            "filter_cycles": In(filter_width),
            "clear": In(1),
            "track_errors": In(1, init=1),
            "count": Out(signed(2)),
            "error": Out(1),
            "error_flag": Out(1),
            "error_count": Out(error_width),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        synced = []
        for name, pin in (("a", self.a), ("b", self.b)):
            s = Signal(name=f"{name}_sync")
            m.submodules[f"{name}_sync"] = FFSynchronizer(pin, s, stages=2)
            synced.append(s)

        filtered = []
        for name, s in zip(("a", "b"), synced, strict=True):
            level = Signal(name=f"{name}_filtered")
            held = Signal(self.filter_width, name=f"{name}_held")
            with m.If(s == level):
                m.d.sync += held.eq(0)
            with m.Elif(held + 1 >= self.filter_cycles):
                m.d.sync += [level.eq(s), held.eq(0)]
            with m.Else():
                m.d.sync += held.eq(held + 1)
            filtered.append(level)

        a, b = filtered
        prev_a, prev_b = Signal(), Signal()
        m.d.sync += [prev_a.eq(a), prev_b.eq(b)]
        changed = Cat(a ^ prev_a, b ^ prev_b)
        with m.Switch(changed):
            with m.Case(0b01, 0b10):
                m.d.comb += self.count.eq(Mux(a ^ prev_b, 1, -1))
            with m.Case(0b11):
                m.d.comb += self.error.eq(1)

        saturated = self.error_count == (1 << self.error_width) - 1
        with m.If(self.clear):
            m.d.sync += [self.error_flag.eq(0), self.error_count.eq(0)]
        with m.Elif(self.error & self.track_errors):
            m.d.sync += self.error_flag.eq(1)
            with m.If(~saturated):
                m.d.sync += self.error_count.eq(self.error_count + 1)
        return m
