"""Benchmark: simulated pipeline metres per wall-clock second of the DAQ engines.

Windows of the paper's test circuit (3 odometers, slip preset ``paper``, Sd 10 mm, a
128-block chip), recorded in one run by:

- the model engine (the golden model, vectorised numpy) on the Verilator window;
- the RTL engine on Verilator (sim/rtl_engine.py: the gateware in the C++ harness, the
  NAND chip model and the MTi-30 emulator in Python);
- the same engine through cocotb on Verilator (sim/rtl_cocotb.py: a GPI clock, the UART,
  NAND and step models as cocotb tasks): what the C++ harness buys;
- the RTL engine on Icarus (sim/rtl_cocotb.py, through cocotb), when Icarus is there.

Each RTL engine runs a short and a long window from the same point of the lap; the speed
"at speed" is the difference (metres / wall seconds), which removes the logger's start-up
(NAND scan, IMU configuration) and the build. Every run checks its records equal the
golden model's. Also reported: the Verilator harness's idle clocks per second against a
bare Verilator loop of odoscope_top (``bench_idle``), and the RTL engine against real
time (the PIG's 0.5 m/s).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from odoscope.host.format import MT29F4G08ABADA
from odoscope.sim import golden, rtl_engine
from odoscope.sim.hdl import available_simulators
from odoscope.sim.pig import simulate_run
from odoscope.sim.rtl_harness import bench_idle
from odoscope.sim.streams import CountStream

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "build" / "bench" / "system_speed.json"


def window(first_s: float, seconds: float):
    """The run's steps from ``first_s`` for ``seconds``, and the metres odometer 0 moves."""
    run = simulate_run("paper-test-circuit", laps=1, n_odometers=3, seed=1,
                       clock_hz=rtl_engine.CLOCK_HZ, step_s=rtl_engine.STEP_S)
    k0, k = round(first_s / rtl_engine.STEP_S), round(seconds / rtl_engine.STEP_S)
    run.counts = CountStream(run.counts.counts[k0:k0 + k], run.counts.period_cycles)
    metres = float(np.abs(run.counts.counts[:, 0].astype(np.int64)).sum()
                   / run.header.counts_per_m[0])
    return run, metres


def at_speed(simulator: str, first_s: float, short_s: float, long_s: float,
             options: rtl_engine.RtlOptions) -> dict:
    """Metres per wall second of the RTL engine between a short and a long window."""
    runs = []
    for seconds in (short_s, long_s):
        run, metres = window(first_s, seconds)
        result = rtl_engine.run_rtl(run, options, simulator=simulator)
        runs.append((metres, result.wall_s, result.clocks, len(result.golden)))
    (m0, w0, c0, _), (m1, w1, c1, n1) = runs
    return {"m_per_s": (m1 - m0) / (w1 - w0), "clocks_per_s": (c1 - c0) / (w1 - w0),
            "long_window": {"seconds": long_s, "metres": round(m1, 3), "wall_s": round(w1, 1),
                            "records": n1}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0,
                    help="PIG seconds of the Verilator engine's long window")
    ap.add_argument("--cocotb-seconds", type=float, default=2.5,
                    help="PIG seconds of the cocotb-on-Verilator engine's long window")
    ap.add_argument("--icarus-seconds", type=float, default=0.56,
                    help="PIG seconds of the Icarus engine's long window")
    args = ap.parse_args()
    options = rtl_engine.RtlOptions(geometry=dataclasses.replace(MT29F4G08ABADA, blocks=128))
    rtl_engine.run_rtl(window(1.0, 0.1)[0], options)  # the build, untimed
    run, metres = window(1.0, args.seconds)
    t0 = time.perf_counter()
    golden.run(run.header, run.counts, run.imu)
    model = metres / (time.perf_counter() - t0)
    verilator = at_speed("verilator", 1.0, 0.5, args.seconds, options)
    # the same engine through cocotb on Verilator: what the C++ harness buys
    cocotb_verilator = at_speed("cocotb-verilator", 1.0, 0.5, args.cocotb_seconds, options)
    icarus = (at_speed("icarus", 1.0, 0.06, args.icarus_seconds, options)
              if "icarus" in available_simulators() else None)
    idle = bench_idle(clocks=2 * 10**6, repeats=2)
    out = {
        "date": datetime.now(UTC).strftime("%Y-%m-%d"), "machine": platform.machine(),
        "cores": os.cpu_count(), "model_m_per_s": round(model, 1),
        "verilator": verilator, "cocotb_verilator": cocotb_verilator, "icarus": icarus,
        "verilator_vs_real_time": round(verilator["m_per_s"] / 0.5, 3),
        "harness_idle_clocks_per_s": round(idle["harness"]),
        "bare_idle_clocks_per_s": round(idle["bare"]),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(f"full-system speed ({out['date']}, {out['machine']}, {out['cores']} cores), "
          f"metres of pipeline per wall second:")
    print(f"  model engine          {model:>10,.1f}")
    print(f"  rtl engine, Verilator {verilator['m_per_s']:>10.4f}  "
          f"({out['verilator_vs_real_time']:.2f}x real time at 0.5 m/s, "
          f"{verilator['clocks_per_s']:,.0f} clocks/s of the {rtl_engine.CLOCK_HZ} Hz clock)")
    print(f"  rtl engine, cocotb on Verilator {cocotb_verilator['m_per_s']:>10.4f}  "
          f"({cocotb_verilator['clocks_per_s']:,.0f} clocks/s)")
    if icarus is not None:
        print(f"  rtl engine, Icarus    {icarus['m_per_s']:>10.4f}  "
              f"({icarus['clocks_per_s']:,.0f} clocks/s)")
    print(f"  Verilator harness idle {out['harness_idle_clocks_per_s']:,} clocks/s, bare "
          f"Verilator loop {out['bare_idle_clocks_per_s']:,} clocks/s")


if __name__ == "__main__":
    main()
