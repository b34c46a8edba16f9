"""Control and status signatures of the sampling core, and the parameter checks its
components share.

- :class:`CoreControlSignature`: what a controller (the command link, a testbench)
  drives into :class:`~odoscope.rtl.core.SamplingCore`: the ``arm`` and ``stop`` strobes
  and the session configuration. The core takes it as ``control: In(...)``.
- :class:`CoreStatusSignature`: what the core reports: ``armed``, ``busy``, the
  session's counters and the QEP error flags and counts. The core has it as
  ``status: Out(...)``; a reader takes it as ``In(...)``.

Both are parameterised by the core's parameters, so a controller built for one core
connects to it with ``wiring.connect`` only when the widths agree. In Verilog the
members are ``control__arm``, ``status__busy``, ... (docs/gateware.md).
"""

from __future__ import annotations

from amaranth.lib import data, wiring
from amaranth.lib.wiring import Out

from odoscope.host.format import MAX_ODOMETERS

__all__ = ["MAX_ODOMETERS", "CoreControlSignature", "CoreStatusSignature", "check_int"]

#: Width of the session counters (sample_count, overflow_count, records_written): the
#: record's 32-bit sample index.
COUNTER_WIDTH = 32


def check_int(name: str, value, lo: int, hi: int) -> int:
    """``value`` if it is an integer (not a bool) in ``lo..hi``, else ValueError
    ``"<name> must be an integer in lo..hi, not <value>"``."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, not {value!r}")
    return value


class CoreControlSignature(wiring.Signature):
    """The control port, from the controller's side (``Out`` is what it drives).

    - ``arm``, ``stop``: strobes (one clock);
    - ``sd`` (``short_width - 1`` bits), ``enable_mask`` (N bits): latched at arm;
    - ``filter_cycles`` (``filter_width`` bits), ``imu_timeout`` (``timeout_width`` bits):
      used as they are, in every clock.
    """

    def __init__(self, n_odometers: int, *, short_width: int = 20, filter_width: int = 8,
                 timeout_width: int = 24) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.short_width = check_int("short_width", short_width, 2, 32)
        self.filter_width = check_int("filter_width", filter_width, 1, 16)
        self.timeout_width = check_int("timeout_width", timeout_width, 1, 32)
        super().__init__({
            "arm": Out(1),
            "stop": Out(1),
            "sd": Out(short_width - 1),
            "enable_mask": Out(n_odometers),
            "filter_cycles": Out(filter_width),
            "imu_timeout": Out(timeout_width),
        })

    def _params(self) -> tuple[int, ...]:
        return (self.n_odometers, self.short_width, self.filter_width, self.timeout_width)

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other._params() == self._params()

    def __hash__(self) -> int:
        return hash((type(self), self._params()))

    def __repr__(self) -> str:
        return (f"CoreControlSignature({self.n_odometers}, short_width={self.short_width}, "
                f"filter_width={self.filter_width}, timeout_width={self.timeout_width})")


class CoreStatusSignature(wiring.Signature):
    """The status port, from the core's side (``Out`` is what the core drives).

    - ``armed``: a session is running;
    - ``busy``: records of the session, or its end beat, are still on their way out;
      ``arm`` is refused while it is high;
    - ``sample_count``, ``overflow_count``, ``records_written``: 32-bit session counters;
    - ``qep_error_flags`` (N bits, sticky) and ``qep_error_counts`` (N saturating
      counters of ``error_width`` bits, odometer i in bits ``i*error_width`` up): the
      session's illegal transitions, cleared at arm, frozen after stop.
    """

    def __init__(self, n_odometers: int, *, error_width: int = 16) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.error_width = check_int("error_width", error_width, 1, 32)
        super().__init__({
            "armed": Out(1),
            "busy": Out(1),
            "sample_count": Out(COUNTER_WIDTH),
            "overflow_count": Out(COUNTER_WIDTH),
            "records_written": Out(COUNTER_WIDTH),
            "qep_error_flags": Out(n_odometers),
            "qep_error_counts": Out(data.ArrayLayout(error_width, n_odometers)),
        })

    def _params(self) -> tuple[int, ...]:
        return (self.n_odometers, self.error_width)

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other._params() == self._params()

    def __hash__(self) -> int:
        return hash((type(self), self._params()))

    def __repr__(self) -> str:
        return f"CoreStatusSignature({self.n_odometers}, error_width={self.error_width})"
