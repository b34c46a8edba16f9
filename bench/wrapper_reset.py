"""Benchmark: what the registered reset of the simulation wrapper buys. Two Verilator
harness builds of ``odoscope_system`` (3 odometers, the engine's 921.6 kHz clock), with
``rst`` through a register (the engine's build) and with ``rst`` as the clock domain's
reset input, idle after the NAND start-up, side by side: best of three interleaved runs
of 2 x 10^6 clocks each (docs/system.md)."""

from __future__ import annotations

import os
import platform
import time
from datetime import UTC, datetime

from odoscope.host.format import NandGeometry
from odoscope.host.onfi import ArrayTiming
from odoscope.sim import rtl_engine
from odoscope.sim.nand import NandChip
from odoscope.sim.rtl_harness import NandAtPins, RtlHarness, build_harness, run_with_nand
from odoscope.sim.rtl_system import system_verilog

CLOCKS = 2_000_000


def main() -> None:
    clock = rtl_engine.CLOCK_HZ
    benches = {}
    for registered in (True, False):
        text, _ = system_verilog(3, clock_hz=clock, link_baud=rtl_engine.LINK_BAUD,
                                 imu_baud=rtl_engine.IMU_BAUD, registered_reset=registered)
        lib = build_harness(text, "odoscope_system", name=f"system3-reset{int(registered)}")
        h = RtlHarness(lib, clock)
        h.reset(4)
        nand = NandAtPins(h, NandChip(NandGeometry(2048, 64, 4, 32),
                                      array=ArrayTiming().scaled(0.02)))
        run_with_nand(h, nand, int(0.05 * clock))
        benches[registered] = (h, nand)
    best = dict.fromkeys(benches, 0.0)
    for _ in range(3):
        for key, (h, nand) in benches.items():
            start, t0 = h.cycle, time.perf_counter()
            run_with_nand(h, nand, start + CLOCKS)
            best[key] = max(best[key], CLOCKS / (time.perf_counter() - t0))
    print(f"odoscope_system idle clocks/s ({datetime.now(UTC):%Y-%m-%d}, {platform.machine()}, "
          f"{os.cpu_count()} cores): rst through a register {best[True]:,.0f}, rst as the "
          f"domain's reset input {best[False]:,.0f} ({best[True] / best[False]:.2f}x)")


if __name__ == "__main__":
    main()
