"""The RTL engine on Icarus (odoscope.sim.rtl_cocotb, ``odoscope simulate --engine
rtl-icarus``): the engine's session on a cocotb simulation of ``odoscope_system``.

- A short part of the paper's test circuit (24 steps of 2.5 ms at full speed, Sd 2 mm:
  15 records; most of the run is the logger's start-up and the MTi-30's configuration,
  0.3 s of simulated time, about 50 s on Icarus) on a small chip: the records decoded
  from the chip equal the golden model's for the stimulus the gateware got.
- The same run through the Verilator harness (odoscope.sim.rtl_harness): the same chip
  dump byte for byte, the same STATUS, the same clocks and the same IMU packets in the
  same cycles. The two engines share nothing but the Verilog and the Python models, so
  this checks the cocotb harness's time base and event rules against the compiled one's
  (docs/harness.md) at every pin of the run.
- The CLI's and the engine's refusals (no Icarus, an unknown simulator).

Ref: docs/system.md "Icarus", docs/harness.md (time base, event rules).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from odoscope.host import reader
from odoscope.host.cli import UserError, simulate
from odoscope.host.format import NandGeometry
from odoscope.sim import hdl
from odoscope.sim import rtl_engine as engine
from odoscope.sim.pig import simulate_run
from odoscope.sim.rtl_cocotb import run_cocotb
from odoscope.sim.streams import CountStream

N = 3
GEOMETRY = NandGeometry(2048, 64, 4, 32)
#: The part of the lap: from 1 s (the PIG at speed) for 24 steps.
FIRST_STEP, STEPS = 400, 24


def short_run():
    run = simulate_run("paper-test-circuit", laps=1, n_odometers=N, seed=1,
                       clock_hz=engine.CLOCK_HZ, step_s=engine.STEP_S, sampling_mm=2)
    run.counts = CountStream(run.counts.counts[FIRST_STEP:FIRST_STEP + STEPS],
                             run.counts.period_cycles)
    return run


def options() -> engine.RtlOptions:
    return engine.RtlOptions(geometry=GEOMETRY)


def decoded(result: engine.RtlResult, tmp_path: Path) -> np.ndarray:
    path = tmp_path / "chip.img"
    result.chip.dump(path)
    scan = reader.scan_image(path)
    found = [s for s in scan.sessions if s.session_id == result.header.session_id]
    assert len(found) == 1, [s.summary() for s in scan.sessions]
    return np.concatenate(list(scan.iter_records(found[0])))


@pytest.mark.slow
def test_icarus_records_equal_the_golden_model_and_the_verilator_harness(tmp_path):
    """One test (the Icarus run is about a minute: one per xdist worker would be two)."""
    hdl.require("icarus")
    run = short_run()
    seen: list[float] = []
    result = engine.run_rtl(run, options(), simulator="icarus", progress=seen.append)
    records = decoded(result, tmp_path)
    assert records.dtype == result.golden.dtype
    assert len(records) == len(result.golden) > 10
    diff = [k for k in range(len(records)) if records[k].tobytes() != result.golden[k].tobytes()]
    assert not diff, f"records {diff} differ; first: {records[diff[0]]} vs " \
                     f"{result.golden[diff[0]]}"
    st = result.status
    assert st["state"] == 1  # IDLE
    assert st["records"] == st["samples"] == len(result.golden)
    assert st["overflows"] == st["lost_records"] == st["qep_errors"] == 0
    assert result.header.n_odometers == N
    assert result.header.sampling_distance == run.header.sampling_distance == 160
    assert result.clocks > 0.3 * engine.CLOCK_HZ
    assert seen[0] == 0.0 and seen[-1] == 1.0
    # the IMU packets the core took are the emulator's, each once
    assert len(result.imu.cycle) > 10
    assert len(set(np.asarray(result.imu.counter).tolist())) == len(result.imu.cycle)

    # the same run through the Verilator harness
    if "verilator" not in hdl.available_simulators():
        pytest.skip("Verilator is not installed: no cross-check")
    want = engine.run_rtl(short_run(), options())
    assert result.chip.raw() == want.chip.raw()
    assert result.status == want.status
    assert result.clocks == want.clocks
    assert result.header == want.header
    for name in ("cycle", "roll", "pitch", "yaw", "counter"):
        np.testing.assert_array_equal(getattr(result.imu, name), getattr(want.imu, name))
    assert result.golden.tobytes() == want.golden.tobytes()


def test_an_unknown_simulator_is_refused():
    with pytest.raises(engine.EngineError, match=r"^unknown simulator 'ghdl' \(one of "
                       r"icarus, verilator\)$"):
        run_cocotb(short_run(), options(), "ghdl")


def test_the_cli_names_icarus_when_it_is_missing(monkeypatch, tmp_path):
    monkeypatch.setattr(hdl, "available_simulators", lambda: ["verilator"])
    with pytest.raises(UserError, match=r"^the rtl-icarus engine needs Icarus Verilog "
                                        r"\(iverilog\)$"):
        simulate("paper-test-circuit", 1, 3, "paper", 1, 10.0, "rtl-icarus",
                 tmp_path / "out.img", quiet=True)
