"""cocotb bus model: a :class:`~odoscope.sim.nand.NandChip` on a controller's NAND pins.

:class:`NandModel` watches the controller's outputs ``{prefix}{sep}ce_n``, ``cle``,
``ale``, ``we_n``, ``re_n``, ``wp_n``, ``io_o`` and ``io_oe`` (the
:class:`~odoscope.rtl.nand_interface.NandPins` signature; an Amaranth top flattens it
as ``nand__io_o``, a hand-written one may say ``nand_io_o``: ``sep`` picks, or is found)
and drives ``{prefix}{sep}io_i`` and ``{prefix}{sep}rb_n``.

It wakes at every change of those pins (``signal.value_change``) and at the instants
the chip's outputs change by themselves (data valid tREA after RE# low, R/B# low tWB
after the edge, ready, end of the output hold: :meth:`NandChip.next_event_ns`), lets the
time step settle (``ReadWrite``), calls :meth:`NandChip.step` with the simulator time in
ns and the pins (IO as ``io_o`` when ``io_oe`` is high, else not driven), and writes the
chip's byte to ``io_i``, or a seeded random byte when the chip does not drive valid data
there, and R/B# to ``rb_n``. A timing or protocol error of the chip (bus contention
included: the controller driving IO while the chip does) ends the cocotb test with the
chip's message.

Ref: ONFI 1.0 (asynchronous interface: pins, R/B#, IO direction).
"""

from __future__ import annotations

from typing import Any

import cocotb
import numpy as np
from cocotb.simtime import get_sim_time
from cocotb.triggers import First, ReadWrite, Timer

from .nand import NandChip, NandError

__all__ = ["CONTROLLER_PINS", "NandModel"]

#: The controller's outputs the model watches, by their name in the pin signature.
CONTROLLER_PINS = ("ce_n", "cle", "ale", "we_n", "re_n", "wp_n", "io_o", "io_oe")
#: Idle levels used while a pin is not 0/1 yet (X/Z before the design's reset).
_IDLE = {"ce_n": 1, "cle": 0, "ale": 0, "we_n": 1, "re_n": 1, "wp_n": 0, "io_o": 0,
         "io_oe": 0}


def _find(dut: Any, prefix: str, sep: str | None, name: str) -> Any:
    for s in ((sep,) if sep is not None else ("__", "_")):
        handle = getattr(dut, f"{prefix}{s}{name}", None)
        if handle is not None:
            return handle
    tried = " or ".join(f"{prefix}{s}{name}" for s in ((sep,) if sep is not None
                                                         else ("__", "_")))
    raise AttributeError(f"{dut._name} has no signal {tried}")


class NandModel:
    """``chip`` on the pins ``{prefix}{sep}<pin>`` of ``dut``; starts itself (a cocotb
    task) unless ``start`` is False (then ``await model.run()`` or :meth:`start`).

    ``sep`` None tries ``__`` then ``_``. ``seed`` drives the random bytes read from an
    undriven bus. :attr:`error` holds the chip's error, if any: with ``fail_test`` (the
    default) it also ends the cocotb test; without, the model only records it and stops
    (for tests that expect a violation and check its message).
    """

    def __init__(self, dut: Any, prefix: str, chip: NandChip, *, sep: str | None = None,
                 seed: int = 0, start: bool = True, fail_test: bool = True) -> None:
        self.fail_test = fail_test
        self.dut = dut
        self.chip = chip
        self.pins = {name: _find(dut, prefix, sep, name) for name in CONTROLLER_PINS}
        self.io_i = _find(dut, prefix, sep, "io_i")
        self.rb_n = _find(dut, prefix, sep, "rb_n")
        self.rng = np.random.default_rng(seed)
        self.error: NandError | None = None
        self.steps = 0
        self.task = None
        if start:
            self.start()

    def start(self) -> None:
        """Run :meth:`run` as a cocotb task (ends the test if the chip raises)."""
        if self.task is None:
            self.task = cocotb.start_soon(self.run())

    def stop(self) -> None:
        """Stop watching the pins."""
        if self.task is not None:
            self.task.cancel()
            self.task = None

    def power_cut(self) -> None:
        """Cut the chip's power now (see :meth:`NandChip.power_cut`); R/B# goes low."""
        self.chip.power_cut(get_sim_time("ns"))
        self.update()

    def _level(self, name: str) -> int:
        value = self.pins[name].value
        try:
            return int(value)
        except ValueError:  # X or Z: not driven yet
            return _IDLE[name]

    def update(self) -> None:
        """Step the chip with the pins as they are now and drive its outputs."""
        t = get_sim_time("ns")
        level = {name: self._level(name) for name in CONTROLLER_PINS}
        io = level["io_o"] & 0xFF if level["io_oe"] else None
        try:
            out, rb_n = self.chip.step(t, level["ce_n"], level["cle"], level["ale"],
                                       level["we_n"], level["re_n"], level["wp_n"], io)
        except NandError as e:
            self.error = e
            self.dut._log.error("NAND model: %s", e)
            raise
        self.steps += 1
        self.io_i.value = out if out is not None else int(self.rng.integers(256))
        self.rb_n.value = rb_n

    async def run(self) -> None:
        """Watch the pins until cancelled."""
        watched = [self.pins[name].value_change for name in CONTROLLER_PINS]
        try:
            self.update()
            while True:
                now = get_sim_time("ns")
                nxt = self.chip.next_event_ns(now)
                triggers = list(watched)
                if nxt is not None:
                    triggers.append(Timer(max(nxt - now, 1e-3), "ns", round_mode="ceil"))
                await First(*triggers)
                await ReadWrite()
                self.update()
        except NandError:
            if self.fail_test:
                raise
