"""The full-system wrapper ``odoscope_system`` (sim/rtl_system.py): its flat Verilog
ports (docs/system.md, what the harness of sim/rtl_harness.py finds), its parameter
checks, and both reset arrangements. Its behaviour is tested through the engine
(tests/test_sim_rtl_engine.py, tests/test_sim_rtl_cocotb.py)."""

import pytest

from odoscope.rtl.layout import imu_struct
from odoscope.rtl.top import PINS
from odoscope.sim.rtl_harness import parse_ports
from odoscope.sim.rtl_system import SystemUnderTest, system_verilog

OPTIONS = {"clock_hz": 921_600, "link_baud": 230_400, "imu_baud": 230_400}


@pytest.mark.parametrize("n", [1, 3, 8])
def test_the_ports_are_the_documented_ones(n):
    text, _ = system_verilog(n, **OPTIONS)
    ports = {p.name: (p.direction, p.width) for p in parse_ports(text, "odoscope_system")}
    want = {name: (direction, n if width is None else width)
            for name, (direction, width) in PINS.items() if name not in ("odo_a", "odo_b")}
    want.update({
        "clk": ("input", 1), "rst": ("input", 1),
        "steps_valid": ("input", 1), "steps_ready": ("output", 1),
        "steps_payload": ("input", 16 * n), "steps_period": ("input", 24),
        "enc_glitch": ("input", n), "enc_illegal": ("input", n), "armed": ("output", 1),
        "imu_sample_valid": ("output", 1),
        "imu_sample_payload": ("output", imu_struct().size),
    })
    assert ports == want


def test_both_reset_arrangements_have_the_same_ports():
    a, _ = system_verilog(3, **OPTIONS)
    b, _ = system_verilog(3, registered_reset=False, **OPTIONS)
    assert parse_ports(a, "odoscope_system") != [] and \
        sorted(parse_ports(a, "odoscope_system")) == sorted(parse_ports(b, "odoscope_system"))
    assert a != b


def test_parameters_are_checked(refused):
    refused(lambda: SystemUnderTest(3, glitch_cycles=0, **OPTIONS),
            "glitch_cycles must be an integer in 1..15, not 0")
    refused(lambda: SystemUnderTest(3, registered_reset=1, **OPTIONS),
            "registered_reset must be True or False, not 1")
    refused(lambda: SystemUnderTest(3, clock_hz=100),
            "clock_hz must be an integer in 500000..250000000, not 100")
