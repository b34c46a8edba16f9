"""cocotb side of bench/nand_bandwidth.py: the recorder's Verilog against the NAND model
with the chip's real busy times, in two cases.

- ``test_saturated``: one odometer turns fast enough that samples come far faster than
  the flash can take them (the core drops the excess: its overflow count grows); the
  session runs until ``BENCH_PAGES`` data pages are programmed, then stops. Every pin
  event of the chip that matters for timing (command latches, CE#, R/B#) is logged, so
  the time of each page can be split into data load, tPROG, status, erase and gaps.
- ``test_max_user_rate``: every odometer at ``BENCH_SPEED`` counts/s with ``BENCH_SD``
  counts per sample, for ``BENCH_MS`` ms of simulated time: nothing may be dropped.

Both check what was programmed from the chip's array: every data page's CRC-32 and BCH
parity, the page sequence, the record counts, the session-end page.

Environment: ``N_ODOMETERS``, ``CLOCK_HZ``, ``BENCH_OUT`` (JSON file for the results),
``BENCH_PAGES``, ``BENCH_SPACING`` (clocks between counts in the saturated case),
``BENCH_SAT_SD``, ``BENCH_SPEED``, ``BENCH_SD``, ``BENCH_MS``, ``BENCH_BLOCKS``.
The clock is cocotb's GPI clock, and nothing in Python runs per clock: the encoders
and all waits are timers, so the simulator runs freely between events.
"""

from __future__ import annotations

import json
import os
import time
import zlib
from pathlib import Path

import cocotb
import numpy as np
from cocotb.clock import Clock
from cocotb.triggers import Timer
from cocotb.utils import get_sim_time

from odoscope.host import bch, onfi
from odoscope.host import format as fmt
from odoscope.host.format import NandGeometry, SessionHeader
from odoscope.host.onfi import ArrayTiming
from odoscope.sim.nand import NandChip
from odoscope.sim.nand_bus import NandModel

N = int(os.environ.get("N_ODOMETERS", "8"))
CLOCK_HZ = int(os.environ.get("CLOCK_HZ", "50000000"))
PERIOD_NS = 1e9 / CLOCK_HZ
OUT = Path(os.environ.get("BENCH_OUT", "nand_bandwidth.json"))
BLOCKS = int(os.environ.get("BENCH_BLOCKS", "4"))
#: The real chip's block: 64 pages (an erase every 64 programs, as on the MT29F4G08ABADA).
GEOMETRY = NandGeometry(fmt.PAGE_DATA_SIZE, fmt.PAGE_SPARE_SIZE, 64, BLOCKS)
ARRAY = ArrayTiming()  # tPROG 200 us, tBERS 700 us, tR 25 us: unscaled
FILTER = 3
IMU_TIMEOUT = 30_000
RECORD_SIZE = fmt.record_layout(N).size
RPP = fmt.records_per_page(RECORD_SIZE)
GRAY = ((0, 0), (1, 0), (1, 1), (0, 1))  # quadrature states, forward


def header(sd: int) -> SessionHeader:
    return SessionHeader(n_odometers=N, sampling_distance=sd,
                         counts_per_m=tuple(80000.0 for _ in range(N)),
                         angle_deg=tuple(360.0 * i / N for i in range(N)),
                         odometer_radius_m=0.1365, clock_hz=CLOCK_HZ,
                         pipe_outer_diameter_m=0.3239, firmware_id=0x0D05C0DE)


class Probe:
    """The chip, with a log of the pin events the page timing is made of: each command
    latch (WE# rising with CLE high: time, byte), CE# and R/B# changes (time, level)."""

    def __init__(self, chip: NandChip) -> None:
        self.chip = chip
        self.events: list[tuple[float, str, int]] = []
        self.we_n = self.ce_n = self.rb_n = 1
        #: data input cycles that follow one another: how many at each interval (ns)
        #: between their WE# rising edges
        self.din_intervals: dict[float, int] = {}
        self._last_din: float | None = None
        self._after_addr = False

    def step(self, t, ce_n, cle, ale, we_n, re_n, wp_n, io):
        out, rb_n = self.chip.step(t, ce_n, cle, ale, we_n, re_n, wp_n, io)
        if we_n and not self.we_n and not ce_n:  # a latch edge
            if cle:
                self.events.append((t, "cmd", io if io is not None else -1))
                self._last_din, self._after_addr = None, False
            elif ale:
                self._last_din, self._after_addr = None, True
            else:
                if self._after_addr:  # the first data byte after the address
                    self.events.append((t, "din0", 0))
                elif self._last_din is not None:
                    dt = round(t - self._last_din, 1)
                    self.din_intervals[dt] = self.din_intervals.get(dt, 0) + 1
                self._last_din, self._after_addr = t, False
        if ce_n != self.ce_n:
            self.events.append((t, "ce", ce_n))
        if rb_n != self.rb_n:
            self.events.append((t, "rb", rb_n))
        self.we_n, self.ce_n, self.rb_n = we_n, ce_n, rb_n
        return out, rb_n

    def __getattr__(self, name):
        return getattr(self.chip, name)


class Bench:
    def __init__(self, dut) -> None:
        self.dut = dut
        self.chip = NandChip(GEOMETRY, array=ARRAY, seed=1)
        self.probe = Probe(self.chip)
        Clock(dut.clk, PERIOD_NS, unit="ns", impl="gpi").start()
        self.model = NandModel(dut, "nand", self.probe, seed=1, start=False)
        self.encoder_task = None

    def status(self, name: str) -> int:
        return int(getattr(self.dut, f"status__{name}").value)

    async def clocks(self, n: float) -> None:
        await Timer(round(n * PERIOD_NS, 3), "ns", round_mode="round")

    async def wait_for(self, name: str, value: int = 1, limit_us: float = 1e6,
                       poll_us: float = 10) -> None:
        t0 = get_sim_time("us")
        while self.status(name) != value:
            if get_sim_time("us") - t0 > limit_us:
                raise AssertionError(f"status {name} not {value} after {limit_us} us")
            await Timer(poll_us, "us")

    async def reset(self) -> None:
        dut = self.dut
        dut.rst.value = 1
        dut.control__arm.value = 0
        dut.control__stop.value = 0
        dut.control__filter_cycles.value = FILTER
        dut.control__imu_timeout.value = IMU_TIMEOUT
        dut.imu__valid.value = 0
        dut.access__erase_all.value = 0
        dut.access__read_row__valid.value = 0
        dut.access__read_data__ready.value = 1
        dut.enc_a.value = 0
        dut.enc_b.value = 0
        await self.clocks(4.25)  # a quarter clock after the edge: writes never race it
        self.model.start()
        dut.rst.value = 0

    async def arm(self, sd: int) -> float:
        """Arm a session with Sd = ``sd`` counts; returns the time of the arm (ns)."""
        await self.wait_for("can_arm")
        h = header(sd)
        self.dut.control__header.value = int.from_bytes(h.pack().tobytes(), "little")
        await self.clocks(8)
        self.dut.control__arm.value = 1
        t = get_sim_time("ns")
        await self.clocks(1)
        self.dut.control__arm.value = 0
        await self.clocks(1)
        if not self.status("storage__session"):
            raise AssertionError("the arm did not start a session")
        return t

    def play(self, periods_clocks: list[float], phases: list[float]) -> None:
        """Odometer i counts forward once every ``periods_clocks[i]`` clocks from
        ``phases[i]`` clocks on, until :meth:`halt`. Writes land mid-cycle."""

        nxt = [float(p) if periods_clocks[i] else float("inf") for i, p in enumerate(phases)]

        async def run() -> None:
            state = [0] * N
            now = 0.0
            while True:
                t = min(nxt)
                step = max(round(t) - now, 1.0)
                await self.clocks(step)
                now += step
                a = b = 0
                for i in range(N):
                    if periods_clocks[i] and round(nxt[i]) <= now:
                        state[i] = (state[i] + 1) & 3
                        nxt[i] += periods_clocks[i]
                    a |= GRAY[state[i]][0] << i
                    b |= GRAY[state[i]][1] << i
                self.dut.enc_a.value = a
                self.dut.enc_b.value = b

        self.encoder_task = cocotb.start_soon(run())

    def halt(self) -> None:
        if self.encoder_task is not None:
            self.encoder_task.cancel()
            self.encoder_task = None

    async def stop(self) -> float:
        self.halt()
        await self.clocks(64)  # the last edges pass the filters
        self.dut.control__stop.value = 1
        t = get_sim_time("ns")
        await self.clocks(1)
        self.dut.control__stop.value = 0
        await self.wait_for("storage__session", 0, poll_us=5)
        return t

    def counters(self) -> dict[str, int]:
        names = ["core__sample_count", "core__overflow_count", "core__records_written",
                 "storage__data_pages", "storage__lost_records", "storage__program_failures",
                 "storage__erase_failures", "storage__pages_written"]
        return {n.split("__", 1)[1]: self.status(n) for n in names}

    def check_flash(self) -> dict:
        """What is on the array: the session's pages checked (CRC, BCH, sequence)."""
        raw = np.frombuffer(self.chip.raw(), np.uint8).reshape(-1, fmt.PAGE_SIZE)
        magic = raw[:, :4].copy().view("<u4")[:, 0]
        data = np.flatnonzero(magic == fmt.DATA_MAGIC)
        head = raw[data, :fmt.DATA_PAGE_HEADER.size].copy().view(
            fmt.DATA_PAGE_HEADER.dtype)[:, 0]
        crc_ok = sum(zlib.crc32(raw[p, :fmt.PAGE_DATA_SIZE - fmt.CRC_SIZE].tobytes())
                     == int(raw[p, fmt.PAGE_DATA_SIZE - 4:fmt.PAGE_DATA_SIZE].view("<u4")[0])
                     for p in data)
        parity = bch.encode_pages(raw[data, :fmt.PAGE_DATA_SIZE])
        spare = raw[data, fmt.PAGE_DATA_SIZE + fmt.ECC_OFFSET:
                    fmt.PAGE_DATA_SIZE + fmt.ECC_OFFSET + parity.shape[1]]
        ends = np.flatnonzero(magic == fmt.SESSION_END_MAGIC)
        end = {}
        if len(ends):
            e = raw[ends[-1], :fmt.SESSION_END.size].copy().view(fmt.SESSION_END.dtype)[0]
            end = {k: int(e[k]) for k in ("data_pages", "samples", "records_written",
                                          "overflow_count", "lost_records")}
        seq = head["page_seq"].astype(np.int64)
        return {
            "data_pages": len(data),
            "crc_ok": int(crc_ok),
            "bch_ok": int(np.all(parity == spare, axis=1).sum()),
            "records": int(head["record_count"].sum()),
            "seq_in_order": bool(np.array_equal(seq, np.arange(len(seq)))),
            "first_samples": head["first_sample"].astype(np.int64).tolist(),
            "record_counts": head["record_count"].astype(np.int64).tolist(),
            "end_page": end,
            "header_pages": int((magic == fmt.SESSION_MAGIC).sum()),
        }

    def save(self, key: str, result: dict) -> None:
        old = json.loads(OUT.read_text()) if OUT.exists() else {}
        old[key] = result
        OUT.write_text(json.dumps(old, indent=1) + "\n")


def page_timeline(events: list[tuple[float, str, int]]) -> list[dict]:
    """One entry per CE#-low sequence: its commands and the times of its phases (ns):
    ``start`` (first command latch), ``confirm`` (10h/D0h latch), ``ready`` (R/B# back
    high after the confirm), ``end`` (CE# high)."""
    ops: list[dict] = []
    cur: dict | None = None
    for t, kind, v in events:
        if kind == "ce" and v == 0:
            cur = {"cmds": [], "start": None, "din0": None, "confirm": None, "ready": None,
                   "low": t}
        elif cur is None:
            continue
        elif kind == "cmd":
            cur["cmds"].append(v)
            if cur["start"] is None:
                cur["start"] = t
            if v in (onfi.CMD_PROGRAM_2, onfi.CMD_ERASE_2, onfi.CMD_READ_2):
                cur["confirm"] = t
        elif kind == "din0" and cur["din0"] is None:
            cur["din0"] = t
        elif kind == "rb" and v == 1 and cur["confirm"] is not None and cur["ready"] is None:
            cur["ready"] = t
        elif kind == "ce" and v == 1:
            cur["end"] = t
            first = cur["cmds"][0] if cur["cmds"] else None
            cur["op"] = {onfi.CMD_PROGRAM_1: "program", onfi.CMD_ERASE_1: "erase",
                         onfi.CMD_READ_1: "read"}.get(first, f"{first}")
            ops.append(cur)
            cur = None
    return ops


@cocotb.test()
async def test_saturated(dut):
    pages = int(os.environ.get("BENCH_PAGES", "160"))
    spacing = float(os.environ.get("BENCH_SPACING", "40"))
    sd = int(os.environ.get("BENCH_SAT_SD", "4"))
    wall0 = time.perf_counter()
    b = Bench(dut)
    await b.reset()
    await b.wait_for("storage__ready", limit_us=200_000)
    t_ready = get_sim_time("ns")
    mode = b.chip.timing_mode
    t_arm = await b.arm(sd)
    b.play([spacing] + [0] * (N - 1), [1.0] + [0.0] * (N - 1))
    done = 0
    while done < pages:
        await Timer(100, "us")
        if b.status("storage__data_pages") // 16 != done // 16:
            dut._log.info("%d data pages, %.1f s wall", b.status("storage__data_pages"),
                          time.perf_counter() - wall0)
        done = b.status("storage__data_pages")
    t_stop = await b.stop()
    t_end = get_sim_time("ns")
    wall = time.perf_counter() - wall0
    ops = page_timeline(b.probe.events)
    b.save("saturated", {
        "n_odometers": N, "clock_hz": CLOCK_HZ, "pages_target": pages, "spacing": spacing,
        "sd": sd, "t_ready_ns": t_ready, "t_arm_ns": t_arm, "t_stop_ns": t_stop,
        "t_end_ns": t_end, "wall_s": wall, "timing_mode": mode,
        "counters": b.counters(), "flash": b.check_flash(),
        "ops": [{k: o[k] for k in ("op", "start", "din0", "confirm", "ready", "end", "low")}
                for o in ops if o["op"] in ("program", "erase")],
        "din_intervals": {str(k): v for k, v in sorted(b.probe.din_intervals.items())},
        "nand_steps": b.model.steps,
    })


@cocotb.test()
async def test_max_user_rate(dut):
    speed = float(os.environ.get("BENCH_SPEED", "400000"))  # counts/s per odometer
    sd = int(os.environ.get("BENCH_SD", "80"))
    ms = float(os.environ.get("BENCH_MS", "50"))
    wall0 = time.perf_counter()
    b = Bench(dut)
    await b.reset()
    await b.wait_for("storage__ready", limit_us=200_000)
    t_arm = await b.arm(sd)
    period = CLOCK_HZ / speed  # clocks per count
    b.play([period] * N, [1.0 + period * i / N for i in range(N)])
    for _ in range(10):
        await Timer(ms / 10, "ms")
        dut._log.info("%d records, %d data pages, %.1f s wall",
                      b.status("core__records_written"), b.status("storage__data_pages"),
                      time.perf_counter() - wall0)
    t_stop = await b.stop()
    t_end = get_sim_time("ns")
    wall = time.perf_counter() - wall0
    b.save("max_user_rate", {
        "n_odometers": N, "clock_hz": CLOCK_HZ, "speed_counts_per_s": speed, "sd": sd,
        "ms": ms, "t_arm_ns": t_arm, "t_stop_ns": t_stop, "t_end_ns": t_end, "wall_s": wall,
        "counters": b.counters(), "flash": b.check_flash(), "nand_steps": b.model.steps,
    })
