"""The iCE40 sysCLOCK PLL fed from a clock pin: its divider search and ``SB_PLL40_PAD``.

:func:`ice40_pll_config` finds the dividers the way IceStorm's ``icepll`` does with
SIMPLE feedback, and :class:`Ice40Pll` instantiates the PLL with them::

    F_PFD = f_in / (DIVR + 1)          DIVR 0..15,   F_PFD 10..133 MHz
    F_VCO = F_PFD * (DIVF + 1)         DIVF 0..127,  F_VCO 533..1066 MHz
    F_OUT = F_VCO / 2**DIVQ            DIVQ 1..6,    F_OUT 16..275 MHz

with the input 10..133 MHz and FILTER_RANGE from F_PFD (icepll's table: 1 below 17 MHz,
2 below 26, 3 below 44, 4 below 66, 5 below 101, else 6). The search walks DIVR, DIVF,
DIVQ upwards and keeps a setting only when it is strictly closer to the request, so on a
tie the first found (lowest DIVR, then DIVF, then DIVQ) wins, as icepll means it. Two
differences from the tool, both deliberate: the arithmetic is exact (rational, where
icepll's doubles can make a later DIVR look a hair closer when two settings give the
same output), and the achieved output must itself be 16..275 MHz (icepll checks only the
request, so ``icepll -i 12 -o 275`` gives 276 MHz; here that request is refused, 270 MHz
being 1.8 % off). A request is refused when the input or the output is out of range or
the closest setting is more than 1 % off.

Ref: Lattice TN1251, "iCE40 sysCLOCK PLL Design and Usage Guide" (SB_PLL40_PAD, its
     ports and parameters, the frequency limits); IceStorm icepll/icepll.cc (the search
     and the FILTER_RANGE table); docs/boards.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from amaranth.hdl import Const, Instance, IOValue, Module
from amaranth.lib import io, wiring
from amaranth.lib.wiring import Out

from ..core_interface import check_int

__all__ = ["Ice40Pll", "Ice40PllConfig", "filter_range_for", "ice40_pll_config"]

MHZ = 1_000_000
#: Frequency limits in Hz, (low, high), both inclusive (TN1251; icepll's limit_* values).
F_IN_RANGE = (10 * MHZ, 133 * MHZ)
F_PFD_RANGE = (10 * MHZ, 133 * MHZ)
F_VCO_RANGE = (533 * MHZ, 1066 * MHZ)
F_OUT_RANGE = (16 * MHZ, 275 * MHZ)
#: Divider ranges (SIMPLE feedback: DIVF has all 7 bits).
DIVR_RANGE = (0, 15)
DIVF_RANGE = (0, 127)
DIVQ_RANGE = (1, 6)
#: icepll's FILTER_RANGE table: (F_PFD below this many Hz, FILTER_RANGE); 6 above them all.
FILTER_TABLE = ((17 * MHZ, 1), (26 * MHZ, 2), (44 * MHZ, 3), (66 * MHZ, 4), (101 * MHZ, 5))


def filter_range_for(f_pfd_hz: Fraction | int) -> int:
    """The FILTER_RANGE icepll writes for a phase detector frequency of ``f_pfd_hz``."""
    for below, value in FILTER_TABLE:
        if f_pfd_hz < below:
            return value
    return 6


def _hz(value: Fraction) -> str:
    """``value`` for a message: whole hertz as an integer, otherwise to the millihertz."""
    return f"{value.numerator}" if value.denominator == 1 else f"{float(value):.3f}"


def _check_range(what: str, value: Fraction, limits: tuple[int, int]) -> None:
    lo, hi = limits
    if not lo <= value <= hi:
        raise ValueError(f"{what} is {_hz(value)} Hz, outside {lo}..{hi} Hz")


@dataclass(frozen=True)
class Ice40PllConfig:
    """One iCE40 PLL setting (SIMPLE feedback): the input ``f_in_hz`` and the
    ``divr``, ``divf``, ``divq``, ``filter_range`` values ``SB_PLL40_PAD`` takes.

    Construction checks every field and every frequency against the limits of the
    module docstring (ValueError), and ``filter_range`` against icepll's table, so a
    config that exists is one the PLL runs. The frequencies are exact
    (:class:`~fractions.Fraction`, Hz); ``clock_hz`` is the output rounded to the nearest
    hertz (halves up), the figure the logger's baud and timing counts are built for.
    """

    f_in_hz: int
    divr: int
    divf: int
    divq: int
    filter_range: int

    def __post_init__(self) -> None:
        check_int("f_in_hz", self.f_in_hz, *F_IN_RANGE)
        check_int("divr", self.divr, *DIVR_RANGE)
        check_int("divf", self.divf, *DIVF_RANGE)
        check_int("divq", self.divq, *DIVQ_RANGE)
        _check_range("F_PFD = f_in_hz / (divr + 1)", self.f_pfd_hz, F_PFD_RANGE)
        _check_range("F_VCO = F_PFD * (divf + 1)", self.f_vco_hz, F_VCO_RANGE)
        _check_range("F_OUT = F_VCO / 2**divq", self.f_out_hz, F_OUT_RANGE)
        expected = filter_range_for(self.f_pfd_hz)
        if isinstance(self.filter_range, bool) or self.filter_range != expected:
            raise ValueError(f"filter_range for a {_hz(self.f_pfd_hz)} Hz F_PFD is {expected} "
                             f"(icepll's table), not {self.filter_range!r}")

    @property
    def f_pfd_hz(self) -> Fraction:
        """Phase detector frequency, ``f_in_hz / (divr + 1)``."""
        return Fraction(self.f_in_hz, self.divr + 1)

    @property
    def f_vco_hz(self) -> Fraction:
        """VCO frequency, ``f_pfd_hz * (divf + 1)``."""
        return self.f_pfd_hz * (self.divf + 1)

    @property
    def f_out_hz(self) -> Fraction:
        """Output frequency, ``f_vco_hz / 2**divq``."""
        return self.f_vco_hz / 2**self.divq

    @property
    def clock_hz(self) -> int:
        """``f_out_hz`` rounded to the nearest hertz (halves up)."""
        return int(self.f_out_hz + Fraction(1, 2))


def ice40_pll_config(f_in_hz: int, f_out_hz: int) -> Ice40PllConfig:
    """The iCE40 PLL setting closest to ``f_out_hz`` from a ``f_in_hz`` reference, found
    as icepll finds it (module docstring). ValueError when ``f_in_hz`` is not an integer
    in 10..133 MHz, ``f_out_hz`` not one in 16..275 MHz, or the closest setting is more
    than 1 % off ``f_out_hz``."""
    check_int("f_in_hz", f_in_hz, *F_IN_RANGE)
    check_int("f_out_hz", f_out_hz, *F_OUT_RANGE)
    best = None  # (error, divr, divf, divq)
    for divr in range(DIVR_RANGE[0], DIVR_RANGE[1] + 1):
        f_pfd = Fraction(f_in_hz, divr + 1)
        if not F_PFD_RANGE[0] <= f_pfd <= F_PFD_RANGE[1]:
            continue
        for divf in range(DIVF_RANGE[0], DIVF_RANGE[1] + 1):
            f_vco = f_pfd * (divf + 1)
            if not F_VCO_RANGE[0] <= f_vco <= F_VCO_RANGE[1]:
                continue
            for divq in range(DIVQ_RANGE[0], DIVQ_RANGE[1] + 1):
                f_out = f_vco / 2**divq
                if not F_OUT_RANGE[0] <= f_out <= F_OUT_RANGE[1]:
                    continue
                error = abs(f_out - f_out_hz)
                if best is None or error < best[0]:
                    best = (error, divr, divf, divq)
    # Every input in range has a setting: DIVR 0 puts F_PFD in range, DIVF 127 takes it
    # past 533 MHz, and the six DIVQ spread one VCO octave over 8.3..533 MHz.
    assert best is not None
    error, divr, divf, divq = best
    config = Ice40PllConfig(f_in_hz, divr, divf, divq,
                            filter_range_for(Fraction(f_in_hz, divr + 1)))
    if error * 100 > f_out_hz:
        raise ValueError(f"the iCE40 PLL cannot make {f_out_hz} Hz from {f_in_hz} Hz within "
                         f"1 % (the closest is {_hz(config.f_out_hz)} Hz)")
    return config


class Ice40Pll(wiring.Component):
    """``SB_PLL40_PAD`` set to ``config``: the PLL driven straight from a clock pin.

    The reference is the package pin itself (``PACKAGEPIN``), so it takes no clock
    signal: it takes the pin's IO port, as ``pad=`` here or by setting ``.pad`` before
    elaboration. The port is what ``platform.request("clk12", dir="-")`` returns (a
    1-bit, non-inverted :class:`amaranth.lib.io.SingleEndedPort`), or a 1-bit
    :class:`amaranth.hdl.IOValue` such as an :class:`~amaranth.hdl.IOPort`. The pin
    then feeds only the PLL (TN1251: an ``SB_PLL40_PAD`` pin is not also an input).

    FEEDBACK_PATH is SIMPLE, RESETB is tied high and BYPASS low. Elaborating without a
    pad is a ValueError.

    Ports: ``clk_out`` (``Out(1)``: PLLOUTGLOBAL, the output on a global clock net);
    ``locked`` (``Out(1)``: LOCK, asynchronous to everything).
    """

    def __init__(self, config: Ice40PllConfig, *, pad=None) -> None:
        if not isinstance(config, Ice40PllConfig):
            raise ValueError(f"config must be an Ice40PllConfig, not {config!r}")
        self.config = config
        self._pad = None
        if pad is not None:
            self.pad = pad
        super().__init__({"clk_out": Out(1), "locked": Out(1)})

    @property
    def pad(self):
        """The reference pin's IO value (``None`` until set)."""
        return self._pad

    @pad.setter
    def pad(self, port) -> None:
        if isinstance(port, io.SingleEndedPort):
            if any(port.invert):
                raise ValueError("pad must not be inverted: SB_PLL40_PAD takes the pin as "
                                 "it is")
            if port.direction is io.Direction.Output:
                raise ValueError("pad must be an input or bidirectional port, not an "
                                 "output")
            value = port.io
        elif isinstance(port, IOValue):
            value = port
        else:
            raise ValueError(f"pad must be a 1-bit amaranth.lib.io.SingleEndedPort or "
                             f"IOValue (platform.request(..., dir=\"-\")), not {port!r}")
        if len(value) != 1:
            raise ValueError(f"pad must be 1 bit wide, not {len(value)}")
        self._pad = value

    def elaborate(self, platform) -> Module:
        if self._pad is None:
            raise ValueError("Ice40Pll has no pad: pass pad= or set .pad to the reference "
                             "clock pin's port before elaboration")
        c = self.config
        m = Module()
        m.submodules.pll = Instance(
            "SB_PLL40_PAD",
            p_FEEDBACK_PATH="SIMPLE",
            p_DIVR=Const(c.divr, 4),
            p_DIVF=Const(c.divf, 7),
            p_DIVQ=Const(c.divq, 3),
            p_FILTER_RANGE=Const(c.filter_range, 3),
            io_PACKAGEPIN=self._pad,
            i_RESETB=Const(1, 1),
            i_BYPASS=Const(0, 1),
            o_PLLOUTGLOBAL=self.clk_out,
            o_LOCK=self.locked,
        )
        return m
