# Ref: docs/system.md (the full-system simulation: wrapper, harness, engine).
"""``odoscope_system``: the whole logger (:class:`~odoscope.rtl.top.Top`) with its
encoder inputs driven by an :class:`~odoscope.rtl.encoder_emulator.EncoderEmulator`,
for the full-system simulation.

The wrapper adds no logic of its own: the top's pins (all but ``odo_a``/``odo_b``) are
its pins; the emulator's step stream, period and fault strobes are inputs; two probes
are outputs, read by the engine to build the golden model's stimulus:

- ``armed``: the sampling core's armed flag (cycle 0 of a session is the cycle it rises);
- ``imu_sample_valid`` / ``imu_sample_payload``: the IMU receiver's sample beat into the
  core (the packets the records can hold, in the core's cycle).

Flat Verilog ports (docs/system.md): ``clk``, ``rst``, the top's ``imu_*``, ``uart_*``,
``nand_*`` and ``status_led`` pins, ``steps_valid``, ``steps_ready``,
``steps_payload[16*N-1:0]`` (odometer i's signed count in bits 16i..16i+15),
``steps_period[23:0]``, ``enc_glitch[N-1:0]``, ``enc_illegal[N-1:0]``, ``armed``,
``imu_sample_valid``, ``imu_sample_payload``.
"""

from __future__ import annotations

from amaranth.back import verilog
from amaranth.hdl import ClockDomain, Module, ResetInserter, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ..rtl.encoder_emulator import EncoderEmulator
from ..rtl.layout import imu_struct
from ..rtl.top import PINS, Top

__all__ = ["COUNT_WIDTH", "PERIOD_WIDTH", "SystemUnderTest", "system_verilog"]

#: Bits of one odometer's signed count in ``steps_payload``.
COUNT_WIDTH = 16
#: Bits of ``steps_period``.
PERIOD_WIDTH = 24


class SystemUnderTest(wiring.Component):
    """``Top(n_odometers, **top_options)`` with an encoder emulator on its encoder pins.
    ``glitch_cycles`` (1..15): the length of every injected glitch (a glitch shorter
    than the decoder's filter is rejected by it: no count, no error).
    ``registered_reset`` (default True): ``rst`` reaches the parts through a register
    (see :meth:`elaborate`); False: the parts' domain is the usual one with ``rst`` as
    its reset input (for the benchmark that measures the difference)."""

    def __init__(self, n_odometers: int = 3, *, glitch_cycles: int = 2,
                 registered_reset: bool = True, **top_options) -> None:
        if not isinstance(registered_reset, bool):
            raise ValueError(f"registered_reset must be True or False, not "
                             f"{registered_reset!r}")
        self.registered_reset = registered_reset
        self.top = Top(n_odometers, **top_options)
        self.emulator = EncoderEmulator(n_odometers, count_width=COUNT_WIDTH,
                                        period_width=PERIOD_WIDTH, glitch_width=4)
        if isinstance(glitch_cycles, bool) or not isinstance(glitch_cycles, int) or \
                not 1 <= glitch_cycles <= 15:
            raise ValueError(f"glitch_cycles must be an integer in 1..15, not "
                             f"{glitch_cycles!r}")
        self.glitch_cycles = glitch_cycles
        n = n_odometers
        members = {"clk": In(1), "rst": In(1, init=1)} if registered_reset else {}
        for name, member in self.top.signature.members.items():
            if name not in ("odo_a", "odo_b"):
                members[name] = member.flow(member.shape, init=member.init)
        members.update({
            "steps_valid": In(1), "steps_ready": Out(1),
            "steps_payload": In(COUNT_WIDTH * n), "steps_period": In(PERIOD_WIDTH),
            "enc_glitch": In(n), "enc_illegal": In(n),
            "armed": Out(1),
            "imu_sample_valid": Out(1), "imu_sample_payload": Out(imu_struct().size),
        })
        super().__init__(members)

    def elaborate(self, platform) -> Module:
        m = Module()
        # The clock domain is the wrapper's own, without a reset input: ``rst`` is taken
        # through a register (one clock later) and given to the parts as a synchronous
        # reset. So no combinational logic depends on a top-level input but the pins'
        # own: a Verilated model evaluates its input logic at every eval, and with the
        # reset an input that was the whole next-state logic of the design.
        top, emu = self.top, self.emulator
        if self.registered_reset:
            m.domains.sync = domain = ClockDomain("sync", reset_less=True)
            rst = Signal(init=1)
            m.d.comb += domain.clk.eq(self.clk)
            m.d.sync += rst.eq(self.rst)
            m.submodules.top = ResetInserter(rst)(top)
            m.submodules.encoders = ResetInserter(rst)(emu)
        else:
            m.submodules.top = top
            m.submodules.encoders = emu
        for name in self.signature.members:
            if name in PINS:
                if PINS[name][0] == "input":
                    m.d.comb += getattr(top, name).eq(getattr(self, name))
                else:
                    m.d.comb += getattr(self, name).eq(getattr(top, name))
        m.d.comb += [
            top.odo_a.eq(emu.a), top.odo_b.eq(emu.b),
            emu.steps.valid.eq(self.steps_valid), self.steps_ready.eq(emu.steps.ready),
            emu.steps.payload.as_value().eq(self.steps_payload),
            emu.period.eq(self.steps_period),
            emu.glitch.eq(self.enc_glitch), emu.glitch_cycles.eq(self.glitch_cycles),
            emu.illegal.eq(self.enc_illegal),
            self.armed.eq(top.recorder.status.core.armed),
            self.imu_sample_valid.eq(top.imu.samples.valid),
            self.imu_sample_payload.eq(top.imu.samples.payload.as_value()),
        ]
        return m


def system_verilog(n_odometers: int = 3, **options) -> tuple[str, SystemUnderTest]:
    """Verilog text of a :class:`SystemUnderTest` (module ``odoscope_system``)."""
    system = SystemUnderTest(n_odometers, **options)
    return verilog.convert(system, name="odoscope_system", emit_src=False), system
