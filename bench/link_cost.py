"""Benchmark: logic cost of the command link and of the whole logger top on iCE40.

Prints a markdown table (LUT4, flip-flops, ``SB_CARRY``, ``SB_RAM40_4K``) of
:class:`~odoscope.rtl.command_link.CommandLink` (3 odometers, 50 MHz) and of
:class:`~odoscope.rtl.top.Top` (``odoscope_top``: recorder, IMU receiver, command link,
command-line UART, status LED) for 3 and 8 odometers at 50 MHz, 921600 baud on the
command line and 460800 on the IMU, NAND timing mode 5. Same flow, table and command
line as bench/gateware_cost.py (its :func:`run_bench`: ``--only STEM ...``, ``--json``):
Amaranth's Verilog, YoWASP Yosys ``synth_ice40`` run by bench/yosys_run.py in
build/bench/, cells from ``stat -json``. bench/area_breakdown.py splits the top by
block.
"""

from __future__ import annotations

from amaranth.back import verilog
from gateware_cost import Design, run_bench

from odoscope.rtl.command_link import CommandLink
from odoscope.rtl.top import top_verilog

COMMAND = ".venv/bin/python bench/link_cost.py"
CLOCK_HZ = 50_000_000
TOP_OPTIONS = {"clock_hz": CLOCK_HZ, "timing_mode": 5, "link_baud": 921600,
               "imu_baud": 460800}


def designs() -> list[Design]:
    def link() -> str:
        return verilog.convert(CommandLink(3, clock_hz=CLOCK_HZ), name="command_link",
                               emit_src=False)

    rows = [Design("CommandLink(3), 50 MHz", "link_command_link", "command_link", link)]
    for n in (3, 8):
        rows.append(Design(f"Top({n}): odoscope_top, 50 MHz", f"link_top_{n}",
                           "odoscope_top", lambda n=n: top_verilog(n, **TOP_OPTIONS)[0]))
    return rows


def main(argv: list[str] | None = None) -> int:
    return run_bench("link_cost", COMMAND, __doc__.splitlines()[0], designs(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
