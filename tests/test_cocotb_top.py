"""cocotb on the generated Verilog of the whole logger (``odoscope_top``), Icarus and
Verilator: every scenario of tests/cocotb_top.py (the commands against the reference
logger, the IMU from power-up, a corrupted IMU stream) and the full cycle with the real
``odoscope device`` commands on a pty, whose download ``odoscope analyze`` reads as the
golden model's image (a shorter session on Icarus).

``SEED=n`` picks the random choices; ``WAVES=1`` writes traces to build/waves/.
"""

import functools
import json
import os
import sys
from pathlib import Path

import pytest

from odoscope.sim import hdl

HERE = Path(__file__).resolve().parent
TOP = "odoscope_top"
SCENARIOS = [
    "test_every_command_and_error_reply_against_the_reference_logger",
    "test_the_imu_is_configured_at_power_up_and_records_hold_its_messages",
    "test_a_corrupted_imu_stream_never_corrupts_a_record",
]
#: Runs of more than about 30 s (measured on a 2-core machine, shared): every Icarus run
#: (40 to 75 s: this design runs at about 6,000 clocks/s there) and the Verilator IMU
#: runs (35 to 45 s, most of it the IMU's configuration and two pages read back at
#: 921600 baud). The commands on Verilator take about 25 s.
SLOW = {(sim, scenario) for sim in hdl.SIMULATORS for scenario in SCENARIOS
        if sim == "icarus" or "imu" in scenario}


@functools.cache
def top_text() -> str:
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    from cocotb_top import TOP as OPTIONS

    from odoscope.rtl.top import top_verilog

    return top_verilog(**OPTIONS)[0]


#: Icarus runs this design about 7x slower than Verilator: a subset of each scenario.
SIZES = {"icarus": {"FULL": "0"}, "verilator": {"FULL": "1"}}


def env(sim: str = "verilator") -> dict[str, str]:
    seed = os.environ.get("SEED", "1")
    print(f"SEED={seed}")
    return {"SEED": seed, **SIZES[sim]}


@pytest.mark.parametrize(("sim", "scenario"), [
    pytest.param(sim, scenario, marks=[pytest.mark.slow] if (sim, scenario) in SLOW else [],
                 id=f"{sim}-{scenario}")
    for sim in hdl.SIMULATORS for scenario in SCENARIOS])
def test_top_at_its_pins(sim, scenario):
    hdl.require(sim)
    runner, build_dir = hdl.build(sim, top_text(), TOP, "top")
    hdl.run(runner, build_dir, TOP, "cocotb_top", HERE, env(sim), testcase=scenario)


@pytest.mark.slow
@pytest.mark.parametrize("sim", hdl.SIMULATORS)
def test_the_real_cli_runs_the_logger_through_a_pty(sim, tmp_path):
    """configure, arm, run, stop, download, erase with ``odoscope device``
    (subprocesses) on a pty bridged to the top's command line; ``odoscope analyze`` of
    the download and of the golden model's image of the same run agree. Verilator: six
    data pages (about 220 records); Icarus: one (about 30 records)."""
    hdl.require(sim)
    from odoscope.host.cli import main

    runner, build_dir = hdl.build(sim, top_text(), TOP, "top")
    exe = Path(sys.executable).with_name("odoscope")
    hdl.run(runner, build_dir, TOP, "cocotb_top", HERE,
            {**env(sim), "CLI_CYCLE": "1", "CLI_OUT": str(tmp_path),
             **({"ODOSCOPE_EXE": str(exe)} if exe.exists() else {})},
            testcase="test_the_real_cli_configures_arms_stops_and_downloads_through_a_pty")
    reports = {}
    for name in ("run", "golden"):
        out = tmp_path / f"{name}-out"
        assert main(["analyze", str(tmp_path / f"{name}.img"), "-o", str(out),
                     "--no-truth"]) == 0
        reports[name] = (json.loads((out / "report.json").read_text()),
                         (out / "samples.csv").read_text())
    (rep_run, samples_run), (rep_gold, samples_gold) = reports["run"], reports["golden"]
    assert samples_run == samples_gold
    assert samples_run.count("\n") > (150 if sim == "verilator" else 20)
    for key in ("header", "distance", "curvature", "flags"):
        assert rep_run[key] == rep_gold[key], key
