"""Quadrature encoder emulator: per-step counts in, A/B waveforms out, with faults.

Driven once per step (never per edge): a step is the signed count each odometer moves
during the next ``period`` clock cycles. The counts of a step are spread by a DDA
(accumulator ``acc += |n|``; when ``acc >= P``: ``acc -= P`` and one count), which
places the k-th of ``|n|`` counts exactly ``ceil(k * P / |n|)`` cycles into the step:
the rule of :mod:`odoscope.sim.streams`, so a :class:`~odoscope.sim.streams.CountStream`
defines the emulator's waveform cycle for cycle (docs/encoder_emulator.md).

Timing (cycle c0 = the cycle in which ``steps.valid`` and ``steps.ready`` are both high,
that is the step is taken at the clock edge that ends c0):

- the step covers cycles c0+1 .. c0+P (``running`` high); its k-th count is decided in
  cycle c0 + ceil(k * P / |n|) and ``a``, ``b``, ``position`` show it from the next
  cycle (all three are registers);
- ``ready`` is high while idle and in the last cycle of a step (c0+P), and only then: a
  step offered in that last cycle is taken back to back (no gap, the DDA continues
  exactly). Without one, that boundary is an underrun: ``underruns`` counts it,
  ``running`` falls and the next valid step starts a new run;
- ``period`` is sampled with the step; a period of 0 acts as 1. A count of magnitude
  above the period is clipped to +-period (at most one count per cycle) and the step is
  counted once in ``clipped``.

Fault injection, per odometer: ``glitch`` inverts channel A for ``glitch_cycles``
cycles (0 acts as 1) from the cycle after the strobe (ignored while that odometer's
glitch runs); ``illegal`` makes that odometer's next count (decided after the strobe
cycle) move the pins by two Gray states at once, the state after it and the following
count: the following count, if in the same direction, then changes no pin (two counts
merged into the first one's cycle, :meth:`odoscope.sim.encoder.QuadratureWaveform.
with_illegal`); in the opposite direction it jumps two states back, a second illegal
transition. ``position`` counts every count either way. Ignored while one is pending.

Ref: docs/encoder_emulator.md (ports, timing rule, faults, the model and its shift);
     docs/gateware.md (the quadrature decoder it feeds, Gray sequence, A leads B forward).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Mux, Signal, signed
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from .core_interface import MAX_ODOMETERS, check_int

__all__ = ["EncoderEmulator"]

#: Width of ``position``, ``underruns`` and ``clipped``.
POSITION_WIDTH = 32
STATUS_WIDTH = 16


class EncoderEmulator(wiring.Component):
    """Parameters: ``n_odometers`` (1..16); ``count_width`` (2..16) bits of a step's signed
    count; ``period_width`` (1..32) bits of ``period``; ``glitch_width`` (1..8) bits of
    ``glitch_cycles``.

    Ports: ``steps`` (stream in, payload an array of N signed counts), ``period``,
    ``glitch`` (N strobes), ``glitch_cycles``, ``illegal`` (N strobes); ``a``, ``b``
    (N bits each, registered, Gray state 0 at reset), ``position`` (array of N signed
    32-bit counts emitted), ``running``, ``underruns``, ``clipped`` (saturating).
    Timing and faults: see the module docstring and docs/encoder_emulator.md."""

    def __init__(self, n_odometers: int = 3, *, count_width: int = 16, period_width: int = 24,
                 glitch_width: int = 4) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.count_width = check_int("count_width", count_width, 2, 16)
        self.period_width = check_int("period_width", period_width, 1, 32)
        self.glitch_width = check_int("glitch_width", glitch_width, 1, 8)
        super().__init__({
            "steps": In(stream.Signature(data.ArrayLayout(signed(count_width), n_odometers))),
            "period": In(period_width),
            "glitch": In(n_odometers),
            "glitch_cycles": In(glitch_width),
            "illegal": In(n_odometers),
            "a": Out(n_odometers),
            "b": Out(n_odometers),
            "position": Out(data.ArrayLayout(signed(POSITION_WIDTH), n_odometers)),
            "running": Out(1),
            "underruns": Out(STATUS_WIDTH),
            "clipped": Out(STATUS_WIDTH),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        pw = self.period_width

        period = Signal(pw)  # the running step's period (>= 1)
        left = Signal(pw)  # cycles of the running step left, this one included
        last = Signal()
        m.d.comb += last.eq(self.running & (left == 1))
        m.d.comb += self.steps.ready.eq(~self.running | last)
        take = Signal()
        m.d.comb += take.eq(self.steps.valid & self.steps.ready)

        new_period = Signal(pw)
        m.d.comb += new_period.eq(Mux(self.period == 0, 1, self.period))

        with m.If(take):
            m.d.sync += [self.running.eq(1), period.eq(new_period), left.eq(new_period)]
        with m.Elif(last):
            m.d.sync += self.running.eq(0)
            with m.If(self.underruns != (1 << STATUS_WIDTH) - 1):
                m.d.sync += self.underruns.eq(self.underruns + 1)
        with m.Elif(self.running):
            m.d.sync += left.eq(left - 1)

        any_clip = []
        for i in range(self.n_odometers):
            n_in = self.steps.payload[i]
            mag_in = Signal(self.count_width, name=f"mag_in{i}")
            m.d.comb += mag_in.eq(abs(n_in))
            clip = Signal(name=f"clip{i}")
            m.d.comb += clip.eq(mag_in > new_period)
            any_clip.append(clip)

            mag = Signal(self.count_width, name=f"mag{i}")  # |count| of the running step
            neg = Signal(name=f"neg{i}")
            acc = Signal(pw, name=f"acc{i}")
            total = Signal(pw + 1, name=f"total{i}")
            fire = Signal(name=f"fire{i}")  # one count decided in this cycle
            m.d.comb += [
                total.eq(acc + mag),
                fire.eq(self.running & (total >= period)),
            ]
            with m.If(self.running):
                m.d.sync += acc.eq(Mux(fire, total - period, total))
            with m.If(take):
                m.d.sync += [
                    mag.eq(Mux(clip, new_period, mag_in)),
                    neg.eq(n_in < 0),
                    acc.eq(0),
                ]

            step = Signal(signed(2), name=f"step{i}")
            m.d.comb += step.eq(Mux(neg, -1, 1))
            pos = self.position[i]
            with m.If(fire):
                m.d.sync += pos.eq(pos + step)

            # Gray state and the illegal-transition injection
            phase = Signal(2, name=f"phase{i}")
            pending = Signal(name=f"pending{i}")  # the next count jumps two states
            merged = Signal(name=f"merged{i}")  # the next count was already shown
            merged_neg = Signal(name=f"merged_neg{i}")
            phase_next = Signal(2, name=f"phase_next{i}")
            m.d.comb += phase_next.eq(phase)
            with m.If(fire & pending):
                m.d.comb += phase_next.eq(phase + 2)
                m.d.sync += [pending.eq(0), merged.eq(1), merged_neg.eq(neg)]
            with m.Elif(fire & merged):
                m.d.comb += phase_next.eq(phase + Mux(neg == merged_neg, 0, 2))
                m.d.sync += merged.eq(0)
            with m.Elif(fire):
                m.d.comb += phase_next.eq(phase + step)
            with m.If(self.illegal[i] & ~pending & ~merged):
                m.d.sync += pending.eq(1)
            m.d.sync += phase.eq(phase_next)

            # glitch on channel A
            glitch_left = Signal(self.glitch_width, name=f"glitch_left{i}")
            glitch_next = Signal(self.glitch_width, name=f"glitch_next{i}")
            with m.If(glitch_left != 0):
                m.d.comb += glitch_next.eq(glitch_left - 1)
            with m.Elif(self.glitch[i]):
                m.d.comb += glitch_next.eq(Mux(self.glitch_cycles == 0, 1, self.glitch_cycles))
            m.d.sync += glitch_left.eq(glitch_next)

            # GRAY = 00, 10, 11, 01: a = p1 ^ p0, b = p1
            m.d.sync += [
                self.a[i].eq(phase_next[1] ^ phase_next[0] ^ (glitch_next != 0)),
                self.b[i].eq(phase_next[1]),
            ]

        with m.If(take & Cat(*any_clip).any()
                  & (self.clipped != (1 << STATUS_WIDTH) - 1)):
            m.d.sync += self.clipped.eq(self.clipped + 1)
        return m
