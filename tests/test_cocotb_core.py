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
SIMS = hdl.available_simulators()


ICARUS_FIRST_SESSION = pytest.mark.xfail(
    strict=True, reason="known open defect: on Icarus 11 the first session after time 0 "
    "emits its first record twice (Verilator and amaranth.sim agree with the golden model); "
    "tracked in the gateware-core issue")


@pytest.mark.parametrize("n_odometers", [3, 4, 8])
@pytest.mark.parametrize("sim", [pytest.param("icarus", marks=ICARUS_FIRST_SESSION),
                                 "verilator"])
def test_core_against_golden_model(sim, n_odometers):
    if sim not in SIMS:
        pytest.fail(f"{sim} is not installed here: make test installs it")
    from odoscope.rtl.export import core_verilog

    text, _ = core_verilog(n_odometers)
    runner, build_dir = hdl.build(sim, text, "odoscope_core", f"core{n_odometers}")
    seed = os.environ.get("SEED", str(1000 + n_odometers))
    print(f"SEED={seed}")
    hdl.run(runner, build_dir, "odoscope_core", "cocotb_core", HERE,
            {"N_ODOMETERS": str(n_odometers), "SEED": seed})
