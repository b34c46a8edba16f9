"""Benchmark: simulated pipeline metres per wall-clock second of the DAQ engines.

The first ``--seconds`` of PIG time of the paper's test circuit (3 odometers, slip
preset ``paper``, Sd 10 mm), recorded in one run by:

- the model engine (the golden model, vectorised numpy) at the engine's scaled clock;
- the RTL engine (sim/rtl_engine.py: the whole gateware in the Verilator harness, the
  NAND chip model and the MTi-30 emulator in Python), with the records checked equal to
  the golden model's; its Verilator build is made first and not timed.

Reported: metres of pipeline per wall second for each, the RTL engine against real time
(the PIG's 0.5 m/s) and the harness's clocks per second. Also the idle clocks per second
of the harness against a bare Verilator loop of odoscope_top (``bench_idle``).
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
from odoscope.sim.pig import simulate_run
from odoscope.sim.rtl_harness import bench_idle
from odoscope.sim.streams import CountStream

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "build" / "bench" / "system_speed.json"


def part_of_a_lap(seconds: float):
    run = simulate_run("paper-test-circuit", laps=1, n_odometers=3, seed=1,
                       clock_hz=rtl_engine.CLOCK_HZ, step_s=rtl_engine.STEP_S)
    k = int(seconds / rtl_engine.STEP_S)
    run.counts = CountStream(run.counts.counts[:k], run.counts.period_cycles)
    steps = run.counts.counts[:, 0].astype(np.int64)
    metres = float(np.abs(steps).sum() / run.header.counts_per_m[0])
    return run, metres


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="PIG seconds simulated")
    args = ap.parse_args()
    run, metres = part_of_a_lap(args.seconds)
    options = rtl_engine.RtlOptions(
        geometry=dataclasses.replace(MT29F4G08ABADA, blocks=128))
    # build first (cached), untimed: a run of 0.1 s
    warm, _ = part_of_a_lap(0.1)
    rtl_engine.run_rtl(warm, options)

    t0 = time.perf_counter()
    golden.run(run.header, run.counts, run.imu)
    model_s = time.perf_counter() - t0
    result = rtl_engine.run_rtl(run, options)
    rtl_s = result.wall_s
    idle = bench_idle(clocks=2 * 10**6, repeats=2)
    out = {
        "date": datetime.now(UTC).strftime("%Y-%m-%d"), "machine": platform.machine(),
        "cores": os.cpu_count(), "pig_seconds": args.seconds, "metres": round(metres, 3),
        "model_m_per_s": round(metres / model_s, 1),
        "rtl_m_per_s": round(metres / rtl_s, 3),
        "rtl_vs_real_time": round(metres / rtl_s / 0.5, 3),
        "rtl_clocks_per_s": round(result.clocks / rtl_s),
        "rtl_records": len(result.golden), "rtl_wall_s": round(rtl_s, 1),
        "harness_idle_clocks_per_s": round(idle["harness"]),
        "bare_idle_clocks_per_s": round(idle["bare"]),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(f"full-system speed, {args.seconds:g} s of PIG time ({metres:.2f} m, "
          f"{len(result.golden)} records), {out['date']}, {out['machine']}, "
          f"{out['cores']} cores")
    print(f"  model engine: {out['model_m_per_s']:,.1f} m/s of pipeline per wall second")
    print(f"  rtl engine (Verilator harness, {rtl_engine.CLOCK_HZ} Hz clock): "
          f"{out['rtl_m_per_s']:.3f} m/s = {out['rtl_vs_real_time']:.2f}x real time "
          f"(0.5 m/s), {out['rtl_clocks_per_s']:,} clocks/s including start-up")
    print(f"  harness idle {out['harness_idle_clocks_per_s']:,} clocks/s, bare Verilator "
          f"loop {out['bare_idle_clocks_per_s']:,} clocks/s")


if __name__ == "__main__":
    main()
