"""Bitstream builds with the YoWASP tools (slow: minutes each, run in CI): the ULX3S
logger with 8 odometers meets timing and gives a bitstream; the iCEBreaker build stops
with the reason (the whole logger needs more logic cells than an iCE40UP5K has; see
docs/boards.md); the report's timing verdict; the programmer command."""

from __future__ import annotations

import dataclasses
import json
import re

import pytest

from odoscope.rtl.boards import build as board_build
from odoscope.rtl.boards.program import ProgramError, program_command

ECP5_PREAMBLE = b"\xff\xff\xbd\xb3"  # ECP5 sysCONFIG (TN1260): preamble before commands


@pytest.mark.slow
def test_ulx3s_builds_and_meets_timing(tmp_path):
    report = board_build.build("ulx3s", out=tmp_path)
    assert report.timing_met and report.fmax_mhz * 1e6 >= 40_000_000
    assert (report.board, report.device, report.odometers) == ("ulx3s", "LFE5U-85F", 8)
    used, available = report.utilization["TRELLIS_COMB"]
    assert 5000 < used < available
    assert report.utilization["EHXPLLL"][0] == 1
    placed_ff = report.utilization["TRELLIS_FF"][0]  # nextpnr drops a few constant ones
    assert 0.98 * report.flip_flops <= placed_ff <= report.flip_flops
    bit = (tmp_path / "ulx3s" / "odoscope_ulx3s.bit").read_bytes()
    assert ECP5_PREAMBLE in bit[:4096] and len(bit) > 100_000
    saved = json.loads((tmp_path / "ulx3s" / "report.json").read_text())
    assert saved["fmax_mhz"] == report.fmax_mhz
    text = (tmp_path / "ulx3s" / "report.md").read_text()
    assert f"| TRELLIS_COMB | {used} | {available} |" in text and "timing met" in text
    # The same placement against a clock above what it reaches is refused.
    faster = dataclasses.replace(report, clock_hz=int(report.fmax_mhz * 1e6) + 1_000_000)
    assert not faster.timing_met
    with pytest.raises(board_build.BuildError, match="timing not met"):
        board_build.check_timing(faster)
    # The programmer it would run.
    assert program_command("ulx3s", tmp_path / "ulx3s" / "odoscope_ulx3s.bit",
                           which=lambda name: f"/usr/bin/{name}") == [
        "/usr/bin/openFPGALoader", "-b", "ulx3s", str(tmp_path / "ulx3s" / "odoscope_ulx3s.bit")]


@pytest.mark.slow
def test_icebreaker_stops_with_the_fit(tmp_path):
    with pytest.raises(board_build.BuildError) as e:
        board_build.build("icebreaker", out=tmp_path)
    m = re.fullmatch(r"icebreaker: the design does not fit: (\d+) ICESTORM_LC of 5280 "
                     r"\((\d+) %\); full log: (\S+)", str(e.value))
    assert m, str(e.value)
    assert int(m.group(1)) > 5280
    assert (tmp_path / "icebreaker" / "odoscope_icebreaker.tim").exists()


# nextpnr-ecp5 0.11 (yowasp) on the 8-odometer ULX3S logger at 50 MHz, 2026-12-16: its
# last lines, as it printed them (each long line continued with a backslash here).
NEXTPNR_TIMING_FAIL = """\
Info: Max frequency for clock '$glbnet$logger.recorder.core.records.fifo.clk': 48.06 MHz \
(FAIL at 50.00 MHz)
ERROR: Max frequency for clock '$glbnet$logger.recorder.core.records.fifo.clk': 48.06 MHz \
(FAIL at 50.00 MHz)
0 warnings, 1 error
"""


def test_timing_failure_from_the_nextpnr_log():
    assert board_build.timing_failure(NEXTPNR_TIMING_FAIL) == (48.06, 50.0)
    assert board_build.timing_failure(NEXTPNR_TIMING_FAIL.replace("FAIL", "PASS")) is None


def test_program_command_choices(tmp_path):
    image = tmp_path / "odoscope_icebreaker.bin"
    image.write_bytes(b"\x7e\xaa\x99\x7e")
    only = {"iceprog": "/opt/iceprog"}
    assert program_command("icebreaker", image, which=only.get, environ={}) == [
        "/opt/iceprog", "-S", str(image)]
    assert program_command("icebreaker", image, flash=True, which=only.get, environ={}) == [
        "/opt/iceprog", str(image)]
    loader = {"/x/ofl": "/x/ofl"}
    assert program_command("icebreaker", image, flash=True, which=loader.get,
                           environ={"OPENFPGALOADER": "/x/ofl"}) == [
        "/x/ofl", "-b", "icebreaker", "-f", str(image)]
    with pytest.raises(ProgramError, match=r"^neither openFPGALoader nor iceprog"):
        program_command("icebreaker", image, which=lambda _: None, environ={})
    with pytest.raises(ProgramError, match=r"^openFPGALoader is not installed \(Debian"):
        program_command("ulx3s", image, which=lambda _: None, environ={})
    with pytest.raises(ProgramError, match=r"^no bitstream at .*: run make bitstream "
                                           r"BOARD=ulx3s$"):
        program_command("ulx3s", tmp_path / "missing.bit", which=lambda _: None)


def test_cli_reports_user_errors(capsys):
    assert board_build.main(["--board", "icebreaker", "--odometers", "4"]) == 1
    assert capsys.readouterr().err == (
        "bitstream: icebreaker carries 1 to 3 odometers, not 4\n")
