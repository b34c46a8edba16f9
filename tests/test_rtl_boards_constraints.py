"""constraints/ is what the Amaranth resources give: regenerated here and compared
file by file; the pin of every logger signal in the PCF/LPF checked against the board's
connector map; ``--check`` names a stale file."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from odoscope.rtl.boards import constraints
from odoscope.rtl.boards.resources import BOARDS

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def generated():
    return constraints.constraint_files()


def test_checked_in_files_equal_the_resources(generated):
    assert sorted(generated) == sorted(p.name for p in (ROOT / "constraints").iterdir())
    for name, text in generated.items():
        assert (ROOT / "constraints" / name).read_text() == text, (
            f"constraints/{name} is stale: run python -m odoscope.rtl.boards.constraints")


def connector_pin(b, spec):
    """The FPGA pin of header pin ``spec`` from the board's own connector table."""
    conn, pin = spec.split(":")
    name, number = conn.rsplit("_", 1)
    connector = {(c.name, c.number): c for c in b.platform.connectors}[(name, int(number))]
    return connector.mapping[pin]


def test_pcf_pins_are_the_header_pins(generated):
    b = BOARDS["icebreaker"]
    pcf = dict(re.findall(r"^set_io (\S+) (\S+)$", generated["icebreaker.pcf"], re.M))
    for i, (a, bb) in enumerate(b.odometer_pins):
        assert pcf[f"odometer_{i}__a__io"] == connector_pin(b, a)
        assert pcf[f"odometer_{i}__b__io"] == connector_pin(b, bb)
    for k, spec in enumerate(b.nand_io_pins):
        assert pcf[f"nand_0__io__io[{k}]"] == connector_pin(b, spec)
    assert pcf["imu_uart_0__rx__io"] == connector_pin(b, b.imu_pins[0])
    assert pcf["nand_0__rb_n__io"] == connector_pin(b, b.nand_control_pins[-1])


def test_lpf_pins_and_pullups(generated):
    b = BOARDS["ulx3s"]
    lpf = generated["ulx3s.lpf"]
    sites = dict(re.findall(r'^LOCATE COMP "(\S+)" SITE "(\S+)";$', lpf, re.M))
    iobuf = dict(re.findall(r'^IOBUF PORT "(\S+)" (.*);$', lpf, re.M))
    for i, (a, bb) in enumerate(b.odometer_pins[:b.default_odometers]):
        assert sites[f"odometer_{i}__a__io"] == connector_pin(b, a)
        assert sites[f"odometer_{i}__b__io"] == connector_pin(b, bb)
        assert "PULLMODE=UP" in iobuf[f"odometer_{i}__a__io"]
    assert f"odometer_{b.default_odometers}__a__io" not in sites
    assert sites["nand_0__we_n__io"] == connector_pin(b, b.nand_control_pins[3])
    assert "PULLMODE" not in iobuf["nand_0__we_n__io"]


def test_check_names_a_stale_file(tmp_path, generated, capsys, monkeypatch):
    # The files as the resources give them (the fixture's; generating them again would
    # elaborate both boards once more for nothing).
    monkeypatch.setattr(constraints, "constraint_files", lambda: dict(generated))
    for name, text in generated.items():
        (tmp_path / name).write_text(text)
    assert constraints.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "ulx3s.lpf").write_text(generated["ulx3s.lpf"].replace('"A2"', '"A3"'))
    assert constraints.main(["--check", "--out", str(tmp_path)]) == 1
    assert capsys.readouterr().err == (
        "constraints: ulx3s.lpf differ from rtl/boards/resources.py: run "
        "`python -m odoscope.rtl.boards.constraints`\n")
