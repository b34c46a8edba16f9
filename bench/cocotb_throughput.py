"""Benchmark: simulated throughput of the cocotb testbench on Icarus and Verilator.

Run by ``make bench``. Builds the 3-odometer core for each simulator from scratch in
build/bench/sim/ (cold build time reported apart), then runs every scenario of
tests/cocotb_core.py on each, alternating the simulators ``--repeat`` times, and
reports simulated clock cycles per wall-clock second (cocotb's own sim time and real
time per test, summed; 50 MHz clock). Icarus and Verilator are measured side by side
in one run, so their ratio is the figure to quote on a shared machine.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from odoscope.rtl.export import core_verilog
from odoscope.sim import hdl

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
CLOCK_NS = 20.0
COLD_BUILD = ROOT / "build" / "bench" / "sim"


def totals(results: Path) -> tuple[float, float, int]:
    """(simulated ns, wall s, failures) over the testcases of a cocotb results file."""
    sim_ns = wall = 0.0
    failures = 0
    for case in ET.parse(results).iter("testcase"):
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        sim_ns += float(props.get("sim_time_duration", 0.0))
        wall += float(case.get("time", 0.0))
        failures += len(case.findall("failure")) + len(case.findall("error"))
    return sim_ns, wall, failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--odometers", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    sims = hdl.available_simulators()
    missing = [s for s in hdl.SIMULATORS if s not in sims]
    if missing:
        print(f"cocotb_throughput: not installed: {', '.join(missing)} (make test installs "
              f"them)", file=sys.stderr)
        return 1
    text, _ = core_verilog(args.odometers)
    shutil.rmtree(COLD_BUILD, ignore_errors=True)
    built = {}
    for sim in sims:
        t = time.perf_counter()
        built[sim] = hdl.build(sim, text, "odoscope_core", f"core{args.odometers}",
                               root=COLD_BUILD)  # cold, apart from the test suite's cache
        built[sim] += (time.perf_counter() - t,)
    best: dict[str, tuple[float, float]] = {}
    env = {"N_ODOMETERS": str(args.odometers), "SEED": "1"}
    for _ in range(args.repeat):
        for sim in sims:
            runner, build_dir, _ = built[sim]
            results = hdl.run(runner, build_dir, "odoscope_core", "cocotb_core", TESTS, env)
            sim_ns, wall, failures = totals(results)
            if failures:
                print(f"cocotb_throughput: {failures} cocotb test(s) failed on {sim}",
                      file=sys.stderr)
                return 1
            if sim not in best or wall < best[sim][1]:
                best[sim] = (sim_ns, wall)
    print(f"cocotb testbench (tests/cocotb_core.py, all scenarios), {args.odometers} "
          f"odometers, best of {args.repeat} alternating runs\n")
    print("| simulator | cold build (s) | simulated cycles | wall (s) | cycles/s |")
    print("| --- | ---: | ---: | ---: | ---: |")
    rate = {}
    for sim in sims:
        sim_ns, wall = best[sim]
        cycles = sim_ns / CLOCK_NS
        rate[sim] = cycles / wall
        print(f"| {sim} | {built[sim][2]:.1f} | {cycles:,.0f} | {wall:.2f} | "
              f"{rate[sim]:,.0f} |")
    if "icarus" in rate and "verilator" in rate:
        print(f"\nVerilator / Icarus: {rate['verilator'] / rate['icarus']:.2f}x (wall time "
              f"includes the Python testbench and bus models)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
