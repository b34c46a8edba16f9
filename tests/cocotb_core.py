"""cocotb testbench of the sampling core (generated Verilog) against the golden model.

Loaded inside the simulator by tests/test_cocotb_core.py; parameters come in through
the environment: N_ODOMETERS, SEED. Every test compares the records the RTL emits with
the golden model's records for the same encoder stimulus, bit for bit.
"""

from __future__ import annotations

import itertools
import os

import cocotb
import numpy as np
from cocotb.clock import Clock
from cocotb.triggers import ClockCycles, ReadOnly, RisingEdge

from odoscope.host.format import SessionHeader, Status
from odoscope.rtl.quadrature import latency
from odoscope.sim import golden
from odoscope.sim.encoder import QuadratureWaveform, expected_stream
from odoscope.sim.quadrature_bus import QuadratureSource
from odoscope.sim.stream_bus import ByteStreamSink
from odoscope.sim.streams import CountStream, ImuStream

N = int(os.environ.get("N_ODOMETERS", "3"))
SEED = int(os.environ.get("SEED", "1"))
FILTER = 3
LAT = latency(FILTER)
IMU_TIMEOUT = 3000


def session(sd: int, enable_mask: int | None = None) -> SessionHeader:
    return SessionHeader(N, sd, (80000.0,) * N, tuple(360.0 * i / N for i in range(N)),
                         0.1365, enable_mask=enable_mask)


def waves_from(stream: CountStream, start: int = 4) -> list[QuadratureWaveform]:
    waves = []
    for i in range(stream.n_odometers):
        c, s = stream.edges(i)
        waves.append(QuadratureWaveform.from_counts(c + start + LAT, s, LAT))
    return waves


class TB:
    """Clock, reset, configuration, one armed session, record collection."""

    def __init__(self, dut) -> None:
        self.dut = dut
        self.started = False

    async def reset(self) -> None:
        dut = self.dut
        if not self.started:
            Clock(dut.clk, 20, unit="ns").start()
            self.started = True
        dut.rst.value = 1
        dut.arm.value = 0
        dut.stop.value = 0
        dut.imu_valid.value = 0
        dut.records__ready.value = 0
        dut.enc_a.value = 0
        dut.enc_b.value = 0
        await ClockCycles(dut.clk, 3)
        dut.records__ready.value = 1
        dut.rst.value = 0
        await RisingEdge(dut.clk)

    async def session(self, header: SessionHeader, waves: list[QuadratureWaveform],
                      pause=None, imu: ImuStream | None = None,
                      filter_cycles: int = FILTER) -> np.ndarray:
        """Arm, play ``waves`` (and ``imu``), drain, stop; returns the records received."""
        dut = self.dut
        source = QuadratureSource(dut.clk, dut.enc_a, dut.enc_b, waves)
        source.set_idle()
        dut.sd.value = header.sampling_distance
        dut.enable_mask.value = header.enable_mask
        dut.filter_cycles.value = filter_cycles
        dut.imu_timeout.value = IMU_TIMEOUT
        await ClockCycles(dut.clk, 8)  # let idle levels through the synchronisers
        sink = ByteStreamSink(dut.clk, dut.records__payload, dut.records__valid,
                              dut.records__ready, pause)
        await RisingEdge(dut.clk)
        dut.arm.value = 1  # cycle 0
        play = cocotb.start_soon(source.run(0))
        cocotb.start_soon(sink.run())
        imu_task = cocotb.start_soon(self._imu(imu)) if imu is not None else None
        await RisingEdge(dut.clk)
        dut.arm.value = 0
        await play
        if imu_task is not None:
            await imu_task
        await ClockCycles(dut.clk, LAT + 4)
        record_bytes = header.record.size
        for _ in range(200_000):
            await RisingEdge(dut.clk)
            await ReadOnly()
            done = len(sink.data) == int(dut.records_written.value) * record_bytes
            if done and not dut.records__valid.value:
                break
        await RisingEdge(dut.clk)
        dut.stop.value = 1
        sink.stop()
        await RisingEdge(dut.clk)
        dut.stop.value = 0
        self.n_cycles = source.last_cycle + LAT + 8
        return np.frombuffer(bytes(sink.data), header.record.dtype)

    async def _imu(self, imu: ImuStream) -> None:
        dut = self.dut
        now = 0
        for k, c in enumerate(imu.cycle.tolist()):
            await ClockCycles(dut.clk, c - now)
            now = c
            dut.imu_roll.value = int(imu.roll[k : k + 1].view(np.uint32)[0])
            dut.imu_pitch.value = int(imu.pitch[k : k + 1].view(np.uint32)[0])
            dut.imu_yaw.value = int(imu.yaw[k : k + 1].view(np.uint32)[0])
            dut.imu_counter.value = int(imu.counter[k])
            dut.imu_valid.value = 1
            await RisingEdge(dut.clk)
            now += 1
            dut.imu_valid.value = 0


def expected(header, waves, n_cycles, imu=None) -> np.ndarray:
    errors = np.concatenate([w.error_cycles for w in waves]) if waves else None
    return golden.run(header, expected_stream(waves, n_cycles), imu,
                      imu_timeout_cycles=IMU_TIMEOUT, qep_error_cycles=errors)


def compare(got: np.ndarray, want: np.ndarray, what: str) -> None:
    for k, (g, w) in enumerate(zip(got, want, strict=False)):
        assert g == w, f"{what} (seed {SEED}): record {k} differs\n rtl    {g}\n golden {w}"
    assert len(got) == len(want), (
        f"{what} (seed {SEED}): {len(got)} records, golden {len(want)}; first extra: "
        f"{got[len(want)] if len(got) > len(want) else want[len(got)]}")


async def check(dut, header, waves, what, min_records=1, **kw) -> np.ndarray:
    tb = TB(dut)
    await tb.reset()
    got = await tb.session(header, waves, **kw)
    want = expected(header, waves, tb.n_cycles, kw.get("imu"))
    assert len(want) >= min_records, f"{what}: stimulus too short ({len(want)} records)"
    compare(got, want, what)
    return got


def rng(k: int) -> np.random.Generator:
    return np.random.default_rng([SEED, k])


@cocotb.test()
async def test_constant_speed(dut):
    stream = CountStream(np.full((40, N), 6), 48)
    await check(dut, session(16), waves_from(stream), "constant speed", 10)


@cocotb.test()
async def test_random_speeds(dut):
    stream = CountStream(rng(1).integers(0, 9, (60, N)), 64)
    await check(dut, session(13), waves_from(stream), "random speeds", 10)


@cocotb.test()
async def test_one_odometer_stalled(dut):
    counts = rng(2).integers(3, 8, (50, N))
    counts[:, 0] = 0
    if N > 1:
        counts[20:35, 1] = 0
    await check(dut, session(11), waves_from(CountStream(counts, 48)), "stalled odometer", 10)


@cocotb.test()
async def test_all_stalled(dut):
    counts = np.zeros((30, N), int)
    counts[:3] = 2
    got = await check(dut, session(20), waves_from(CountStream(counts, 48)), "all stalled", 0)
    assert len(got) == 0


@cocotb.test()
async def test_reverse_travel(dut):
    counts = np.concatenate([np.full((15, N), 6), np.full((30, N), -6), np.full((15, N), 5)])
    counts += rng(3).integers(-1, 2, counts.shape)
    got = await check(dut, session(12), waves_from(CountStream(counts, 48)), "reverse", 10)
    assert np.any(got["status"] & Status.REVERSE)


@cocotb.test()
async def test_simultaneous_arrivals(dut):
    stream = CountStream(np.full((30, N), 5), 40)
    got = await check(dut, session(10), waves_from(stream), "simultaneous", 10)
    assert np.all(got["trigger_mask"] == (1 << N) - 1)


@cocotb.test()
async def test_glitches_shorter_than_filter(dut):
    waves = waves_from(CountStream(np.full((30, N), 3), 64))
    r = rng(4)
    for i, w in enumerate(waves):
        gaps = np.flatnonzero(np.diff(w.cycle) > 12)
        for g in r.choice(gaps, size=min(6, len(gaps)), replace=False):
            waves[i] = waves[i].with_glitch(int(w.cycle[g]) + 4, int(r.integers(1, FILTER)),
                                            "a" if r.random() < 0.5 else "b")
    await check(dut, session(9), waves, "glitches", 5)


@cocotb.test()
async def test_illegal_transitions(dut):
    waves = waves_from(CountStream(np.full((40, N), 4), 64))
    r = rng(5)
    for i in range(N):
        for k in sorted(r.choice(np.arange(5, len(waves[i].count_cycles) - 5, 7), 3,
                                 replace=False), reverse=True):
            waves[i] = waves[i].with_illegal(int(k))
    got = await check(dut, session(9), waves, "illegal transitions", 5)
    assert np.any(got["status"] & Status.QEP_ERROR)
    assert int(dut.qep_error_flags.value) == (1 << N) - 1


@cocotb.test()
async def test_maximum_edge_rate(dut):
    # a steady encoder at the documented limit, one edge every FILTER/2 clocks on average
    # (2 counts per 3 clocks, A and B alternating), so each channel holds exactly FILTER
    assert FILTER == 3
    stream = CountStream(np.full((300, N), 2), 3)
    got = await check(dut, session(40), waves_from(stream), "maximum edge rate", 5)
    assert int(got["long"][-1, 0]) >= 40 * len(got) - 40


@cocotb.test()
async def test_sd_changed_between_runs(dut):
    tb = TB(dut)
    await tb.reset()
    for sd in (7, 19, 3):
        stream = CountStream(rng(sd).integers(0, 5, (30, N)), 48)
        waves = waves_from(stream)
        got = await tb.session(session(sd), waves)
        compare(got, expected(session(sd), waves, tb.n_cycles), f"Sd {sd}")


@cocotb.test()
async def test_enable_mask(dut):
    mask = 0b10 if N > 1 else 1
    counts = rng(6).integers(0, 6, (40, N))
    await check(dut, session(9, enable_mask=mask), waves_from(CountStream(counts, 48)),
                "enable mask", 5)


@cocotb.test()
async def test_back_pressure_without_loss(dut):
    r = rng(7)
    pause = (bool(x) for x in itertools.cycle(r.random(997) < 0.4))
    stream = CountStream(r.integers(0, 4, (60, N)), 64)
    got = await check(dut, session(10), waves_from(stream), "back-pressure", 10, pause=pause)
    assert not np.any(got["status"] & Status.OVERFLOW)


@cocotb.test()
async def test_overflow_is_counted_and_flagged(dut):
    tb = TB(dut)
    await tb.reset()
    header = session(4)
    # ready low for long stretches while samples keep coming: the FIFO must overflow
    pause = (bool(x) for x in itertools.cycle([True] * 3000 + [False] * 400))
    waves = waves_from(CountStream(np.full((120, N), 4), 40))
    got = await tb.session(header, waves, pause=pause)
    want = expected(header, waves, tb.n_cycles)
    idx = got["sample_index"].astype(np.int64)
    assert len(got) < len(want) and np.all(np.diff(idx) >= 1)
    assert int(dut.overflow_count.value) == len(want) - len(got)
    keep = want[idx]
    gap = np.diff(np.concatenate([[-1], idx])) > 1
    keep["status"] = keep["status"] | np.where(gap, int(Status.OVERFLOW), 0).astype(np.uint16)
    compare(got, keep, "overflow")
    assert np.any(got["status"] & Status.OVERFLOW)


@cocotb.test()
async def test_imu_words_latched_with_fresh_and_stale(dut):
    r = rng(8)
    stream = CountStream(np.full((60, N), 3), 64)
    cycles = np.sort(r.choice(np.arange(20, 3200), 25, replace=False))
    cycles = cycles[np.concatenate([[True], np.diff(cycles) > 2])]
    imu = ImuStream(cycles, r.normal(0, 90, len(cycles)), r.normal(0, 5, len(cycles)),
                    r.uniform(-180, 180, len(cycles)), np.arange(len(cycles)) + 1000)
    got = await check(dut, session(10), waves_from(stream), "IMU", 10, imu=imu)
    assert np.any(got["imu_fresh"] == 1) and np.any(got["imu_fresh"] == 0)
