"""BoardTop: the logger built for the PLL's real clock, the board's limits, and the
netlist Amaranth prepares for each board (no tools run): the PLL primitive with its
dividers, a registered input cell on every encoder pin, tristate NAND data pins."""

from __future__ import annotations

import re

import pytest

from odoscope.rtl.boards.board_top import BoardTop
from odoscope.rtl.boards.resources import board


def test_logger_built_for_the_pll_clock():
    top = BoardTop(board("icebreaker"), clock_hz=50_000_000)
    assert top.pll_config.clock_hz == 50_250_000  # icepll -i 12 -o 50: 50.250 MHz
    assert top.clock_hz == top.top.clock_hz == 50_250_000
    top = BoardTop(board("ulx3s"))
    assert top.clock_hz == top.top.clock_hz == 40_000_000
    assert top.n_odometers == 8 and top.top.n_odometers == 8


def test_options_reach_the_logger():
    top = BoardTop(board("ulx3s"), 5, firmware_id=0x1234, autostart=True)
    assert top.top.n_odometers == 5
    assert top.top.firmware_id == 0x1234 and top.top.autostart is True


def test_limits(refused, unused):
    refused(lambda: BoardTop(board("icebreaker"), 4),
            "icebreaker carries 1 to 3 odometers, not 4")
    with pytest.raises(ValueError):
        BoardTop(board("ulx3s"), clock_hz=2_000_000_000)


@pytest.fixture(scope="module")
def netlists():
    out = {}
    for name, n in (("icebreaker", 3), ("ulx3s", 2)):
        top = BoardTop(board(name), n)
        platform = board(name).platform_instance()
        top.add_resources(platform)
        plan = platform.prepare(top, name="t")
        rtlil = plan.files["t.il"]
        out[name] = rtlil.decode() if isinstance(rtlil, bytes) else rtlil
    return out


def cells(rtlil: str, kind: str) -> list[str]:
    """The text of every cell of type ``kind``."""
    return re.findall(rf"cell \\{kind} .*?\n  end\n", rtlil, re.S)


def param(cell: str, name: str) -> int:
    """A numeric parameter of an RTLIL cell: ``42`` or ``6'101001``."""
    m = re.search(rf"parameter \\{name} (?:(\d+)'([01]+)|(\d+))\n", cell)
    assert m, f"no parameter {name}"
    return int(m.group(2), 2) if m.group(2) is not None else int(m.group(3))


def test_icebreaker_netlist(netlists):
    il = netlists["icebreaker"]
    (pll,) = cells(il, "SB_PLL40_PAD")
    for name, value in (("DIVR", 0), ("DIVF", 63), ("DIVQ", 5), ("FILTER_RANGE", 1)):
        assert param(pll, name) == value, name
    ios = cells(il, "SB_IO")
    # PIN_TYPE 6'b000000: registered input (PIN_INPUT_REGISTERED); 6'b101001: output
    # with enable and plain input (the output buffers have the enable tied high).
    registered = [c for c in ios if param(c, "PIN_TYPE") == 0b000000]
    tristate = [c for c in ios if param(c, "PIN_TYPE") == 0b101001
                and "OUTPUT_ENABLE 1'1" not in c]
    assert len(registered) == 2 * 3 + 2  # encoder pins, IMU rx, host rx
    assert len(tristate) == 8  # the NAND data bus
    pulled = [c for c in ios if "PULLUP" in c and param(c, "PULLUP") == 1]
    assert len(pulled) >= 2 * 3 + 2  # encoders, IMU rx, R/B# (and the board's UART rx)


def test_ulx3s_netlist(netlists):
    il = netlists["ulx3s"]
    (pll,) = cells(il, "EHXPLLL")
    for name, value in (("CLKI_DIV", 5), ("CLKFB_DIV", 8), ("CLKOP_DIV", 15)):
        assert param(pll, name) == value, name
    assert len(cells(il, "IFS1P3DX")) == 2 * 2 + 2  # input flip-flops
    assert len(cells(il, "BB")) == 8  # bidirectional NAND data pins
