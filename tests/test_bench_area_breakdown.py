"""bench/area_breakdown.py: the instance tree, the block names, the stubs of --what-if.

The expected counts are worked out by hand from tiny designs (a registered 4-input AND
is one LUT4 and one flip-flop; unflattened, an inversion of 4 bits on their way into a
submodule is 4 LUT4 more, which flattening folds into the AND); the block names are
those of the RTL's classes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from amaranth.back import verilog
from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

BENCH = Path(__file__).resolve().parent.parent / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import area_breakdown as ab  # noqa: E402
import yosys_run  # noqa: E402
from test_bench_yosys_run import HIER  # noqa: E402  (the same small hierarchy)
from yosys_run import Ice40Cells  # noqa: E402

from odoscope.rtl.top import Top  # noqa: E402


class Inner(wiring.Component):
    def __init__(self) -> None:
        super().__init__({"a": In(4), "o": Out(1)})

    def elaborate(self, platform) -> Module:
        m = Module()
        m.d.sync += self.o.eq(self.a.all())
        return m


class Outer(wiring.Component):
    def __init__(self) -> None:
        super().__init__({"a": In(4), "o": Out(1), "r": Out(8), "d": In(8)})

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.inner = inner = Inner()
        m.d.comb += [inner.a.eq(self.a), self.o.eq(inner.o)]
        m.d.sync += self.r.eq(self.d)
        return m


def _cells(c: Ice40Cells) -> tuple[int, int]:
    return c.lut4, c.dff


def test_instances_sum_the_subtrees(tmp_path: Path) -> None:
    (tmp_path / "hier.v").write_text(HIER)
    stat = yosys_run.run_stat("read_verilog hier.v; synth_ice40 -noflatten -top top",
                              "hier", tmp_path)
    rows = ab.instances(stat, "top", {"": "the top", "leaf[1]": "not this"})
    got = [(r.path, r.depth, r.module, r.block, _cells(r.own), _cells(r.subtree))
           for r in rows]
    assert got == [
        ("", 0, "top", "the top", (0, 8), (6, 10)),
        ("mid", 1, "mid", "", (4, 0), (6, 2)),
        ("mid.leaf[0]", 2, "leaf", "", (1, 1), (1, 1)),
        ("mid.leaf[1]", 2, "leaf", "", (1, 1), (1, 1)),
    ]
    with pytest.raises(yosys_run.YosysError) as e:
        ab.instances(stat, "nowhere", {})
    assert str(e.value) == "no module nowhere in the stat output"


def test_instances_of_amaranth_names(tmp_path: Path) -> None:
    (tmp_path / "outer.v").write_text(verilog.convert(Outer(), name="outer",
                                                      emit_src=False))
    stat = yosys_run.run_stat("read_verilog -sv outer.v; synth_ice40 -noflatten -top outer",
                              "outer", tmp_path)
    rows = ab.instances(stat, "outer", ab.classes(Outer()))
    got = [(r.path, r.module, r.block, _cells(r.own), _cells(r.subtree)) for r in rows]
    assert got == [("", "outer", "Outer", (0, 8), (1, 9)),
                   ("inner", "outer.inner", "Inner", (1, 1), (1, 1))]


def test_stub_replaces_a_module_by_constants(tmp_path: Path) -> None:
    text = verilog.convert(Outer(), name="outer", emit_src=False)
    for value, given in ((0, {}), (1, {"o": 1})):  # outputs not given are 0
        (tmp_path / "stub.v").write_text(ab.stub_module(text, "outer.inner", given))
        stat = yosys_run.run_stat("read_verilog -sv stub.v; synth_ice40 -top outer", "stub",
                                  tmp_path)
        # the AND and its flip-flop are gone, the 8-bit register stays
        assert _cells(yosys_run.ice40_cells(yosys_run.design_cells(stat))) == (0, 8)
        # the top's o is the constant asked for (sat -verify fails the run otherwise)
        prove = "read_verilog -sv stub.v; hierarchy -top outer; proc; flatten; sat -seq 1"
        yosys_run.run_stat(f"{prove} -prove o {value} -verify", "prove", tmp_path)
        with pytest.raises(yosys_run.YosysError) as e:
            yosys_run.run_stat(f"{prove} -prove o {1 - value} -verify", "prove", tmp_path)
        assert "(ERROR: Called with -verify and proof did fail!)" in str(e.value)


def test_stub_errors() -> None:
    text = verilog.convert(Outer(), name="outer", emit_src=False)
    with pytest.raises(ValueError) as e:
        ab.stub_module(text, "outer.nothing", {})
    assert str(e.value) == "no module outer.nothing in the Verilog"
    with pytest.raises(ValueError) as e:
        ab.stub_module(text, "outer.inner", {"a": 1, "zz": 0})
    assert str(e.value) == "outer.inner has no output a, zz (outputs: o)"


def test_tie_inputs_removes_what_they_fed(tmp_path: Path) -> None:
    text = verilog.convert(Outer(), name="outer", emit_src=False)
    tied = ab.tie_inputs(text, "outer", "inner", ("a",))
    assert "    .a(0),\n    .clk(clk)," in tied
    assert tied.replace("    .a(0),", "    .a(a),") == text
    (tmp_path / "tied.v").write_text(tied)
    stat = yosys_run.run_stat("read_verilog -sv tied.v; synth_ice40 -top outer", "tied",
                              tmp_path)
    # the AND of a tied 0 is 0: its LUT and flip-flop go, the 8-bit register stays
    assert _cells(yosys_run.ice40_cells(yosys_run.design_cells(stat))) == (0, 8)
    # the last connection has no comma
    assert ab.tie_inputs(text, "outer", "inner", ("rst",)).count("    .rst(0)\n  );") == 1


def test_tie_inputs_errors() -> None:
    text = verilog.convert(Outer(), name="outer", emit_src=False)
    with pytest.raises(ValueError) as e:
        ab.tie_inputs(text, "inner", "inner", ("a",))
    assert str(e.value) == "no module inner in the Verilog"
    with pytest.raises(ValueError) as e:
        ab.tie_inputs(text, "outer", "other", ("a",))
    assert str(e.value) == "no instance other in outer"
    with pytest.raises(ValueError) as e:
        ab.tie_inputs(text, "outer", "inner", ("a", "b", "c"))
    assert str(e.value) == "instance inner in outer has no port b, c"


def test_tie_bits_of_an_input(tmp_path: Path) -> None:
    text = verilog.convert(Outer(), name="outer", emit_src=False)
    tied = ab.tie_inputs(text, "outer", "inner", ("a[0:1]", "a[2:3]"))
    assert "    .a({ a[3:3], 1'h0, a[1:1], 1'h0 }),\n" in tied
    assert ab.tie_inputs(text, "outer", "inner", ("a[1:4]",)).count(
        "    .a({ 3'h0, a[0:0] }),\n") == 1
    (tmp_path / "bits.v").write_text(tied)
    stat = yosys_run.run_stat("read_verilog -sv bits.v; synth_ice40 -top outer", "bits",
                              tmp_path)
    # an AND with a bit tied to 0 is 0
    assert _cells(yosys_run.ice40_cells(yosys_run.design_cells(stat))) == (0, 8)


@pytest.mark.parametrize(("ports", "message"), [
    (("a[2:5]",), "bits 2:5 of a are outside its 4 bits or overlap"),
    (("a[0:2]", "a[1:3]"), "bits 0:2 of a are outside its 4 bits or overlap"),
    (("a[2:2]",), "bits 2:2 of a are outside its 4 bits or overlap"),
    (("a[x:1]",), "bad port 'a[x:1]': <name> or <name>[lo:hi]"),
    (("clk[0:1]",), "port clk of inner is not connected to a wire of outer (it is 'clk')"),
])
def test_tie_bits_errors(ports, message) -> None:
    text = verilog.convert(Outer(), name="outer", emit_src=False)
    with pytest.raises(ValueError) as e:
        ab.tie_inputs(text, "outer", "inner", ports)
    assert str(e.value) == message


def test_header_floats_are_the_fields_only_the_header_page_reads() -> None:
    # offsets of fmt.SESSION_HEADER: magic 4, versions 2 + 2, session 4, firmware 4,
    # clock 4, n 1, reserved 1, enable_mask 2, sampling_distance 4 bytes: 28 bytes, then
    # radius, diameter, 16 counts_per_m, 16 angle_deg (f32 each), then 2 + 2 bytes
    assert ab.header_field_bits(*ab.HEADER_FLOATS) == (
        "[224:256]", "[256:288]", "[288:800]", "[800:1312]")
    assert "sampling_distance" not in ab.HEADER_FLOATS
    assert "enable_mask" not in ab.HEADER_FLOATS


def test_the_what_ifs_fit_the_top() -> None:
    text, _ = ab.top_verilog(3)
    for w in ab.WHAT_IFS.values():
        changed = w.apply(text)
        assert changed != text
        if w.ports:  # only connections changed
            assert len(changed.splitlines()) == len(text.splitlines())
            differ = [(a, b) for a, b in zip(text.splitlines(), changed.splitlines(),
                                             strict=True) if a != b]
            assert len(differ) == len({p.split("[")[0] for p in w.ports})
            assert all(a.startswith("    .") and b.startswith("    .") for a, b in differ)


def test_classes_of_the_top() -> None:
    blocks = ab.classes(Top(3))
    assert blocks[""].startswith("Top: ")
    assert blocks["recorder.writer.manager.ecc"] == "BchDecoder: " + ab.ROLES["BchDecoder"]
    assert blocks["recorder.writer.manager.ecc.enc"].startswith("BchEncoder: ")
    assert blocks["recorder.writer.buffer.bch"].startswith("BchEncoder: ")
    assert blocks["recorder.writer.buffer.crc"] == "CRC-32"
    assert blocks["command_link.receiver.crc"] == "CRC-16"
    assert blocks["recorder.core.qep2"].startswith("QuadratureDecoder: ")
    assert blocks["line_rx"].startswith("UartRx: ")
    assert "recorder.core.qep3" not in blocks


def test_breakdown_table_shares() -> None:
    top = ab.Instance("", 0, "t", "top", Ice40Cells(0, 0, 0, 0, {}),
                      Ice40Cells(1056, 2640, 3, 4, {}))
    child = ab.Instance("a.b", 2, "t.a.b", "child", Ice40Cells(1, 2, 0, 0, {}),
                        Ice40Cells(528, 264, 5, 6, {}))
    lines = ab.breakdown_table([top, child])
    assert lines[2] == ("| odoscope_top | top | 1056 | 2640 | 3 | 4 | 0 | 0 | 100.0 %, 20.0 % "
                        "| 100.0 %, 50.0 % |")
    assert lines[3] == ("| . . b | child | 528 | 264 | 5 | 6 | 1 | 2 | 50.0 %, 10.0 % "
                        "| 10.0 %, 5.0 % |")


def test_bad_odometer_count() -> None:
    with pytest.raises(SystemExit) as e:
        ab.main(["--odometers", "17"])
    assert str(e.value) == ("area_breakdown: --odometers: n_odometers must be an integer in "
                            "1..16, not 17")


def test_unknown_what_if() -> None:
    with pytest.raises(SystemExit) as e:
        ab.main(["--what-if", "no_bch_decoder+nothing"])
    assert str(e.value) == ("area_breakdown: --what-if: no variant nothing (one of "
                            "no_bch_decoder, status_counters_tied, header_floats_tied, or "
                            "several joined by +)")


def _cells_dict(lut4: int, dff: int) -> dict:
    return {"lut4": lut4, "dff": dff, "carry": 0, "ram": 1, "other": {}}


def test_report_of_a_top_and_a_recorder() -> None:
    pack = {"used": 2640, "lut4_only": 1, "lut4_dff": 2, "dff_only": 3, "carry_only": 4,
            "lut4_into_carry": 5, "chain_legalise": 6}
    top = {"top": "Top(3)", "seconds": {"hier": 1.0}, "unflattened": _cells_dict(110, 20),
           "flattened": _cells_dict(100, 20), "logic_cells": {"flattened": pack},
           "what_if": {"w": {"label": "without w", "cells": _cells_dict(60, 5)}},
           "instances": [{"path": "", "depth": 0, "module": "odoscope_top", "block": "b",
                          "own": _cells_dict(110, 20), "subtree": _cells_dict(110, 20)}]}
    rec = {"top": "Recorder(3)", "seconds": {}, "flattened": _cells_dict(50, 10),
           "logic_cells": {}, "what_if": {}}
    lines = ab.report("header", [top, rec])
    assert lines[0] == "header"
    assert "| Top(3) | unflattened | 110 | 20 | 0 | 1 | 2.1 % | 0.4 % | - |" in lines
    assert "| Top(3) | flattened | 100 | 20 | 0 | 1 | 1.9 % | 0.4 % | 2640 (50.0 %) |" in lines
    assert "| Top(3) without w | flattened | 60 | 5 | 0 | 1 | 1.1 % | 0.1 % | - |" in lines
    assert "| Recorder(3) | flattened | 50 | 10 | 0 | 1 | 0.9 % | 0.2 % | - |" in lines
    assert "Top(3): flattening saves 10 LUT4 and 0 flip-flops (optimisation across module " \
           "boundaries)." in lines
    assert "Top(3) w: 40 LUT4, 15 flip-flops and 0 SB_RAM40_4K fewer than the flattened " \
           "Top(3)." in lines
    assert "| Top(3) | 2640 | 1 | 2 | 3 | 4 | 5 | 6 |" in lines
    assert not any(line.startswith("Recorder(3): flattening") for line in lines)
    assert sum(line.startswith("| odoscope_top |") for line in lines) == 1
