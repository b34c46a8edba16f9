"""cocotb on the generated Verilog of the sampling core, Icarus and Verilator, 3/4/8
odometers: every scenario of tests/cocotb_core.py, bit-exact against the golden model.

``SEED=n`` picks the random stimulus (printed on failure); ``WAVES=1`` writes traces to
build/waves/.
"""

import os
from pathlib import Path

import pytest

from odoscope.sim import hdl

HERE = Path(__file__).resolve().parent



@pytest.mark.parametrize("n_odometers", [3, 4, 8])
@pytest.mark.parametrize("sim", hdl.SIMULATORS)
def test_core_against_golden_model(sim, n_odometers):
    hdl.require(sim)
    from odoscope.rtl.export import core_verilog

    text, _ = core_verilog(n_odometers)
    runner, build_dir = hdl.build(sim, text, "odoscope_core", f"core{n_odometers}")
    seed = os.environ.get("SEED", str(1000 + n_odometers))
    print(f"SEED={seed}")
    hdl.run(runner, build_dir, "odoscope_core", "cocotb_core", HERE,
            {"N_ODOMETERS": str(n_odometers), "SEED": seed})


@pytest.mark.parametrize("sim", hdl.SIMULATORS)
def test_waves_are_written_on_request(sim, monkeypatch):
    hdl.require(sim)
    from odoscope.rtl.export import core_verilog

    monkeypatch.setenv("WAVES", "1")
    text, _ = core_verilog(1)
    runner, build_dir = hdl.build(sim, text, "odoscope_core", "core1-waves")
    suffix = ".fst" if sim == "icarus" else ".vcd"
    old = [*build_dir.glob(f"*{suffix}"), *hdl.WAVES_DIR.glob(f"{build_dir.name}-*")]
    for path in old:  # traces of an earlier run must not count
        path.unlink()
    hdl.run(runner, build_dir, "odoscope_core", "cocotb_core", HERE,
            {"N_ODOMETERS": "1", "SEED": "1"}, testcase="test_constant_speed")
    traces = list(hdl.WAVES_DIR.glob(f"{build_dir.name}-*{suffix}"))
    assert len(traces) == 1 and traces[0].stat().st_size > 1000
    if suffix == ".vcd":
        head = traces[0].read_text(errors="replace")[:20000]
        assert "$scope module" in head and "records__valid" in head
