"""Benchmark: the Verilator harness's clocks per second of ``odoscope_top`` (3
odometers, idle after the NAND start-up) for three builds side by side: the C++ at -O2
(the harness's choice), at -O3, and Verilator's ``--threads 2`` at -O2. Best of three
interleaved runs of 2 x 10^6 clocks each."""

from __future__ import annotations

import os
import platform
import time
from datetime import UTC, datetime

import odoscope.sim.rtl_harness as harness
from odoscope.host.format import NandGeometry
from odoscope.host.onfi import ArrayTiming
from odoscope.rtl.top import top_verilog
from odoscope.sim.nand import NandChip

CLOCK_HZ = 921_600
CLOCKS = 2_000_000


def main() -> None:
    text, _ = top_verilog(3, clock_hz=CLOCK_HZ, link_baud=230_400, imu_baud=230_400,
                          recorder={"max_blocks": 64, "max_pages_per_block": 64})
    variants = {"-O2": ("-O2", harness.VERILATOR_FLAGS), "-O3": ("-O3", harness.VERILATOR_FLAGS),
                "-O2 --threads 2": ("-O2", (*harness.VERILATOR_FLAGS, "--threads", "2"))}
    saved = harness.CXX_OPT, harness.VERILATOR_FLAGS
    benches = {}
    for name, (cxx, flags) in variants.items():
        harness.CXX_OPT, harness.VERILATOR_FLAGS = cxx, flags
        lib = harness.build_harness(text, "odoscope_top", name="flags" + cxx + str(len(flags)))
        h = harness.RtlHarness(lib, CLOCK_HZ)
        h.reset(4)
        nand = harness.NandAtPins(h, NandChip(NandGeometry(2048, 64, 4, 32),
                                        array=ArrayTiming().scaled(0.02)))
        harness.run_with_nand(h, nand, int(0.05 * CLOCK_HZ))
        benches[name] = (h, nand)
    harness.CXX_OPT, harness.VERILATOR_FLAGS = saved
    best = dict.fromkeys(benches, 0.0)
    for _ in range(3):
        for name, (h, nand) in benches.items():
            start, t0 = h.cycle, time.perf_counter()
            harness.run_with_nand(h, nand, start + CLOCKS)
            best[name] = max(best[name], CLOCKS / (time.perf_counter() - t0))
    print(f"harness builds of odoscope_top, idle clocks/s ({datetime.now(UTC):%Y-%m-%d}, "
          f"{platform.machine()}, {os.cpu_count()} cores):")
    for name, rate in best.items():
        print(f"  {name:<16} {rate:>12,.0f}")


if __name__ == "__main__":
    main()
