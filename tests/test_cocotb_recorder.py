"""cocotb on the generated Verilog of the recorder (sampling core, page writer, NAND
controller), Icarus and Verilator, against the NAND model: every scenario of
tests/cocotb_recorder.py, the chip's raw dump decoded by the host reader and compared
with the golden model.

``SEED=n`` picks the random stimulus (printed on failure), ``RECORDS=n`` the length of
the long scenario; ``WAVES=1`` writes traces to build/waves/.
"""

import json
import os
import sys
from pathlib import Path

import pytest

from odoscope.sim import hdl

HERE = Path(__file__).resolve().parent
TOP = "odoscope_recorder"
SCENARIOS = [
    "test_thousands_of_records_with_bad_blocks_and_failures",
    "test_bit_flips_are_corrected_up_to_the_limit_and_reported_beyond",
    "test_power_cuts_lose_only_what_was_not_programmed",
    "test_flash_full_stops_cleanly_and_counts_the_lost_records",
    "test_a_corrupt_first_parameter_page_copy_is_survived",
    "test_two_sessions_append_in_one_flash",
]
#: Sizes per simulator (Icarus runs this design about 3x slower): records of the long
#: scenario, power cuts. ``RECORDS=n`` in the environment overrides both.
SIZES = {"icarus": {"RECORDS": "600", "CUTS": "2"},
         "verilator": {"RECORDS": "1500", "CUTS": "3"}}



def recorder_text() -> str:
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    from cocotb_recorder import RECORDER

    from odoscope.rtl.recorder import recorder_verilog

    return recorder_verilog(**RECORDER)[0]


#: The longest runs (about a minute each on an idle machine): marked slow.
SLOW = {("icarus", "test_thousands_of_records_with_bad_blocks_and_failures"),
        ("icarus", "test_power_cuts_lose_only_what_was_not_programmed")}


@pytest.mark.parametrize(("sim", "scenario"), [
    pytest.param(sim, scenario, marks=[pytest.mark.slow] if (sim, scenario) in SLOW else [],
                 id=f"{sim}-{scenario}")
    for sim in hdl.SIMULATORS for scenario in SCENARIOS])
def test_recorder_on_the_nand_model(sim, scenario):
    hdl.require(sim)
    runner, build_dir = hdl.build(sim, recorder_text(), TOP, "recorder")
    seed = os.environ.get("SEED", "1")
    print(f"SEED={seed}")
    env = {"SEED": seed, **SIZES[sim]}
    if "RECORDS" in os.environ:
        env["RECORDS"] = os.environ["RECORDS"]
    hdl.run(runner, build_dir, TOP, "cocotb_recorder", HERE, env, testcase=scenario)


def test_odoscope_analyze_reads_the_rtl_dump_as_the_golden_image(tmp_path):
    """The full storage path: a simulated run through an elbow written by the recorder's
    Verilog (Verilator) into the NAND model; ``odoscope analyze`` of the chip's raw dump
    gives the same report, samples (distances, curvature) and bends as of the golden
    model's image of the same run."""
    hdl.require("verilator")
    from odoscope.host.cli import main

    runner, build_dir = hdl.build("verilator", recorder_text(), TOP, "recorder")
    hdl.run(runner, build_dir, TOP, "cocotb_recorder", HERE,
            {"SEED": os.environ.get("SEED", "1"), "ANALYSIS_OUT": str(tmp_path)},
            testcase="test_a_simulated_run_written_by_the_rtl")
    outputs = {}
    for name in ("rtl", "golden"):
        out = tmp_path / f"{name}-out"
        assert main(["analyze", str(tmp_path / f"{name}.img"), "-o", str(out),
                     "--no-truth"]) == 0
        report = json.loads((out / "report.json").read_text())
        outputs[name] = (report, (out / "samples.csv").read_text(),
                         (out / "bends.csv").read_text())
    (rep_rtl, samples_rtl, bends_rtl), (rep_gold, samples_gold, bends_gold) = (
        outputs["rtl"], outputs["golden"])
    assert samples_rtl == samples_gold
    assert bends_rtl == bends_gold and bends_rtl.count("\n") >= 2  # the elbow is found
    for key in ("header", "distance", "curvature", "laps", "flags", "bends"):
        assert rep_rtl[key] == rep_gold[key], key
