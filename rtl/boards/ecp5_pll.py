"""The ECP5 sysCLOCK PLL with CLKOP fed back: its divider search and ``EHXPLLL``.

:func:`ecp5_pll_config` finds the dividers the way Project Trellis's ``ecppll`` does,
and :class:`Ecp5Pll` instantiates the PLL with them and with the parameters and
attributes ecppll writes::

    F_PFD = f_in / CLKI_DIV            CLKI_DIV 1..128,  F_PFD 3.125..400 MHz
    F_OUT = F_PFD * CLKFB_DIV          CLKFB_DIV 1..80,  F_OUT 3.125..400 MHz
    F_VCO = F_OUT * CLKOP_DIV          CLKOP_DIV 1..128, F_VCO 400..800 MHz

with the input 8..400 MHz. The search walks CLKI_DIV, CLKFB_DIV, CLKOP_DIV upwards and
keeps a setting when it is strictly closer to the request, or as close with the VCO
strictly closer to 600 MHz, so on a full tie the first found wins, as in ecppll.
CLKOP_CPHASE is what ecppll writes, CLKOP shifted by half its period in VCO cycles,
``trunc(0.5 / F_OUT * F_VCO)`` worked in ecppll's single-precision floats (5, not 6, for
``ecppll -i 25 -o 50``'s CLKOP_DIV 12); CLKOP_FPHASE is 0. Two differences from the
tool, both deliberate: the search is exact (rational, where ecppll's single-precision
floats can make a later setting with the same output, or a CLKOP_DIV farther from
600 MHz, look a hair closer), and the achieved output must itself be 3.125..400 MHz
(ecppll only warns about the request). A request is refused when the input or the
output is out of range or the closest setting is more than 1 % off.

Ref: Lattice TN1263, "ECP5 and ECP5-5G sysCLOCK PLL/DLL Design and Usage Guide"
     (EHXPLLL, its ports, parameters and frequency limits); Project Trellis
     libtrellis/tools/ecppll.cpp (the search, CLKOP_CPHASE, the attributes);
     docs/boards.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from amaranth.hdl import Const, Instance, Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ..core_interface import check_int

__all__ = ["Ecp5Pll", "Ecp5PllConfig", "ecp5_pll_config"]

MHZ = 1_000_000
#: Frequency limits in Hz, (low, high), both inclusive (TN1263; ecppll's *_MIN/*_MAX).
F_IN_RANGE = (8 * MHZ, 400 * MHZ)
F_PFD_RANGE = (Fraction(3_125_000), 400 * MHZ)
F_OUT_RANGE = (Fraction(3_125_000), 400 * MHZ)
F_VCO_RANGE = (400 * MHZ, 800 * MHZ)
#: The VCO frequency ecppll prefers among equally close settings.
F_VCO_PREFERRED = 600 * MHZ
CLKI_DIV_RANGE = (1, 128)
CLKFB_DIV_RANGE = (1, 80)
CLKOP_DIV_RANGE = (1, 128)


def _hz(value: Fraction) -> str:
    """``value`` for a message: whole hertz as an integer, otherwise to the millihertz."""
    return f"{value.numerator}" if value.denominator == 1 else f"{float(value):.3f}"


def _check_range(what: str, value: Fraction, limits: tuple) -> None:
    lo, hi = limits
    if not lo <= value <= hi:
        raise ValueError(f"{what} is {_hz(value)} Hz, outside {_hz(Fraction(lo))}.."
                         f"{_hz(Fraction(hi))} Hz")


def _mhz_f32(hz: Fraction | int) -> np.float32:
    return np.float32(float(Fraction(hz) / MHZ))


@dataclass(frozen=True)
class Ecp5PllConfig:
    """One ECP5 PLL setting with CLKOP fed back: the input ``f_in_hz`` and the
    ``clki_div``, ``clkfb_div``, ``clkop_div`` values ``EHXPLLL`` takes.

    Construction checks every field and every frequency against the limits of the
    module docstring (ValueError), so a config that exists is one the PLL runs. The
    frequencies are exact (:class:`~fractions.Fraction`, Hz); ``clock_hz`` is the output
    rounded to the nearest hertz (halves up).
    """

    f_in_hz: int
    clki_div: int
    clkfb_div: int
    clkop_div: int

    def __post_init__(self) -> None:
        check_int("f_in_hz", self.f_in_hz, *F_IN_RANGE)
        check_int("clki_div", self.clki_div, *CLKI_DIV_RANGE)
        check_int("clkfb_div", self.clkfb_div, *CLKFB_DIV_RANGE)
        check_int("clkop_div", self.clkop_div, *CLKOP_DIV_RANGE)
        _check_range("F_PFD = f_in_hz / clki_div", self.f_pfd_hz, F_PFD_RANGE)
        _check_range("F_OUT = F_PFD * clkfb_div", self.f_out_hz, F_OUT_RANGE)
        _check_range("F_VCO = F_OUT * clkop_div", self.f_vco_hz, F_VCO_RANGE)

    @property
    def f_pfd_hz(self) -> Fraction:
        """Phase detector frequency, ``f_in_hz / clki_div``."""
        return Fraction(self.f_in_hz, self.clki_div)

    @property
    def f_out_hz(self) -> Fraction:
        """Output (CLKOP) frequency, ``f_pfd_hz * clkfb_div``."""
        return self.f_pfd_hz * self.clkfb_div

    @property
    def f_vco_hz(self) -> Fraction:
        """VCO frequency, ``f_out_hz * clkop_div``."""
        return self.f_out_hz * self.clkop_div

    @property
    def clock_hz(self) -> int:
        """``f_out_hz`` rounded to the nearest hertz (halves up)."""
        return int(self.f_out_hz + Fraction(1, 2))

    def _f32(self) -> tuple[np.float32, np.float32]:
        """ecppll's single-precision (F_VCO, F_OUT) in MHz, worked as it works them."""
        f_pfd = _mhz_f32(self.f_in_hz) / np.float32(self.clki_div)
        f_vco = f_pfd * np.float32(self.clkfb_div) * np.float32(self.clkop_div)
        return f_vco, f_vco / np.float32(self.clkop_div)

    @property
    def clkop_cphase(self) -> int:
        """CLKOP_CPHASE as ecppll writes it: half the output period in VCO cycles,
        truncated, with ecppll's float rounding (about ``clkop_div // 2``; 5 for 12)."""
        f_vco, f_out = self._f32()
        ns_phase = np.float32(1 / (float(f_out) * 1e6) * 0.5)
        return int(float(ns_phase) * (float(f_vco) * 1e6))

    @property
    def clkop_fphase(self) -> int:
        """CLKOP_FPHASE: 0."""
        return 0

    @property
    def frequency_pin_clki(self) -> str:
        """The FREQUENCY_PIN_CLKI attribute: the input in MHz, as ecppll prints it (six
        significant digits, no trailing zeros: ``"25"``, ``"12.288"``)."""
        return f"{_mhz_f32(self.f_in_hz):.6g}"

    @property
    def frequency_pin_clkop(self) -> str:
        """The FREQUENCY_PIN_CLKOP attribute: the output in MHz, as ecppll prints it
        (``"50"``, ``"32.1429"``)."""
        return f"{self._f32()[1]:.6g}"


def ecp5_pll_config(f_in_hz: int, f_out_hz: int) -> Ecp5PllConfig:
    """The ECP5 PLL setting closest to ``f_out_hz`` from a ``f_in_hz`` reference, found
    as ecppll finds it (module docstring). ValueError when ``f_in_hz`` is not an integer
    in 8..400 MHz, ``f_out_hz`` not one in 3.125..400 MHz, or the closest setting is more
    than 1 % off ``f_out_hz``."""
    check_int("f_in_hz", f_in_hz, *F_IN_RANGE)
    check_int("f_out_hz", f_out_hz, int(F_OUT_RANGE[0]), F_OUT_RANGE[1])
    best = None  # (error, |F_VCO - 600 MHz|, clki_div, clkfb_div, clkop_div)
    for clki_div in range(CLKI_DIV_RANGE[0], CLKI_DIV_RANGE[1] + 1):
        f_pfd = Fraction(f_in_hz, clki_div)
        if not F_PFD_RANGE[0] <= f_pfd <= F_PFD_RANGE[1]:
            continue
        for clkfb_div in range(CLKFB_DIV_RANGE[0], CLKFB_DIV_RANGE[1] + 1):
            f_out = f_pfd * clkfb_div
            if not F_OUT_RANGE[0] <= f_out <= F_OUT_RANGE[1]:
                continue
            # The error does not depend on CLKOP_DIV: of the CLKOP_DIV that put the VCO in
            # range, ecppll ends on the first one closest to 600 MHz. Those are the two
            # either side of 600 MHz / F_OUT, clamped into range.
            lo = max(CLKOP_DIV_RANGE[0], -(-F_VCO_RANGE[0] // f_out))
            hi = min(CLKOP_DIV_RANGE[1], F_VCO_RANGE[1] // f_out)
            if lo > hi:
                continue
            below = int(F_VCO_PREFERRED // f_out)
            candidates = sorted({min(max(below, lo), hi), min(max(below + 1, lo), hi)})
            clkop_div = min(candidates, key=lambda d: abs(f_out * d - F_VCO_PREFERRED))
            error = abs(f_out - f_out_hz)
            distance = abs(f_out * clkop_div - F_VCO_PREFERRED)
            if best is None or error < best[0] or (error == best[0] and distance < best[1]):
                best = (error, distance, clki_div, clkfb_div, clkop_div)
    # Every input in range has a setting: CLKI_DIV 1 puts F_PFD in range, and some
    # CLKOP_DIV 1..128 puts any F_OUT of 3.125..400 MHz in 400..800 MHz.
    assert best is not None
    error, _, clki_div, clkfb_div, clkop_div = best
    config = Ecp5PllConfig(f_in_hz, clki_div, clkfb_div, clkop_div)
    if error * 100 > f_out_hz:
        raise ValueError(f"the ECP5 PLL cannot make {f_out_hz} Hz from {f_in_hz} Hz within "
                         f"1 % (the closest is {_hz(config.f_out_hz)} Hz)")
    return config


class Ecp5Pll(wiring.Component):
    """``EHXPLLL`` set to ``config``, CLKOP fed back to CLKFB (FEEDBK_PATH ``"CLKOP"``),
    with the parameters and attributes ecppll writes: PLLRST_ENA, INTFB_WAKE,
    STDBY_ENABLE and DPHASE_SOURCE ``"DISABLED"``, OUTDIVIDER_MUXA..D ``"DIVA"``..
    ``"DIVD"``, CLKOP_ENABLE ``"ENABLED"``, the three dividers, CLKOP_CPHASE and
    CLKOP_FPHASE; attributes FREQUENCY_PIN_CLKI and FREQUENCY_PIN_CLKOP (MHz),
    ICP_CURRENT ``"12"``, LPF_RESISTOR ``"8"``, MFG_ENABLE_FILTEROPAMP ``"1"``,
    MFG_GMCREF_SEL ``"2"``. RST, STDBY, PHASESEL0/1, PHASEDIR, PHASESTEP, PHASELOADREG,
    PLLWAKESYNC and ENCLKOP are tied low (the dynamic phase inputs are unused with
    DPHASE_SOURCE disabled).

    Ports: ``clk_in`` (``In(1)``: the board oscillator, already a clock signal, into
    CLKI); ``clk_out`` (``Out(1)``: CLKOP); ``locked`` (``Out(1)``: LOCK, asynchronous).
    """

    def __init__(self, config: Ecp5PllConfig) -> None:
        if not isinstance(config, Ecp5PllConfig):
            raise ValueError(f"config must be an Ecp5PllConfig, not {config!r}")
        self.config = config
        super().__init__({"clk_in": In(1), "clk_out": Out(1), "locked": Out(1)})

    def elaborate(self, platform) -> Module:
        c = self.config
        low = Const(0, 1)
        m = Module()
        m.submodules.pll = Instance(
            "EHXPLLL",
            a_FREQUENCY_PIN_CLKI=c.frequency_pin_clki,
            a_FREQUENCY_PIN_CLKOP=c.frequency_pin_clkop,
            a_ICP_CURRENT="12",
            a_LPF_RESISTOR="8",
            a_MFG_ENABLE_FILTEROPAMP="1",
            a_MFG_GMCREF_SEL="2",
            p_PLLRST_ENA="DISABLED",
            p_INTFB_WAKE="DISABLED",
            p_STDBY_ENABLE="DISABLED",
            p_DPHASE_SOURCE="DISABLED",
            p_OUTDIVIDER_MUXA="DIVA",
            p_OUTDIVIDER_MUXB="DIVB",
            p_OUTDIVIDER_MUXC="DIVC",
            p_OUTDIVIDER_MUXD="DIVD",
            p_CLKI_DIV=c.clki_div,
            p_CLKOP_ENABLE="ENABLED",
            p_CLKOP_DIV=c.clkop_div,
            p_CLKOP_CPHASE=c.clkop_cphase,
            p_CLKOP_FPHASE=c.clkop_fphase,
            p_FEEDBK_PATH="CLKOP",
            p_CLKFB_DIV=c.clkfb_div,
            i_RST=low,
            i_STDBY=low,
            i_CLKI=self.clk_in,
            o_CLKOP=self.clk_out,
            i_CLKFB=self.clk_out,
            i_PHASESEL0=low,
            i_PHASESEL1=low,
            i_PHASEDIR=low,
            i_PHASESTEP=low,
            i_PHASELOADREG=low,
            i_PLLWAKESYNC=low,
            i_ENCLKOP=low,
            o_LOCK=self.locked,
        )
        return m
