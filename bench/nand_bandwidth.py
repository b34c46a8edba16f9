"""Benchmark: sustained logging bandwidth of the recorder on the NAND model, in simulation.

The recorder's Verilog (:func:`odoscope.rtl.recorder.recorder_verilog`, timing modes
0..5, which the model's parameter page offers, so the controller runs in mode 5) on
Verilator, cocotb module bench/cocotb_nand_bandwidth.py, against
:class:`odoscope.sim.nand_bus.NandModel` with the chip's real busy times (tPROG 200 us,
tBERS 700 us, tR 25 us, not scaled) and a small geometry of real blocks (2048 + 64 byte
pages, 64 pages per block, ``--blocks`` blocks).

1. Saturated: one odometer counts every ``--spacing`` clocks with Sd = ``--sat-sd``
   counts, far more samples than the flash can take (the core drops the excess), for
   ``--pages`` data pages. The bandwidth is measured in simulated time over whole
   blocks (from the end of the last program of block 1's predecessor to the end of the
   last program of the last whole block: every 64 programs take one erase, as on the
   real chip), and compared with the chip's tPROG-bound bandwidth::

       B_max = page bytes / (tPROG + page bytes * t_WC)

   page bytes = 2112 (main and spare area, every byte the controller loads), t_WC the
   controller's write cycle in its timing mode at its clock (``BusTiming.write_cycle``
   clocks). The time of a page is split into its phases from the chip's pin events.
2. The highest sample rate a user can configure: 8 odometers at 5 m/s with Sd = 1 mm
   (0.0125 mm per count: Sd = 80 counts, 400,000 counts/s, 5000 records/s of 68
   bytes) for ``--ms`` ms of simulated time: nothing may be dropped (overflow count 0,
   lost records 0), and every record must be on the flash.

Both cases check the programmed pages on the array (CRC-32, BCH parity, page
sequence, record counts, session-end page). Simulated figures are exact (the model
and the design are deterministic); the wall times are single runs on a shared machine
and only say what the benchmark costs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from odoscope.host import format as fmt
from odoscope.host.onfi import TIMING_MODES, ArrayTiming
from odoscope.rtl.nand_bus_engine import bus_timing
from odoscope.rtl.recorder import recorder_verilog
from odoscope.sim import hdl

ROOT = Path(__file__).resolve().parent.parent
HERE = Path(__file__).resolve().parent
OUT = ROOT / "build" / "bench" / "nand_bandwidth"
TOP = "odoscope_recorder"
MODULE = "cocotb_nand_bandwidth"
COMMAND = ".venv/bin/python bench/nand_bandwidth.py"
PAGES_PER_BLOCK = 64
#: rtl/verilator_waivers.vlt scopes its waivers to the core's file names; the same rules
#: as metacomments at the top of the recorder (as tests/test_cocotb_recorder.py does).
LINT_WAIVERS = "".join(f"/* verilator lint_off {rule} */\n" for rule in (
    "DECLFILENAME", "UNUSED", "PROCASSINIT", "WIDTH", "CASEINCOMPLETE"))
#: 0.0125 mm of travel per count (80,000 counts/m).
MM_PER_COUNT = 0.0125


def build(n: int, clock_hz: int, blocks: int):
    text = LINT_WAIVERS + recorder_verilog(
        n, clock_hz=clock_hz, max_timing_mode=5, max_blocks=blocks,
        max_pages_per_block=PAGES_PER_BLOCK)[0]
    t = time.perf_counter()
    runner, build_dir = hdl.build("verilator", text, TOP, f"bench-recorder{n}",
                                  root=OUT / "sim")
    return runner, build_dir, time.perf_counter() - t


def run(runner, build_dir, testcase: str, env: dict[str, str], out: Path) -> tuple[dict, float]:
    out.unlink(missing_ok=True)
    t = time.perf_counter()
    hdl.run(runner, build_dir, TOP, MODULE, HERE, {**env, "BENCH_OUT": str(out)},
            testcase=testcase)
    wall = time.perf_counter() - t
    return json.loads(out.read_text())[testcase.removeprefix("test_")], wall


def breakdown(r: dict) -> dict:
    """Steady-state figures of the saturated run over whole blocks."""
    ops = r["ops"]
    erases = [i for i, o in enumerate(ops) if o["op"] == "erase"]
    # erases[0] is block 0 (before the header page); the last one may start a block the
    # session did not fill: the window ends before it
    if len(erases) < 3:
        raise SystemExit("nand_bandwidth: the saturated run filled no whole block after "
                         "block 0: raise --pages")
    first, last = erases[1], erases[-1]
    window = ops[first:last]
    t0, t1 = ops[first - 1]["end"], ops[last - 1]["end"]
    progs = [o for o in window if o["op"] == "program"]
    ers = [o for o in window if o["op"] == "erase"]
    p = len(progs)
    gaps = sum(o["start"] - prev["end"] for prev, o in zip(ops[first - 1:last - 1], window,
                                                            strict=True))
    phases = {
        "command, address, tADL (80h .. first data byte)":
            sum(o["din0"] - o["start"] for o in progs) / p,
        "data load (first data byte .. 10h)": sum(o["confirm"] - o["din0"] for o in progs) / p,
        "tPROG (10h .. R/B# high)": sum(o["ready"] - o["confirm"] for o in progs) / p,
        "status (R/B# high .. CE# high)": sum(o["end"] - o["ready"] for o in progs) / p,
        "erase (60h .. CE# high), per page": sum(o["end"] - o["start"] for o in ers) / p,
        "gaps (CE# high .. next command)": gaps / p,
    }
    total = (t1 - t0) / p
    return {"pages": p, "erases": len(ers), "window_ns": t1 - t0, "page_ns": total,
            "phases": phases, "rest_ns": total - sum(phases.values()),
            "erase_each_ns": (sum(o["end"] - o["start"] for o in ers) / len(ers)
                              if ers else 0.0),
            "erase_busy_ns": (sum(o["ready"] - o["confirm"] for o in ers) / len(ers)
                              if ers else 0.0)}


def check(flash: dict, counters: dict, what: str, no_drops: bool) -> list[str]:
    problems = []
    n = flash["data_pages"]
    if flash["crc_ok"] != n or flash["bch_ok"] != n:
        problems.append(f"{what}: {n} data pages, {flash['crc_ok']} with a good CRC, "
                        f"{flash['bch_ok']} with good BCH parity")
    if not flash["seq_in_order"]:
        problems.append(f"{what}: page sequence numbers out of order")
    if n != counters["data_pages"] or flash["records"] != counters["records_written"]:
        problems.append(f"{what}: flash holds {n} pages / {flash['records']} records, the "
                        f"status says {counters['data_pages']} / "
                        f"{counters['records_written']}")
    end = flash["end_page"]
    if not end or end["records_written"] != flash["records"]:
        problems.append(f"{what}: session-end page {end}")
    if no_drops:
        if counters["overflow_count"] or counters["lost_records"]:
            problems.append(f"{what}: dropped: overflow {counters['overflow_count']}, lost "
                            f"{counters['lost_records']}")
        if counters["records_written"] != counters["sample_count"]:
            problems.append(f"{what}: {counters['sample_count']} samples, "
                            f"{counters['records_written']} records")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--odometers", type=int, nargs="+", default=[3, 8],
                    help="recorders for the saturated case (the user-rate case is 8)")
    ap.add_argument("--clock-mhz", type=float, default=50.0)
    ap.add_argument("--blocks", type=int, default=4, help="blocks of 64 pages")
    ap.add_argument("--pages", type=int, default=130, help="data pages, saturated case")
    ap.add_argument("--spacing", type=float, default=40.0,
                    help="clocks between counts, saturated case")
    ap.add_argument("--sat-sd", type=int, default=4, help="Sd in counts, saturated case")
    ap.add_argument("--speed-mps", type=float, default=5.0, help="user-rate case")
    ap.add_argument("--sd-mm", type=float, default=1.0, help="user-rate case")
    ap.add_argument("--ms", type=float, default=50.0, help="simulated ms, user-rate case")
    ap.add_argument("--cases", nargs="+", choices=("saturated", "user"),
                    default=["saturated", "user"])
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the numbers here")
    args = ap.parse_args(argv)
    if "verilator" not in hdl.available_simulators():
        print("nand_bandwidth: Verilator is not installed (make test installs it)",
              file=sys.stderr)
        return 1
    clock_hz = round(args.clock_mhz * 1e6)
    if args.pages + 2 > args.blocks * PAGES_PER_BLOCK:
        raise SystemExit(f"nand_bandwidth: {args.pages} pages do not fit {args.blocks} blocks")
    OUT.mkdir(parents=True, exist_ok=True)
    array = ArrayTiming()
    timing = bus_timing(TIMING_MODES[5], clock_hz)
    t_wc = timing.write_cycle * 1e9 / clock_hz
    page_ns = array.t_prog_ns + fmt.PAGE_SIZE * t_wc
    sd_counts = round(args.sd_mm / MM_PER_COUNT)
    speed = args.speed_mps * 1000 / MM_PER_COUNT  # counts/s

    builds, results, problems = {}, {}, []
    saturated = args.odometers if "saturated" in args.cases else []
    for n in sorted(set(saturated) | ({8} if "user" in args.cases else set())):
        builds[n] = build(n, clock_hz, args.blocks)
    for n in saturated:
        runner, build_dir, _ = builds[n]
        env = {"N_ODOMETERS": str(n), "CLOCK_HZ": str(clock_hz),
               "BENCH_BLOCKS": str(args.blocks), "BENCH_PAGES": str(args.pages),
               "BENCH_SPACING": str(args.spacing), "BENCH_SAT_SD": str(args.sat_sd)}
        r, wall = run(runner, build_dir, "test_saturated", env, OUT / f"sat{n}.json")
        r["run_wall_s"] = wall
        r["steady"] = breakdown(r)
        results[f"saturated_{n}"] = r
        problems += check(r["flash"], r["counters"], f"saturated, {n} odometers", False)
    if "user" in args.cases:
        runner, build_dir, _ = builds[8]
        env = {"N_ODOMETERS": "8", "CLOCK_HZ": str(clock_hz), "BENCH_BLOCKS": str(args.blocks),
               "BENCH_SPEED": str(speed), "BENCH_SD": str(sd_counts), "BENCH_MS": str(args.ms)}
        r, wall = run(runner, build_dir, "test_max_user_rate", env, OUT / "user.json")
        r["run_wall_s"] = wall
        results["max_user_rate"] = r
        problems += check(r["flash"], r["counters"], "user rate", True)

    print(f"Command: `{COMMAND}`. Clock {clock_hz / 1e6:g} MHz (not scaled), ONFI timing "
          f"mode {timing.mode}: write cycle t_WC = {timing.write_cycle} clocks = {t_wc:g} ns "
          f"(ONFI minimum {TIMING_MODES[5].tWC:g} ns). NAND model: tPROG "
          f"{array.t_prog_ns / 1e3:g} us, tBERS {array.t_bers_ns / 1e3:g} us, tR "
          f"{array.t_r_ns / 1e3:g} us; {args.blocks} blocks of {PAGES_PER_BLOCK} pages of "
          f"{fmt.PAGE_SIZE} bytes.")
    print()
    print(f"B_max = {fmt.PAGE_SIZE} B / (tPROG + {fmt.PAGE_SIZE} x t_WC) = {fmt.PAGE_SIZE} B "
          f"/ {page_ns / 1e3:.2f} us = {fmt.PAGE_SIZE / page_ns * 1e3:.3f} MB/s "
          f"(with one tBERS per {PAGES_PER_BLOCK} pages: "
          f"{fmt.PAGE_SIZE / (page_ns + array.t_bers_ns / PAGES_PER_BLOCK) * 1e3:.3f} MB/s)")
    if saturated:
        print()
        report_saturated(results, saturated, builds, page_ns, t_wc)
    if "user" in args.cases:
        print()
        report_user(results["max_user_rate"], args.speed_mps, args.sd_mm, sd_counts, speed)
    for p in problems:
        print(f"PROBLEM: {p}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        slim = {k: {kk: vv for kk, vv in v.items() if kk != "ops"} for k, v in results.items()}
        args.json.write_text(json.dumps({"command": COMMAND, "clock_hz": clock_hz,
                                         "results": slim}, indent=1) + "\n")
    return 1 if problems else 0


def report_saturated(results: dict, odometers: list[int], builds: dict, page_ns: float,
                     t_wc: float) -> None:
    print("| saturated | records/page | pages measured | time/page | programmed MB/s | "
          "records/s | bound records/s | % of B_max | overflow (dropped) | sim time | "
          "wall (run) | build |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in odometers:
        r = results[f"saturated_{n}"]
        s = r["steady"]
        rpp = fmt.records_per_page(fmt.record_layout(n).size)
        mbs = fmt.PAGE_SIZE / s["page_ns"] * 1e3
        print(f"| {n} odometers ({fmt.record_layout(n).size} B records) | {rpp} | "
              f"{s['pages']} ({s['erases']} erase{'s' if s['erases'] != 1 else ''}) | "
              f"{s['page_ns'] / 1e3:.2f} us | {mbs:.3f} | {rpp / s['page_ns'] * 1e9:,.0f} | "
              f"{rpp / page_ns * 1e9:,.0f} | {100 * page_ns / s['page_ns']:.1f} % | "
              f"{r['counters']['overflow_count']:,} | {r['t_end_ns'] / 1e6:.1f} ms | "
              f"{r['run_wall_s']:.0f} s | {builds[n][2]:.0f} s |")
    print()
    n0 = odometers[-1]
    s = results[f"saturated_{n0}"]["steady"]
    ideal = fmt.PAGE_SIZE * t_wc
    print(f"Per page, saturated, {n0} odometers, mean over {s['pages']} pages:")
    print()
    print("| phase | time | share |")
    print("| --- | ---: | ---: |")
    for name, v in s["phases"].items():
        print(f"| {name} | {v / 1e3:.2f} us | {100 * v / s['page_ns']:.1f} % |")
    print(f"| total | {s['page_ns'] / 1e3:.2f} us | 100 % |")
    print()
    load = s["phases"]["data load (first data byte .. 10h)"]
    r = results[f"saturated_{n0}"]
    gaps = {float(k): v for k, v in r["din_intervals"].items()}
    programs = sum(o["op"] == "program" for o in r["ops"])
    stalls = {k: v for k, v in gaps.items() if k > t_wc + 0.05}
    print(f"Data load: {load / 1e3:.2f} us from the first data byte to the 10h latch, "
          f"against {fmt.PAGE_SIZE} x t_WC = {ideal / 1e3:.2f} us. Intervals between the "
          f"WE# rising edges of consecutive data cycles over the run's {programs} programs: "
          + ", ".join(f"{k:g} ns x {v:,}" for k, v in sorted(gaps.items()))
          + (f" (per program: {sum(stalls.values()) / programs:.2f} longer than t_WC, "
             f"{sum((k - t_wc) * v for k, v in stalls.items()) / programs / 1e3:.2f} us "
             f"of stalls)" if stalls else "")
          + f". Each erase: {s['erase_each_ns'] / 1e3:.1f} us (R/B# low "
          f"{s['erase_busy_ns'] / 1e3:.1f} us).")


def report_user(r: dict, speed_mps: float, sd_mm: float, sd_counts: int,
                speed: float) -> None:
    c = r["counters"]
    span = (r["t_stop_ns"] - r["t_arm_ns"]) * 1e-9
    print(f"Highest user rate: 8 odometers at {speed_mps:g} m/s, Sd = {sd_mm:g} mm "
          f"= {sd_counts} counts ({speed:,.0f} counts/s):")
    print()
    print("| simulated (arm to stop) | samples | records written | records/s | overflow | "
          "lost | data pages | records on the flash | wall (run) |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print(f"| {span * 1e3:.1f} ms | {c['sample_count']:,} | {c['records_written']:,} | "
          f"{c['records_written'] / span:,.0f} | {c['overflow_count']} | {c['lost_records']} | "
          f"{c['data_pages']} | {r['flash']['records']:,} | {r['run_wall_s']:.0f} s |")


if __name__ == "__main__":
    raise SystemExit(main())
