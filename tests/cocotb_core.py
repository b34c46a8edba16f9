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


def waves_from(stream: CountStream, start: int = 4, lat: int = LAT) -> list[QuadratureWaveform]:
    """Encoder waveforms whose counts reach the counters as ``stream``, ``start`` clocks
    late, through decoders of latency ``lat``."""
    waves = []
    for i in range(stream.n_odometers):
        c, s = stream.edges(i)
        waves.append(QuadratureWaveform.from_counts(c + start + lat, s, lat))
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
                      filter_cycles: int = FILTER,
                      imu_timeout: int = IMU_TIMEOUT) -> np.ndarray:
        """Arm, play ``waves`` (and ``imu``), drain, stop; returns the records received."""
        sink = await self.start(header, waves, pause, imu, filter_cycles, imu_timeout)
        await self.play_done()
        await self.drain(sink, header)
        await self.stop()
        return np.frombuffer(bytes(sink.data), header.record.dtype)

    async def start(self, header: SessionHeader, waves: list[QuadratureWaveform],
                    pause=None, imu: ImuStream | None = None, filter_cycles: int = FILTER,
                    imu_timeout: int = IMU_TIMEOUT) -> ByteStreamSink:
        """Configure, arm (cycle 0) and start playing; returns the running sink."""
        dut = self.dut
        source = QuadratureSource(dut.clk, dut.enc_a, dut.enc_b, waves)
        source.set_idle()
        dut.sd.value = header.sampling_distance
        dut.enable_mask.value = header.enable_mask
        dut.filter_cycles.value = filter_cycles
        dut.imu_timeout.value = imu_timeout
        await ClockCycles(dut.clk, 8)  # let idle levels through the synchronisers
        sink = ByteStreamSink(dut.clk, dut.records__payload, dut.records__valid,
                              dut.records__ready, pause)
        await RisingEdge(dut.clk)
        dut.arm.value = 1  # cycle 0
        self.tasks = [cocotb.start_soon(source.run(0))]
        cocotb.start_soon(sink.run())
        if imu is not None:
            self.tasks.append(cocotb.start_soon(self._imu(imu)))
        await RisingEdge(dut.clk)
        dut.arm.value = 0
        self.source = source
        return sink

    async def play_done(self) -> None:
        """Wait for the stimulus to end and its last counts to pass the decoders."""
        for task in self.tasks:
            await task
        await ClockCycles(self.dut.clk, LAT + 4)
        self.n_cycles = self.source.last_cycle + LAT + 8

    async def drain(self, sink: ByteStreamSink, header: SessionHeader) -> None:
        """Wait until every record written has been received and the core is idle."""
        dut = self.dut
        for _ in range(200_000):
            await RisingEdge(dut.clk)
            await ReadOnly()
            complete = len(sink.data) == int(dut.records_written.value) * header.record.size
            if complete and not dut.busy.value:
                break
        else:
            raise AssertionError(f"seed {SEED}: the record stream did not drain")
        sink.stop()
        await RisingEdge(dut.clk)  # out of the read-only phase

    async def stop(self) -> None:
        dut = self.dut
        dut.stop.value = 1
        await RisingEdge(dut.clk)
        dut.stop.value = 0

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


def expected(header, waves, n_cycles, imu=None, imu_timeout=IMU_TIMEOUT) -> np.ndarray:
    errors = np.concatenate([w.error_cycles for w in waves]) if waves else None
    return golden.run(header, expected_stream(waves, n_cycles), imu,
                      imu_timeout_cycles=imu_timeout, qep_error_cycles=errors)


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
    want = expected(header, waves, tb.n_cycles, kw.get("imu"),
                    kw.get("imu_timeout", IMU_TIMEOUT))
    assert len(want) >= min_records, (
        f"{what} (seed {SEED}): stimulus too short ({len(want)} records)")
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
async def test_dense_counts_with_the_filter_off(dut):
    # up to one count per clock on every odometer, random direction (so reversals and
    # counts in the triggering clock on all odometers), random enable mask
    r = rng(10)
    counts = r.choice([-1, 0, 1], (1500, N), p=[0.2, 0.2, 0.6])
    mask = int(r.integers(1, 1 << N))
    stream = CountStream(counts, 1)
    waves = waves_from(stream, lat=latency(0))
    got = await check(dut, session(60, enable_mask=mask), waves, "dense", 5, filter_cycles=0)
    assert not np.any(got["status"] & Status.OVERFLOW), f"seed {SEED}"


@cocotb.test()
async def test_one_odometer_stalled(dut):
    counts = rng(2).integers(3, 8, (50, N))
    counts[:, 0] = 0
    if N > 1:
        counts[20:35, 1] = 0
    await check(dut, session(11), waves_from(CountStream(counts, 48)), "stalled odometer", 10)


@cocotb.test()
async def test_all_stalled(dut):
    # every odometer stalls for 30 steps between two stretches of motion
    counts = np.full((50, N), 4)
    counts[10:40] = 0
    got = await check(dut, session(20), waves_from(CountStream(counts, 48)), "all stalled", 4)
    t = got["timestamp"].astype(int)
    assert not np.any((t > 10 * 48 + LAT + 4) & (t <= 40 * 48)), f"seed {SEED}: sample in stall"
    assert np.any(t > 40 * 48), f"seed {SEED}: no sample after the stall"


@cocotb.test()
async def test_reverse_travel(dut):
    counts = np.concatenate([np.full((15, N), 6), np.full((30, N), -6), np.full((15, N), 5)])
    counts += rng(3).integers(-1, 2, counts.shape)
    got = await check(dut, session(12), waves_from(CountStream(counts, 48)), "reverse", 10)
    assert np.any(got["status"] & Status.REVERSE), f"seed {SEED}"


@cocotb.test()
async def test_simultaneous_arrivals(dut):
    stream = CountStream(np.full((30, N), 5), 40)
    got = await check(dut, session(10), waves_from(stream), "simultaneous", 10)
    assert np.all(got["trigger_mask"] == (1 << N) - 1), f"seed {SEED}"


@cocotb.test()
async def test_forward_and_reverse_in_one_clock(dut):
    # odometer 0 forward and odometer 1 backward at the same rate reach +Sd and -Sd in
    # the same clocks: forward wins, both are in the mask
    if N < 2:
        return
    counts = np.zeros((40, N), int)
    counts[:, 0], counts[:, 1] = 5, -5
    got = await check(dut, session(10), waves_from(CountStream(counts, 40)), "fwd+rev", 10)
    assert np.all(got["trigger_mask"] == 0b11) and not np.any(got["status"] & Status.REVERSE), (
        f"seed {SEED}")
    assert got["position"][-1] == len(got), f"seed {SEED}"


@cocotb.test()
async def test_glitches_shorter_than_filter(dut):
    header = session(9)
    waves = waves_from(CountStream(np.full((30, N), 3), 64))
    clean = expected(header, waves, 30 * 64 + 40)
    r = rng(4)
    placed = 0
    for i in range(N):
        w = waves[i]
        # before the edge that triggers a sample, where a counted glitch would move it
        triggers = clean["timestamp"][(clean["trigger_mask"] >> i) & 1 == 1].astype(int)
        spots = [int(t) - LAT - FILTER - 5 for t in triggers]
        gaps = np.flatnonzero(np.diff(w.cycle) > 12)  # and in random quiet stretches
        spots += [int(w.cycle[g]) + 4 for g in r.choice(gaps, size=min(4, len(gaps)),
                                                         replace=False)]
        for at in spots:
            try:
                w = w.with_glitch(at, int(r.integers(1, FILTER)), "ab"[int(r.integers(2))])
                placed += 1
            except ValueError:
                continue  # too close to a transition
        waves[i] = w
    assert placed >= 4 * N, f"seed {SEED}: only {placed} glitches placed"
    await check(dut, header, waves, "glitches", 5)


@cocotb.test()
async def test_illegal_transitions(dut):
    waves = waves_from(CountStream(np.full((40, N), 4), 64))
    r = rng(5)
    for i in range(N):
        for k in sorted(r.choice(np.arange(5, len(waves[i].count_cycles) - 5, 7), 3,
                                 replace=False), reverse=True):
            waves[i] = waves[i].with_illegal(int(k))
    got = await check(dut, session(9), waves, "illegal transitions", 5)
    assert np.any(got["status"] & Status.QEP_ERROR), f"seed {SEED}"
    assert int(dut.qep_error_flags.value) == (1 << N) - 1, f"seed {SEED}"
    counts = int(dut.qep_error_counts.value)
    width = len(dut.qep_error_counts) // N
    got_counts = [(counts >> (width * i)) & ((1 << width) - 1) for i in range(N)]
    assert got_counts == [len(w.error_cycles) for w in waves], f"seed {SEED}: {got_counts}"


@cocotb.test()
async def test_maximum_edge_rate(dut):
    # a steady encoder at the documented limit, one edge every FILTER/2 clocks on average
    # (2 counts per 3 clocks, A and B alternating), so each channel holds exactly FILTER
    assert FILTER == 3
    stream = CountStream(np.full((300, N), 2), 3)
    got = await check(dut, session(40), waves_from(stream), "maximum edge rate", 5)
    assert int(got["long"][-1, 0]) >= 40 * len(got) - 40, f"seed {SEED}"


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
    assert not np.any(got["status"] & Status.OVERFLOW), f"seed {SEED}"


@cocotb.test()
async def test_overflow_is_counted_and_flagged(dut):
    tb = TB(dut)
    await tb.reset()
    header = session(4)
    # ready low for long stretches while samples keep coming: the buffer fills (its
    # whole records plus the held one), then samples are dropped; illegal transitions
    # during the drops must reach the next record written
    pause = (bool(x) for x in itertools.cycle([True] * 3000 + [False] * 400))
    waves = waves_from(CountStream(np.full((120, N), 4), 40))
    for i in range(N):
        for k in (40, 120, 200, 300):
            waves[i] = waves[i].with_illegal(k + 3 * i)
    got = await tb.session(header, waves, pause=pause)
    want = expected(header, waves, tb.n_cycles)
    idx = got["sample_index"].astype(np.int64)
    capacity = 1024 // header.record.size + 1
    assert len(got) < len(want) and np.all(np.diff(idx) >= 1), f"seed {SEED}"
    assert idx[:capacity].tolist() == list(range(capacity)) and idx[capacity] > capacity, (
        f"seed {SEED}: the first drop should come after {capacity} records: {idx[:30]}")
    assert int(dut.overflow_count.value) == len(want) - len(got), f"seed {SEED}"
    # each kept record: its own fields, OVERFLOW after a gap, and the QEP errors of the
    # samples dropped since the previous record
    keep = want[idx].copy()
    prev = np.concatenate([[-1], idx[:-1]])
    qep = (want["status"] & int(Status.QEP_ERROR)) != 0
    for k, (a, b) in enumerate(zip(prev.tolist(), idx.tolist(), strict=True)):
        if b - a > 1:
            keep["status"][k] |= int(Status.OVERFLOW)
            if qep[a + 1 : b].any():
                keep["status"][k] |= int(Status.QEP_ERROR)
    compare(got, keep, "overflow")
    assert np.any(got["status"] & Status.OVERFLOW), f"seed {SEED}"
    dropped_qep = [qep[a + 1 : b].any() for a, b in zip(prev, idx, strict=True) if b - a > 1]
    assert any(dropped_qep), f"seed {SEED}: no QEP error fell on a dropped sample"


@cocotb.test()
async def test_imu_words_latched_with_fresh_and_stale(dut):
    r = rng(8)
    timeout = 150
    header = session(10)
    waves = waves_from(CountStream(np.full((60, N), 3), 64))
    t = expected(header, waves, 60 * 64 + 40)["timestamp"].astype(int)
    # packets one clock before a sample (visible), in a sample's own clock (not yet),
    # exactly the timeout before a sample (not stale) and one clock more (stale)
    cycles = sorted({t[1] - 1, t[3], t[5] - timeout, t[8] - timeout - 1,
                     *r.choice(np.arange(t[9], t[-1]), 6, replace=False).tolist()})
    cycles = [c for c, d in zip(cycles, [*cycles[1:], 1 << 40], strict=True) if d - c > 2]
    imu = ImuStream(np.array(cycles), r.normal(0, 90, len(cycles)),
                    r.normal(0, 5, len(cycles)), r.uniform(-180, 180, len(cycles)),
                    np.arange(len(cycles)) + 1000)
    got = await check(dut, header, waves, "IMU", 10, imu=imu, imu_timeout=timeout)
    stale = (got["status"] & Status.IMU_STALE) != 0
    have = got["imu_counter"] != 0
    assert np.any(got["imu_fresh"] == 1) and np.any(got["imu_fresh"] == 0), f"seed {SEED}"
    assert np.any(stale & have) and np.any(~stale & have), f"seed {SEED}: no timeout case"
    assert not stale[5] and stale[8], f"seed {SEED}: timeout boundary"


@cocotb.test()
async def test_sessions_never_mix(dut):
    # session 1 ends with its records still buffered (the reader stalls); an arm then is
    # refused; once drained, session 2 starts clean: no records, IMU packet or QEP
    # flags of session 1
    tb = TB(dut)
    await tb.reset()
    first = session(8)
    waves1 = waves_from(CountStream(np.full((30, N), 4), 48))
    waves1[0] = waves1[0].with_illegal(20)
    imu1 = ImuStream(np.array([100, 400]), np.array([10.0, 11.0]), np.array([1.0, 2.0]),
                     np.array([30.0, 31.0]), np.array([7, 8]))
    hold = [True]
    sink = await tb.start(first, waves1, pause=iter(lambda: hold[0], None), imu=imu1)
    await tb.play_done()
    await tb.stop()
    assert dut.busy.value, f"seed {SEED}: nothing buffered"
    await RisingEdge(dut.clk)
    dut.arm.value = 1
    await RisingEdge(dut.clk)
    dut.arm.value = 0
    await ReadOnly()
    assert not dut.armed.value, f"seed {SEED}: arm accepted while busy"
    await RisingEdge(dut.clk)
    hold[0] = False
    await tb.drain(sink, first)
    got1 = np.frombuffer(bytes(sink.data), first.record.dtype)
    compare(got1, expected(first, waves1, tb.n_cycles, imu1), "session 1")
    second = session(11)
    waves2 = waves_from(CountStream(rng(9).integers(0, 6, (40, N)), 48))
    got2 = await tb.session(second, waves2)
    compare(got2, expected(second, waves2, tb.n_cycles), "session 2")
    assert int(dut.qep_error_flags.value) == 0, f"seed {SEED}"
