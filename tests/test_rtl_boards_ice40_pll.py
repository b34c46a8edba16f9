"""The iCE40 PLL: ice40_pll_config against published icepll output and, when it is
installed, against icepll itself (yowasp-icepll); against an independent brute force
over every divider set; every refusal's message; Ice40Pll's SB_PLL40_PAD in RTLIL, on
its own and through a real board platform's pin."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from amaranth.back import rtlil, verilog
from amaranth.hdl import ClockDomain, Elaboratable, IOPort, Module, Signal
from amaranth.lib import io
from hypothesis import given, settings
from hypothesis import strategies as st

from odoscope.rtl.boards.ice40_pll import (
    Ice40Pll,
    Ice40PllConfig,
    filter_range_for,
    ice40_pll_config,
)

MHZ = 1_000_000

# (f_in, f_out requested, DIVR, DIVF, DIVQ, FILTER_RANGE, achieved) as icepll printed them
# in public iCE40 designs: the icepll comments of iCEBreaker UART designs (-i 12 -o 50)
# and of an icestick README (-i 12 -o 100); a VGA design's (-i 12 -o 25.175); a PLL
# wrapper's list of runs (-i 12 -o 60, -o 200); wieker/electrolyser
# fpga/phase_dsp/const_tx/ipll.v (-i 48 -o 60, 100, 150); sylefeb/Silice
# projects/common/fomu_clk_25.v (48 -> 25); theo-brown/f-of-e-tools
# verilog/hardware/processor/pll_config.v (96 -> 20); kbob/icebreaker-candy
# munch-gamma/foo.v (12 -> 30); an SD-card design's comment (icepll -i 100 -o 50).
PUBLISHED = [
    (12_000_000, 50_000_000, 0, 66, 4, 1, Fraction(50_250_000)),
    (12_000_000, 100_000_000, 0, 66, 3, 1, Fraction(100_500_000)),
    (12_000_000, 25_175_000, 0, 66, 5, 1, Fraction(25_125_000)),
    (12_000_000, 60_000_000, 0, 79, 4, 1, Fraction(60_000_000)),
    (12_000_000, 200_000_000, 0, 66, 2, 1, Fraction(201_000_000)),
    (12_000_000, 30_000_000, 0, 79, 5, 1, Fraction(30_000_000)),
    (48_000_000, 60_000_000, 0, 19, 4, 4, Fraction(60_000_000)),
    (48_000_000, 100_000_000, 2, 49, 3, 1, Fraction(100_000_000)),
    (48_000_000, 150_000_000, 1, 24, 2, 2, Fraction(150_000_000)),
    (48_000_000, 25_000_000, 2, 49, 5, 1, Fraction(25_000_000)),
    (96_000_000, 20_000_000, 2, 19, 5, 3, Fraction(20_000_000)),
    (100_000_000, 50_000_000, 0, 7, 4, 5, Fraction(50_000_000)),
]


@pytest.mark.parametrize("f_in, f_out, divr, divf, divq, filter_range, achieved", PUBLISHED)
def test_published_icepll_results(f_in, f_out, divr, divf, divq, filter_range, achieved):
    config = ice40_pll_config(f_in, f_out)
    assert (config.divr, config.divf, config.divq, config.filter_range) == (
        divr, divf, divq, filter_range)
    assert config.f_in_hz == f_in
    assert config.f_out_hz == achieved
    assert config.clock_hz == int(achieved)


def test_icebreaker_50_mhz_frequencies():
    """icepll -i 12 -o 50 prints F_PFD 12.000, F_VCO 804.000, F_PLLOUT 50.250 MHz."""
    config = ice40_pll_config(12 * MHZ, 50 * MHZ)
    assert (config.f_pfd_hz, config.f_vco_hz, config.f_out_hz) == (
        12 * MHZ, 804 * MHZ, Fraction(50_250_000))
    assert all(isinstance(f, Fraction) for f in
               (config.f_pfd_hz, config.f_vco_hz, config.f_out_hz))


def test_clock_hz_rounds_halves_up():
    # (12 MHz + k) x 67 / 16 = 50.25 MHz + 67 k / 16 Hz.
    assert Ice40PllConfig(12_000_001, 0, 66, 4, 1).clock_hz == 50_250_004  # .1875
    assert Ice40PllConfig(12_000_002, 0, 66, 4, 1).clock_hz == 50_250_008  # .375
    assert Ice40PllConfig(12_000_003, 0, 66, 4, 1).clock_hz == 50_250_013  # .5625
    # k = 24: 50 250 100.5 Hz exactly, rounded up (round() would give the even 50 250 100).
    half = Ice40PllConfig(12_000_024, 0, 66, 4, 1)
    assert half.f_out_hz == Fraction(100_500_201, 2)
    assert half.clock_hz == 50_250_101


def test_icepll_overshoot_of_the_output_limit_is_refused():
    """icepll -i 12 -o 275 prints 276 MHz (DIVR 0, DIVF 45, DIVQ 1), over TN1251's 275 MHz
    output limit; here the achieved output must be in range too, and the best in range,
    12 MHz x 45 / 2 = 270 MHz, is 1.8 % off."""
    with pytest.raises(ValueError, match=re.escape(
            "the iCE40 PLL cannot make 275000000 Hz from 12000000 Hz within 1 % "
            "(the closest is 270000000 Hz)")):
        ice40_pll_config(12 * MHZ, 275 * MHZ)
    with pytest.raises(ValueError, match=re.escape(
            "F_OUT = F_VCO / 2**divq is 276000000 Hz, outside 16000000..275000000 Hz")):
        Ice40PllConfig(12 * MHZ, 0, 45, 1, 1)


# --- refusals ------------------------------------------------------------------------


@pytest.mark.parametrize("f_in, f_out, message", [
    (9_999_999, 50 * MHZ, "f_in_hz must be an integer in 10000000..133000000, not 9999999"),
    (133_000_001, 50 * MHZ,
     "f_in_hz must be an integer in 10000000..133000000, not 133000001"),
    (12e6, 50 * MHZ, "f_in_hz must be an integer in 10000000..133000000, not 12000000.0"),
    (True, 50 * MHZ, "f_in_hz must be an integer in 10000000..133000000, not True"),
    (12 * MHZ, 15_999_999,
     "f_out_hz must be an integer in 16000000..275000000, not 15999999"),
    (12 * MHZ, 275_000_001,
     "f_out_hz must be an integer in 16000000..275000000, not 275000001"),
    (12 * MHZ, "50", "f_out_hz must be an integer in 16000000..275000000, not '50'"),
    # 16 MHz in: outputs 16 MHz x (DIVF + 1) / 2**DIVQ; near 43.459 MHz the closest is
    # 16 x 43 / 16 = 43 MHz, 1.06 % off (icepll prints DIVR 0, DIVF 42, DIVQ 4).
    (16 * MHZ, 43_459_000, "the iCE40 PLL cannot make 43459000 Hz from 16000000 Hz within "
                           "1 % (the closest is 43000000 Hz)"),
])
def test_config_refusals(f_in, f_out, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        ice40_pll_config(f_in, f_out)


def test_one_percent_is_accepted():
    # 16 x 43 / 16 = 43 MHz is exactly 1 % under 43 434 343.43..; 1 % of 43 434 344 Hz is
    # 434 343.44 Hz and 43 434 344 - 43 000 000 = 434 344 Hz: just over.
    assert ice40_pll_config(16 * MHZ, 43_434_343).f_out_hz == 43 * MHZ
    with pytest.raises(ValueError, match="within 1 %"):
        ice40_pll_config(16 * MHZ, 43_434_344)


@pytest.mark.parametrize("fields, message", [
    ((9 * MHZ, 0, 66, 4, 1), "f_in_hz must be an integer in 10000000..133000000, not 9000000"),
    ((12 * MHZ, 16, 66, 4, 1), "divr must be an integer in 0..15, not 16"),
    ((12 * MHZ, -1, 66, 4, 1), "divr must be an integer in 0..15, not -1"),
    ((12 * MHZ, 0, 128, 4, 1), "divf must be an integer in 0..127, not 128"),
    ((12 * MHZ, 0, 66, 0, 1), "divq must be an integer in 1..6, not 0"),
    ((12 * MHZ, 0, 66, 7, 1), "divq must be an integer in 1..6, not 7"),
    ((12 * MHZ, 0, 66.0, 4, 1), "divf must be an integer in 0..127, not 66.0"),
    ((12 * MHZ, 1, 66, 4, 1),
     "F_PFD = f_in_hz / (divr + 1) is 6000000 Hz, outside 10000000..133000000 Hz"),
    ((12 * MHZ, 0, 43, 4, 1),
     "F_VCO = F_PFD * (divf + 1) is 528000000 Hz, outside 533000000..1066000000 Hz"),
    ((12 * MHZ, 0, 89, 4, 1),
     "F_VCO = F_PFD * (divf + 1) is 1080000000 Hz, outside 533000000..1066000000 Hz"),
    ((25 * MHZ, 0, 31, 6, 2),
     "F_OUT = F_VCO / 2**divq is 12500000 Hz, outside 16000000..275000000 Hz"),
    ((12 * MHZ, 0, 66, 4, 2), "filter_range for a 12000000 Hz F_PFD is 1 (icepll's table), "
                              "not 2"),
    ((12 * MHZ, 0, 66, 4, True), "filter_range for a 12000000 Hz F_PFD is 1 (icepll's "
                                 "table), not True"),
    ((40 * MHZ, 2, 59, 4, 2), "filter_range for a 13333333.333 Hz F_PFD is 1 (icepll's "
                              "table), not 2"),
])
def test_config_field_refusals(fields, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        Ice40PllConfig(*fields)


def test_config_with_a_fractional_pfd():
    # 40 MHz / 3 x 60 = 800 MHz, / 16 = 50 MHz: legal, the F_PFD a fraction.
    config = Ice40PllConfig(40 * MHZ, 2, 59, 4, 1)
    assert config.f_pfd_hz == Fraction(40 * MHZ, 3)
    assert (config.f_vco_hz, config.f_out_hz, config.clock_hz) == (
        800 * MHZ, 50 * MHZ, 50 * MHZ)


def test_config_is_frozen():
    config = ice40_pll_config(12 * MHZ, 50 * MHZ)
    with pytest.raises(AttributeError):
        config.divf = 1


# icepll.cc's table, written out here from its source: FILTER_RANGE 1 below 17 MHz,
# 2 below 26, 3 below 44, 4 below 66, 5 below 101, else 6.
@pytest.mark.parametrize("f_pfd, expected", [
    (10 * MHZ, 1), (16_999_999, 1), (17 * MHZ, 2), (25_999_999, 2), (26 * MHZ, 3),
    (Fraction(44 * MHZ) - Fraction(1, 3), 3), (44 * MHZ, 4), (65_999_999, 4), (66 * MHZ, 5),
    (100_999_999, 5), (101 * MHZ, 6), (133 * MHZ, 6),
])
def test_filter_range_table(f_pfd, expected):
    assert filter_range_for(f_pfd) == expected


# --- the search against a brute force ------------------------------------------------


def brute_force(f_in: int, f_out: int):
    """Every legal (DIVR, DIVF, DIVQ) for ``f_in`` by TN1251's limits, in icepll's loop
    order, and the exact error of each: integer arithmetic, nothing from the module."""
    r, f, q = np.meshgrid(np.arange(16), np.arange(128), np.arange(1, 7), indexing="ij")
    r, f, q = r.ravel().astype(np.int64), f.ravel().astype(np.int64), q.ravel()
    div = (r + 1) * (np.int64(1) << q.astype(np.int64))
    num = f_in * (f + 1)  # F_OUT = num / div, F_VCO = num / (r + 1)
    legal = ((10 * MHZ * (r + 1) <= f_in) & (f_in <= 133 * MHZ * (r + 1))
             & (533 * MHZ * (r + 1) <= num) & (num <= 1066 * MHZ * (r + 1))
             & (16 * MHZ * div <= num) & (num <= 275 * MHZ * div))
    idx = np.flatnonzero(legal)
    approx = np.abs(num[idx] - f_out * div[idx]) / div[idx]
    near = idx[approx <= approx.min() * (1 + 1e-9) + 1e-6]
    exact = {int(i): abs(Fraction(int(num[i]), int(div[i])) - f_out) for i in near}
    best = min(exact.values())
    first = min(i for i, e in exact.items() if e == best)  # meshgrid order = loop order
    return (int(r[first]), int(f[first]), int(q[first])), best, Fraction(
        int(num[first]), int(div[first]))


def refused_beyond_one_percent(family: str, search, f_in: int, f_out: int,
                               best_error: Fraction, best_out: Fraction) -> bool:
    """True (after checking ``search``'s exact refusal) when the brute force's closest
    output is more than 1 % off ``f_out``; False when the search must succeed."""
    if best_error * 100 <= f_out:
        return False
    closest = (f"{best_out.numerator}" if best_out.denominator == 1
               else f"{float(best_out):.3f}")
    message = (f"the {family} PLL cannot make {f_out} Hz from {f_in} Hz within 1 % "
               f"(the closest is {closest} Hz)")
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        search(f_in, f_out)
    return True


def check_against_brute_force(f_in: int, f_out: int) -> None:
    (divr, divf, divq), best_error, best_out = brute_force(f_in, f_out)
    if refused_beyond_one_percent("iCE40", ice40_pll_config, f_in, f_out, best_error,
                                  best_out):
        return
    config = ice40_pll_config(f_in, f_out)
    # The closest there is, and the first of the closest in icepll's order.
    assert (config.divr, config.divf, config.divq) == (divr, divf, divq)
    assert abs(config.f_out_hz - f_out) == best_error
    # Every rule, checked here from the dividers alone.
    f_pfd = Fraction(f_in, divr + 1)
    f_vco = f_pfd * (divf + 1)
    out = f_vco / 2**divq
    assert 0 <= divr <= 15 and 0 <= divf <= 127 and 1 <= divq <= 6
    assert 10 * MHZ <= f_pfd <= 133 * MHZ
    assert 533 * MHZ <= f_vco <= 1066 * MHZ
    assert 16 * MHZ <= out <= 275 * MHZ
    assert (config.f_pfd_hz, config.f_vco_hz, config.f_out_hz) == (f_pfd, f_vco, out)
    assert config.clock_hz == int(out + Fraction(1, 2))
    assert abs(out - f_out) * 100 <= f_out


@settings(max_examples=60, deadline=None)
@given(st.integers(10 * MHZ, 133 * MHZ), st.integers(16 * MHZ, 275 * MHZ))
def test_search_is_the_brute_force_closest(f_in, f_out):
    check_against_brute_force(f_in, f_out)


@pytest.mark.parametrize("f_in", [10 * MHZ, 12 * MHZ, 12_288_000, 48 * MHZ, 133 * MHZ])
@pytest.mark.parametrize("f_out", [16 * MHZ, 50 * MHZ, 123_456_789, 275 * MHZ])
def test_search_at_the_edges(f_in, f_out):
    check_against_brute_force(f_in, f_out)


# --- against icepll itself -----------------------------------------------------------


def tool(name: str) -> str | None:
    """The yowasp build of an IceStorm / Trellis tool next to this Python, or on PATH."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name)


ICEPLL = tool("yowasp-icepll")


def run_icepll(f_in: int, f_out: int, cwd: Path) -> tuple[int, int, int, int]:
    out = subprocess.run([ICEPLL, "-i", f"{f_in / MHZ:.6f}", "-o", f"{f_out / MHZ:.6f}"],
                         capture_output=True, text=True, check=True, cwd=cwd).stdout
    return tuple(int(re.search(rf"^{k}:\s+(\d+)", out, re.M).group(1))
                 for k in ("DIVR", "DIVF", "DIVQ", "FILTER_RANGE"))


@pytest.mark.skipif(ICEPLL is None, reason="yowasp-icepll is not installed")
def test_against_icepll(tmp_path):
    """icepll's dividers on a grid: ours are exactly as close (icepll's doubles can pick
    a later DIVR giving the same output; ours is the first); its FILTER_RANGE is our
    table's for its F_PFD, every row of the table seen; a request it meets only more than
    1 % off (or over 275 MHz) is refused here."""
    rng = np.random.default_rng(1251)
    # Either side of each edge of the table: requests icepll meets with DIVR 0, so F_PFD
    # is the input; ...
    pairs = [(edge + step, f_out) for edge, f_out in (
        (17 * MHZ, 126_250_000), (26 * MHZ, 126_250_000), (44 * MHZ, 126_250_000),
        (66 * MHZ, 132 * MHZ), (101 * MHZ, 126_250_000)) for step in (-1, 0)]
    pairs += [(120 * MHZ, 150 * MHZ), (133 * MHZ, 200 * MHZ)]
    # ... a grid ...
    pairs += [(f_in, f_out) for f_in in (10 * MHZ, 12 * MHZ, 27 * MHZ, 48 * MHZ, 80 * MHZ)
              for f_out in (20 * MHZ, 66_666_667, 150 * MHZ)]
    # ... and anywhere.
    pairs += [(int(rng.integers(10 * MHZ, 133 * MHZ)), int(rng.integers(17 * MHZ, 270 * MHZ)))
              for _ in range(10)]
    ranges = set()
    for f_in, f_out in pairs:
        divr, divf, divq, filter_range = run_icepll(f_in, f_out, tmp_path)
        f_pfd = Fraction(f_in, divr + 1)
        theirs = f_pfd * (divf + 1) / 2**divq
        assert filter_range_for(f_pfd) == filter_range, (f_in, f_out)
        ranges.add(filter_range)
        if theirs > 275 * MHZ:  # past the output limit: ours is in range, and no closer
            try:
                ours = ice40_pll_config(f_in, f_out)
            except ValueError:
                continue
            assert abs(ours.f_out_hz - f_out) >= abs(theirs - f_out)
            continue
        if abs(theirs - f_out) * 100 > f_out:
            with pytest.raises(ValueError):
                ice40_pll_config(f_in, f_out)
            continue
        ours = ice40_pll_config(f_in, f_out)
        assert abs(ours.f_out_hz - f_out) == abs(theirs - f_out), (f_in, f_out)
        assert ours.divr <= divr, (f_in, f_out)
        if (ours.divr, ours.divf, ours.divq) == (divr, divf, divq):
            assert ours.filter_range == filter_range
    assert ranges == {1, 2, 3, 4, 5, 6}


# --- the component -------------------------------------------------------------------


def rtlil_cell(text: str, kind: str) -> dict:
    """The one cell of type ``kind`` in RTLIL ``text``: its ``attributes``,
    ``parameters`` (values as RTLIL writes them) and ``connections``."""
    cells, pending, cell = [], {}, None
    for line in text.splitlines():
        words = line.split(None, 2)
        if not words:
            continue
        if cell is None:
            if words[0] == "attribute":
                pending[words[1].lstrip("\\")] = words[2]
            elif words[0] == "cell" and words[1] == f"\\{kind}":
                cell = {"attributes": pending, "parameters": {}, "connections": {}}
            else:
                pending = {}
            continue
        if words[0] == "parameter":
            name, value = words[1], words[2]
            if name in ("signed", "real"):
                name, value = value.split(None, 1)
            cell["parameters"][name.lstrip("\\")] = value
        elif words[0] == "connect":
            cell["connections"][words[1].lstrip("\\")] = words[2]
        elif words[0] == "end":
            cells.append(cell)
            cell, pending = None, {}
    assert len(cells) == 1, f"{len(cells)} {kind} cells"
    return cells[0]


class Blinky(Elaboratable):
    """A counter clocked by the PLL, its top bit and the lock on ``led``."""

    def __init__(self, pll: Ice40Pll) -> None:
        self.pll = pll
        self.led = Signal()

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.pll = self.pll
        m.domains.sync = cd = ClockDomain()
        m.d.comb += cd.clk.eq(self.pll.clk_out)
        count = Signal(4)
        m.d.sync += count.eq(count + 1)
        m.d.comb += self.led.eq(count[-1] & self.pll.locked)
        return m


def sb_pll40_pad(config: Ice40PllConfig, **kwargs) -> dict:
    pad = IOPort(1, name="clk12")
    pll = Ice40Pll(config, pad=pad, **kwargs)
    top = Blinky(pll)
    return rtlil_cell(rtlil.convert(top, ports=[top.led]), "SB_PLL40_PAD")


def bits(value: int, width: int) -> str:
    return f"{width}'{value:0{width}b}"


@pytest.mark.parametrize("f_in, f_out, divr, divf, divq, filter_range, achieved",
                         PUBLISHED[:1] + PUBLISHED[6:9] + PUBLISHED[-1:])
def test_instance_parameters(f_in, f_out, divr, divf, divq, filter_range, achieved):
    cell = sb_pll40_pad(ice40_pll_config(f_in, f_out))
    assert cell["parameters"] == {
        "FEEDBACK_PATH": '"SIMPLE"',
        "DIVR": bits(divr, 4),
        "DIVF": bits(divf, 7),
        "DIVQ": bits(divq, 3),
        "FILTER_RANGE": bits(filter_range, 3),
    }
    assert cell["connections"] == {
        "PACKAGEPIN": "\\clk12 [0]",
        "RESETB": "1'1",
        "BYPASS": "1'0",
        "PLLOUTGLOBAL": "\\clk_out",
        "LOCK": "\\locked",
    }


def test_verilog_has_the_primitive():
    pll = Ice40Pll(ice40_pll_config(12 * MHZ, 50 * MHZ), pad=IOPort(1, name="clk12"))
    top = Blinky(pll)
    text = verilog.convert(top, ports=[top.led])
    inst = text[text.index("SB_PLL40_PAD #("):]
    inst = inst[:inst.index(");") + 2]
    for expected in ('.FEEDBACK_PATH("SIMPLE")', ".DIVR(4'h0)", ".DIVF(7'h42)",
                     ".DIVQ(3'h4)", ".FILTER_RANGE(3'h1)", ".RESETB(1'h1)", ".BYPASS(1'h0)",
                     ".PACKAGEPIN(clk12)", ".PLLOUTGLOBAL(", ".LOCK("):
        assert expected in inst, expected
    # The counter runs on the PLL's output.
    out = re.search(r"\.PLLOUTGLOBAL\(([^)]+)\)", inst).group(1).strip()
    assert out == "clk_out"


def test_pad_as_attribute_and_as_library_port():
    config = ice40_pll_config(12 * MHZ, 50 * MHZ)
    pll = Ice40Pll(config)
    assert pll.pad is None
    port = io.SingleEndedPort(IOPort(1, name="clk12"), direction="i")
    pll.pad = port
    assert pll.pad is port.io
    top = Blinky(pll)
    cell = rtlil_cell(rtlil.convert(top, ports=[top.led]), "SB_PLL40_PAD")
    assert cell["connections"]["PACKAGEPIN"] == "\\clk12 [0]"
    assert list(pll.signature.members.keys()) == ["clk_out", "locked"]
    assert pll.signature.members["clk_out"].flow.name == "Out"
    assert pll.signature.members["locked"].flow.name == "Out"


def test_pad_from_a_board_platform():
    """What platform.request("clk12", dir="-") gives on an iCEBreaker, through the
    platform's own flow: the PLL's PACKAGEPIN is the top-level port on pin 35."""
    icebreaker = pytest.importorskip("amaranth_boards.icebreaker")

    class OnBoard(Elaboratable):
        def elaborate(self, platform):
            m = Module()
            pll = Ice40Pll(ice40_pll_config(12 * MHZ, 50 * MHZ))
            pll.pad = platform.request("clk12", dir="-")
            m.submodules.blinky = blinky = Blinky(pll)
            m.submodules.led = led = io.Buffer("o", platform.request("led", 0, dir="-"))
            m.d.comb += led.o.eq(blinky.led)
            return m

    plan = icebreaker.ICEBreakerPlatform().prepare(OnBoard())
    cell = rtlil_cell(plan.files["top.il"], "SB_PLL40_PAD")
    assert cell["connections"]["PACKAGEPIN"] == "\\clk12_0__io [0]"
    assert "set_io clk12_0__io 35" in plan.files["top.pcf"]


def test_component_refusals(refused, unused):
    config = ice40_pll_config(12 * MHZ, 50 * MHZ)
    refused(lambda: Ice40Pll((0, 66, 4, 1)),
            "config must be an Ice40PllConfig, not (0, 66, 4, 1)")
    refused(lambda: Ice40Pll(config, pad=IOPort(2, name="clk")),
            "pad must be 1 bit wide, not 2")
    refused(lambda: Ice40Pll(config, pad=~io.SingleEndedPort(IOPort(1, name="clk"))),
            "pad must not be inverted: SB_PLL40_PAD takes the pin as it is")
    refused(lambda: Ice40Pll(config, pad=io.SingleEndedPort(IOPort(1, name="clk"),
                                                            direction="o")),
            "pad must be an input or bidirectional port, not an output")
    refused(lambda: Ice40Pll(config, pad=Signal()),
            "pad must be a 1-bit amaranth.lib.io.SingleEndedPort or IOValue "
            "(platform.request(..., dir=\"-\")), not (sig $signal)")
    diff = io.DifferentialPort(IOPort(1, name="p"), IOPort(1, name="n"))
    with pytest.raises(ValueError, match=r"^pad must be a 1-bit"):
        Ice40Pll(config, pad=diff)
    pll = Ice40Pll(config)
    top = Blinky(pll)
    with pytest.raises(ValueError, match=re.escape(
            "Ice40Pll has no pad: pass pad= or set .pad to the reference clock pin's port "
            "before elaboration")):
        rtlil.convert(top, ports=[top.led])
