"""SamplingCore in amaranth.sim against the golden model, bit for bit."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.host.format import SessionHeader
from odoscope.rtl.core import SamplingCore
from odoscope.rtl.quadrature import latency
from odoscope.sim import golden
from odoscope.sim.encoder import QuadratureWaveform, expected_stream
from odoscope.sim.streams import CountStream

FILTER = 2


def random_stream(rng, n, steps, period, reverse=False):
    """Counts slow enough for the byte stream to keep up (a record is 40 + 4 N bytes)."""
    hi = period // 8
    lo = -hi if reverse else 0
    return CountStream(rng.integers(lo, hi + 1, (steps, n)), period)


def simulate_core(n, sd, waves, n_cycles, enable_mask=None, ready=lambda t: True):
    dut = SamplingCore(n)
    levels = [w.levels(n_cycles + 1) for w in waves]
    out = bytearray()

    async def tb(ctx):
        ctx.set(dut.sd, sd)
        ctx.set(dut.enable_mask, (1 << n) - 1 if enable_mask is None else enable_mask)
        ctx.set(dut.filter_cycles, FILTER)
        ctx.set(dut.imu_timeout, 1000)
        for t in range(n_cycles + 60 * 16 * 4):
            ctx.set(dut.arm, t == 0)
            if t <= n_cycles:
                ctx.set(dut.enc_a, sum(int(lv[t, 0]) << i for i, lv in enumerate(levels)))
                ctx.set(dut.enc_b, sum(int(lv[t, 1]) << i for i, lv in enumerate(levels)))
            r = ready(t)
            ctx.set(dut.records.ready, r)
            if r and ctx.get(dut.records.valid):
                out.append(ctx.get(dut.records.payload))
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    header = SessionHeader(n, sd, (80000.0,) * n, tuple(360.0 * i / n for i in range(n)), 0.1,
                           enable_mask=enable_mask)
    return header, np.frombuffer(bytes(out), header.record.dtype)


def waves_for(stream, shift=8):
    lat = latency(FILTER)
    waves = []
    for i in range(stream.n_odometers):
        c, s = stream.edges(i)
        waves.append(QuadratureWaveform.from_counts(c + shift + lat, s, lat))
    return waves


@pytest.mark.parametrize("seed,n,reverse", [(1, 3, False), (2, 4, True), (3, 1, False)])
def test_core_matches_golden_model(seed, n, reverse):
    rng = np.random.default_rng(seed)
    stream = random_stream(rng, n, 40, 64, reverse)
    waves = waves_for(stream)
    n_cycles = stream.n_cycles + 20
    header, got = simulate_core(n, 9, waves, n_cycles)
    want = golden.run(header, expected_stream(waves, n_cycles))
    assert len(want) > 5
    assert np.array_equal(got, want)


def test_odometer_count_is_checked(refused):
    refused(lambda: SamplingCore(0), "n_odometers must be in 1..16, not 0")
    refused(lambda: SamplingCore(17), "n_odometers must be in 1..16, not 17")


def test_core_matches_golden_model_under_back_pressure_with_an_enable_mask():
    rng = np.random.default_rng(7)
    stream = random_stream(rng, 3, 40, 64)
    waves = waves_for(stream)
    n_cycles = stream.n_cycles + 20
    stall = rng.random(n_cycles + 60 * 16 * 4) < 0.5
    header, got = simulate_core(3, 7, waves, n_cycles, enable_mask=0b101,
                                ready=lambda t: not stall[t])
    want = golden.run(header, expected_stream(waves, n_cycles))
    assert len(want) > 5
    assert np.array_equal(got, want)
