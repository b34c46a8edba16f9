"""The ECP5 PLL: ecp5_pll_config against published ecppll output and, when it is
installed, against ecppll itself (yowasp-ecppll); against an independent brute force
over every divider set; every refusal's message; Ecp5Pll's EHXPLLL in RTLIL and
Verilog with every parameter and attribute ecppll writes."""

from __future__ import annotations

import re
import subprocess
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from amaranth.back import rtlil, verilog
from amaranth.hdl import ClockDomain, Elaboratable, Module, Shape, Signal
from hypothesis import given, settings
from hypothesis import strategies as st
from test_rtl_boards_ice40_pll import refused_beyond_one_percent, rtlil_cell, tool

from odoscope.rtl.boards.ecp5_pll import Ecp5Pll, Ecp5PllConfig, ecp5_pll_config

MHZ = 1_000_000

# (f_in, f_out requested, CLKI_DIV, CLKFB_DIV, CLKOP_DIV, CLKOP_CPHASE, FREQUENCY_PIN_CLKI,
# FREQUENCY_PIN_CLKOP) as ecppll wrote them in public ECP5 designs: ecppll -i 25 -o 50 in
# several ULX3S / Colorlight designs (one quoting ecppll 1.4-88-g2d12005's output with
# its CLKOP_CPHASE 5); olofk/serv servant/ecp5_evn_pll.v ("ecppll -n ecp5_evn_pll -i 12
# -o 16"); projf/projf-explore lib/clock/ulx3s/clock_720p.sv (--clkin 25 --clkout0
# 302.325, the primary output's dividers and phase). None is the 1 % example below.
PUBLISHED = [
    (25 * MHZ, 50 * MHZ, 1, 2, 12, 5, "25", "50"),
    (12 * MHZ, 16 * MHZ, 3, 4, 37, 18, "12", "16"),
    (25 * MHZ, 302_325_000, 6, 73, 2, 0, "25", "304.167"),
]


@pytest.mark.parametrize("f_in, f_out, clki, clkfb, clkop, cphase, pin_clki, pin_clkop",
                         PUBLISHED)
def test_published_ecppll_results(f_in, f_out, clki, clkfb, clkop, cphase, pin_clki,
                                  pin_clkop):
    config = ecp5_pll_config(f_in, f_out)
    assert (config.clki_div, config.clkfb_div, config.clkop_div) == (clki, clkfb, clkop)
    assert config.clkop_cphase == cphase
    assert config.clkop_fphase == 0
    assert (config.frequency_pin_clki, config.frequency_pin_clkop) == (pin_clki, pin_clkop)
    assert config.f_out_hz == Fraction(f_in, clki) * clkfb


def test_ulx3s_50_mhz_frequencies():
    """ecppll -i 25 -o 50 prints 50 MHz out, VCO 600."""
    config = ecp5_pll_config(25 * MHZ, 50 * MHZ)
    assert (config.f_pfd_hz, config.f_out_hz, config.f_vco_hz, config.clock_hz) == (
        25 * MHZ, 50 * MHZ, 600 * MHZ, 50 * MHZ)
    assert all(isinstance(f, Fraction) for f in
               (config.f_pfd_hz, config.f_vco_hz, config.f_out_hz))


def test_published_32_5_mhz_is_more_than_1_percent_off():
    """ecppll -i 25 -o 32.5 gives CLKI_DIV 7, CLKFB_DIV 9, CLKOP_DIV 19, CLKOP_CPHASE 9
    (25 MHz x 9 / 7 = 32.142857 MHz, quoted in a ULX3S design): 1.1 % off, refused here."""
    message = ("the ECP5 PLL cannot make 32500000 Hz from 25000000 Hz within 1 % "
               "(the closest is 32142857.143 Hz)")
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        ecp5_pll_config(25 * MHZ, 32_500_000)
    theirs = Ecp5PllConfig(25 * MHZ, 7, 9, 19)
    assert theirs.clkop_cphase == 9
    assert theirs.f_out_hz == Fraction(225 * MHZ, 7)
    assert theirs.clock_hz == 32_142_857


def test_clock_hz_rounds_halves_up():
    # 25 MHz + 1 Hz, / 2 x 1: 12 500 000.5 Hz; + 3 Hz: 12 500 001.5 Hz.
    assert Ecp5PllConfig(25_000_001, 2, 1, 40).clock_hz == 12_500_001
    assert Ecp5PllConfig(25_000_003, 2, 1, 40).clock_hz == 12_500_002
    assert Ecp5PllConfig(25_000_001, 2, 1, 40).f_out_hz == Fraction(25_000_001, 2)


# --- refusals ------------------------------------------------------------------------


@pytest.mark.parametrize("f_in, f_out, message", [
    (7_999_999, 50 * MHZ, "f_in_hz must be an integer in 8000000..400000000, not 7999999"),
    (400_000_001, 50 * MHZ,
     "f_in_hz must be an integer in 8000000..400000000, not 400000001"),
    (25e6, 50 * MHZ, "f_in_hz must be an integer in 8000000..400000000, not 25000000.0"),
    (False, 50 * MHZ, "f_in_hz must be an integer in 8000000..400000000, not False"),
    (25 * MHZ, 3_124_999, "f_out_hz must be an integer in 3125000..400000000, not 3124999"),
    (25 * MHZ, 400_000_001,
     "f_out_hz must be an integer in 3125000..400000000, not 400000001"),
    (25 * MHZ, None, "f_out_hz must be an integer in 3125000..400000000, not None"),
    # 8 MHz in: F_PFD is 8 or 4 MHz (CLKI_DIV 1 or 2; 3 gives 2.67 < 3.125), so the
    # outputs are multiples of 4 MHz, and 3.5 MHz is 14 % from the closest, 4 MHz.
    (8 * MHZ, 3_500_000, "the ECP5 PLL cannot make 3500000 Hz from 8000000 Hz within 1 % "
                         "(the closest is 4000000 Hz)"),
])
def test_config_refusals(f_in, f_out, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        ecp5_pll_config(f_in, f_out)


def test_one_percent_is_accepted():
    # 8 MHz in, the outputs multiples of 4 MHz: 4 MHz is 1 % under 4 040 404.04 Hz.
    assert ecp5_pll_config(8 * MHZ, 4_040_404).f_out_hz == 4 * MHZ
    with pytest.raises(ValueError, match="within 1 %"):
        ecp5_pll_config(8 * MHZ, 4_040_405)


@pytest.mark.parametrize("fields, message", [
    ((7 * MHZ, 1, 2, 12), "f_in_hz must be an integer in 8000000..400000000, not 7000000"),
    ((25 * MHZ, 0, 2, 12), "clki_div must be an integer in 1..128, not 0"),
    ((25 * MHZ, 129, 2, 12), "clki_div must be an integer in 1..128, not 129"),
    ((25 * MHZ, 1, 0, 12), "clkfb_div must be an integer in 1..80, not 0"),
    ((25 * MHZ, 1, 81, 12), "clkfb_div must be an integer in 1..80, not 81"),
    ((25 * MHZ, 1, 2, 129), "clkop_div must be an integer in 1..128, not 129"),
    ((25 * MHZ, 1, 2, "12"), "clkop_div must be an integer in 1..128, not '12'"),
    ((25 * MHZ, 9, 18, 12),
     "F_PFD = f_in_hz / clki_div is 2777777.778 Hz, outside 3125000..400000000 Hz"),
    ((400 * MHZ, 1, 2, 1),
     "F_OUT = F_PFD * clkfb_div is 800000000 Hz, outside 3125000..400000000 Hz"),
    ((25 * MHZ, 1, 2, 7),
     "F_VCO = F_OUT * clkop_div is 350000000 Hz, outside 400000000..800000000 Hz"),
    ((25 * MHZ, 1, 2, 17),
     "F_VCO = F_OUT * clkop_div is 850000000 Hz, outside 400000000..800000000 Hz"),
])
def test_config_field_refusals(fields, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        Ecp5PllConfig(*fields)


def test_config_is_frozen():
    config = ecp5_pll_config(25 * MHZ, 50 * MHZ)
    with pytest.raises(AttributeError):
        config.clkop_div = 1


# --- the search against a brute force ------------------------------------------------

D, FB, OP = (a.ravel().astype(np.int64) for a in np.meshgrid(
    np.arange(1, 129), np.arange(1, 81), np.arange(1, 129), indexing="ij"))


def brute_force(f_in: int, f_out: int):
    """Every legal (CLKI_DIV, CLKFB_DIV, CLKOP_DIV) for ``f_in`` by TN1263's limits, in
    ecppll's loop order; the closest output, then the VCO closest to 600 MHz, then the
    first: integer arithmetic, nothing from the module."""
    num = f_in * FB  # F_OUT = num / D, F_VCO = num * OP / D
    legal = ((3_125_000 * D <= f_in) & (f_in <= 400 * MHZ * D)
             & (3_125_000 * D <= num) & (num <= 400 * MHZ * D)
             & (400 * MHZ * D <= num * OP) & (num * OP <= 800 * MHZ * D))
    idx = np.flatnonzero(legal)
    approx = np.abs(num[idx] - f_out * D[idx]) / D[idx]
    near = idx[approx <= approx.min() * (1 + 1e-9) + 1e-6]
    error = {int(i): abs(Fraction(int(num[i]), int(D[i])) - f_out) for i in near}
    best = min(error.values())
    tied = [i for i, e in error.items() if e == best]
    vco = {i: abs(Fraction(int(num[i] * OP[i]), int(D[i])) - 600 * MHZ) for i in tied}
    nearest = min(vco.values())
    first = min(i for i in tied if vco[i] == nearest)  # meshgrid order = loop order
    return (int(D[first]), int(FB[first]), int(OP[first])), best, Fraction(
        int(num[first]), int(D[first]))


def check_against_brute_force(f_in: int, f_out: int) -> None:
    (clki, clkfb, clkop), best_error, best_out = brute_force(f_in, f_out)
    if refused_beyond_one_percent("ECP5", ecp5_pll_config, f_in, f_out, best_error,
                                  best_out):
        return
    config = ecp5_pll_config(f_in, f_out)
    assert (config.clki_div, config.clkfb_div, config.clkop_div) == (clki, clkfb, clkop)
    assert abs(config.f_out_hz - f_out) == best_error
    # Every rule, checked here from the dividers alone.
    f_pfd = Fraction(f_in, clki)
    out = f_pfd * clkfb
    f_vco = out * clkop
    assert 1 <= clki <= 128 and 1 <= clkfb <= 80 and 1 <= clkop <= 128
    assert 3_125_000 <= f_pfd <= 400 * MHZ
    assert 3_125_000 <= out <= 400 * MHZ
    assert 400 * MHZ <= f_vco <= 800 * MHZ
    assert (config.f_pfd_hz, config.f_out_hz, config.f_vco_hz) == (f_pfd, out, f_vco)
    assert config.clock_hz == int(out + Fraction(1, 2))
    assert abs(out - f_out) * 100 <= f_out
    # ecppll's phase is about half the output period in VCO cycles.
    assert clkop // 2 - 1 <= config.clkop_cphase <= clkop // 2


@settings(max_examples=30, deadline=None)
@given(st.integers(8 * MHZ, 400 * MHZ), st.integers(3_125_000, 400 * MHZ))
def test_search_is_the_brute_force_closest(f_in, f_out):
    check_against_brute_force(f_in, f_out)


@pytest.mark.parametrize("f_in, f_out", [
    (8 * MHZ, 3_125_000), (8 * MHZ, 400 * MHZ), (400 * MHZ, 3_125_000),
    (400 * MHZ, 400 * MHZ), (25 * MHZ, 123_456_789), (12 * MHZ, 48 * MHZ),
    (100 * MHZ, 400 * MHZ), (45 * MHZ, 30 * MHZ),
])
def test_search_at_the_edges(f_in, f_out):
    check_against_brute_force(f_in, f_out)


# --- against ecppll itself -----------------------------------------------------------

ECPPLL = tool("yowasp-ecppll")


def run_ecppll(f_in: int, f_out: int, cwd: Path):
    subprocess.run([ECPPLL, "-i", f"{f_in / MHZ:.6f}", "-o", f"{f_out / MHZ:.6f}",
                    "-f", "pll.v"], capture_output=True, text=True, check=True, cwd=cwd)
    text = (cwd / "pll.v").read_text()
    divs = tuple(int(re.search(rf"\.{k}\((\d+)\)", text).group(1))
                 for k in ("CLKI_DIV", "CLKFB_DIV", "CLKOP_DIV", "CLKOP_CPHASE"))
    pins = tuple(re.search(rf'\(\* FREQUENCY_PIN_{k}="([^"]*)" \*\)', text).group(1)
                 for k in ("CLKI", "CLKOP"))
    return divs, pins


@pytest.mark.skipif(ECPPLL is None, reason="yowasp-ecppll is not installed")
def test_against_ecppll(tmp_path):
    """ecppll on a grid: ours is exactly as close, with the VCO at least as near 600
    MHz (ecppll's floats can pick a later equal setting, or a CLKOP_DIV farther off);
    for ecppll's own dividers our CLKOP_CPHASE and FREQUENCY_PIN strings are the ones it
    wrote; a request it meets only more than 1 % off is refused here."""
    rng = np.random.default_rng(1263)
    pairs = [(f_in, f_out) for f_in in (8 * MHZ, 12 * MHZ, 25 * MHZ)
             for f_out in (10 * MHZ, 66_666_667, 250 * MHZ)]
    pairs += [(int(rng.integers(8 * MHZ, 400 * MHZ)), int(rng.integers(4 * MHZ, 395 * MHZ)))
              for _ in range(11)]
    agreed = 0
    for f_in, f_out in pairs:
        (clki, clkfb, clkop, cphase), (pin_clki, pin_clkop) = run_ecppll(f_in, f_out, tmp_path)
        theirs = Ecp5PllConfig(f_in, clki, clkfb, clkop)
        assert theirs.clkop_cphase == cphase, (f_in, f_out)
        assert (theirs.frequency_pin_clki, theirs.frequency_pin_clkop) == (
            pin_clki, pin_clkop), (f_in, f_out)
        error = abs(theirs.f_out_hz - f_out)
        if error * 100 > f_out:
            with pytest.raises(ValueError):
                ecp5_pll_config(f_in, f_out)
            continue
        ours = ecp5_pll_config(f_in, f_out)
        assert abs(ours.f_out_hz - f_out) == error, (f_in, f_out)
        assert abs(ours.f_vco_hz - 600 * MHZ) <= abs(theirs.f_vco_hz - 600 * MHZ)
        agreed += ours == theirs
    assert agreed >= len(pairs) // 2


# --- the component -------------------------------------------------------------------


class Blinky(Elaboratable):
    """A counter clocked by the PLL from ``clk``, its top bit and the lock on ``led``."""

    def __init__(self, pll: Ecp5Pll) -> None:
        self.pll = pll
        self.clk = Signal()
        self.led = Signal()

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.pll = self.pll
        m.d.comb += self.pll.clk_in.eq(self.clk)
        m.domains.sync = cd = ClockDomain()
        m.d.comb += cd.clk.eq(self.pll.clk_out)
        count = Signal(4)
        m.d.sync += count.eq(count + 1)
        m.d.comb += self.led.eq(count[-1] & self.pll.locked)
        return m


@pytest.mark.parametrize("f_in, f_out, clki, clkfb, clkop, cphase, pin_clki, pin_clkop",
                         PUBLISHED)
def test_instance_parameters_and_attributes(f_in, f_out, clki, clkfb, clkop, cphase,
                                            pin_clki, pin_clkop):
    top = Blinky(Ecp5Pll(ecp5_pll_config(f_in, f_out)))
    cell = rtlil_cell(rtlil.convert(top, ports=[top.clk, top.led]), "EHXPLLL")
    assert cell["parameters"] == {
        "PLLRST_ENA": '"DISABLED"',
        "INTFB_WAKE": '"DISABLED"',
        "STDBY_ENABLE": '"DISABLED"',
        "DPHASE_SOURCE": '"DISABLED"',
        "OUTDIVIDER_MUXA": '"DIVA"',
        "OUTDIVIDER_MUXB": '"DIVB"',
        "OUTDIVIDER_MUXC": '"DIVC"',
        "OUTDIVIDER_MUXD": '"DIVD"',
        "CLKI_DIV": str(clki),
        "CLKOP_ENABLE": '"ENABLED"',
        "CLKOP_DIV": str(clkop),
        "CLKOP_CPHASE": str(cphase),
        "CLKOP_FPHASE": "0",
        "FEEDBK_PATH": '"CLKOP"',
        "CLKFB_DIV": str(clkfb),
    }
    attributes = {k: v for k, v in cell["attributes"].items() if k != "src"}
    assert attributes == {
        "FREQUENCY_PIN_CLKI": f'"{pin_clki}"',
        "FREQUENCY_PIN_CLKOP": f'"{pin_clkop}"',
        "ICP_CURRENT": '"12"',
        "LPF_RESISTOR": '"8"',
        "MFG_ENABLE_FILTEROPAMP": '"1"',
        "MFG_GMCREF_SEL": '"2"',
    }
    low = {name: "1'0" for name in ("RST", "STDBY", "PHASESEL0", "PHASESEL1", "PHASEDIR",
                                     "PHASESTEP", "PHASELOADREG", "PLLWAKESYNC", "ENCLKOP")}
    assert cell["connections"] == {
        **low, "CLKI": "\\clk_in [0]", "CLKOP": "\\clk_out", "CLKFB": "\\clk_out [0]",
        "LOCK": "\\locked"}


def test_verilog_has_the_primitive():
    top = Blinky(Ecp5Pll(ecp5_pll_config(25 * MHZ, 50 * MHZ)))
    text = verilog.convert(top, ports=[top.clk, top.led])
    start = text.index("EHXPLLL #(")
    head = text[text.rindex("wire locked;", 0, start):start]  # the instance's attributes
    inst = text[start:text.index(");", start) + 2]
    for expected in ('(* FREQUENCY_PIN_CLKI = "25" *)', '(* FREQUENCY_PIN_CLKOP = "50" *)',
                     '(* ICP_CURRENT = "12" *)', '(* LPF_RESISTOR = "8" *)',
                     '(* MFG_ENABLE_FILTEROPAMP = "1" *)', '(* MFG_GMCREF_SEL = "2" *)'):
        assert expected in head, expected
    for expected in (".CLKI_DIV(32'd1)", ".CLKFB_DIV(32'd2)", ".CLKOP_DIV(32'd12)",
                     ".CLKOP_CPHASE(32'd5)", ".CLKOP_FPHASE(32'd0)", '.FEEDBK_PATH("CLKOP")',
                     ".CLKFB(clk_out)", ".CLKOP(clk_out)", ".CLKI(clk_in)", ".LOCK(locked)"):
        assert expected in inst, expected


def test_ports():
    pll = Ecp5Pll(ecp5_pll_config(25 * MHZ, 50 * MHZ))
    members = pll.signature.members
    assert list(members.keys()) == ["clk_in", "clk_out", "locked"]
    assert [members[k].flow.name for k in members] == ["In", "Out", "Out"]
    assert all(Shape.cast(members[k].shape).width == 1 for k in members)


def test_component_refusals(refused):
    refused(lambda: Ecp5Pll((1, 2, 12)), "config must be an Ecp5PllConfig, not (1, 2, 12)")
