"""BchEncoder in amaranth.sim: parity equal to the host encoder and to bchlib (the kernel's
lib/bch.c) bit for bit, back-to-back sectors, gaps in valid, start, shifting out."""

import bchlib
import numpy as np
import pytest
from amaranth.back import verilog
from amaranth.sim import Simulator

from odoscope.host import bch
from odoscope.rtl.bch import BchEncoder, byte_step

REF = bchlib.BCH(t=8, m=13)


def parity_bytes(word: int, nbytes: int) -> bytes:
    """The ``parity`` port as bytes: byte k in bits 8k..8k+7."""
    return bytes(word >> (8 * k) & 0xFF for k in range(nbytes))


def run(dut: BchEncoder, steps):
    """Drive one clock per step, ``steps`` a list of dicts of input values (missing: 0);
    return per clock, after its edge, (parity bytes, parity_byte, done)."""
    out = []

    async def tb(ctx):
        for step in steps:
            for name in ("start", "data", "valid", "shift"):
                ctx.set(getattr(dut, name), step.get(name, 0))
            await ctx.tick()
            out.append((parity_bytes(ctx.get(dut.parity), dut.code.ecc_bytes),
                        ctx.get(dut.parity_byte), ctx.get(dut.done)))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return out


def byte_steps(sector, rng=None, gap=0.0, start=True):
    """One step per data byte, with idle clocks (valid low, garbage on data) before a byte
    with probability ``gap``; ``start`` with the first byte."""
    steps = []
    for i, byte in enumerate(sector):
        while rng is not None and rng.random() < gap:
            steps.append({"data": int(rng.integers(256))})
        steps.append({"data": int(byte), "valid": 1, "start": int(start and i == 0)})
    return steps


def test_the_parallel_step_is_the_host_code():
    """The symbolic 8-bit step, applied byte by byte in Python, gives the host parity."""
    code = bch.default_code()
    step = byte_step(code.generator)
    sector = np.random.default_rng(1).integers(0, 256, 512, dtype=np.uint8)
    r = 0
    for byte in sector.tolist():
        r = sum((((r & sm).bit_count() ^ (byte & dm).bit_count()) & 1) << i
                for i, (sm, dm) in enumerate(step))
    assert r.to_bytes(13, "big") == bch.encode(sector[None])[0].tobytes()


def test_random_sectors_equal_host_and_bchlib():
    rng = np.random.default_rng(2)
    sectors = rng.integers(0, 256, (3, 512), dtype=np.uint8)
    sectors[0] = 0xFF  # all FF: parity is not FF
    dut = BchEncoder()
    steps, ends = [], []
    for s in sectors:  # back to back: the next sector's first byte in the clock after
        steps += byte_steps(s, start=False)
        ends.append(len(steps) - 1)
    steps += [{}]
    out = run(dut, steps)
    host = bch.encode(sectors)
    for s, end, expected in zip(sectors, ends, host, strict=True):
        parity, _, done = out[end]
        assert parity == expected.tobytes() == REF.encode(bytes(s))
        assert done == 1
    # done for one clock per back-to-back sector; the last one holds it while idle
    assert [i for i, o in enumerate(out) if o[2]] == [*ends, ends[-1] + 1]


def test_valid_gaps_and_start_mid_sector():
    rng = np.random.default_rng(3)
    sectors = rng.integers(0, 256, (2, 512), dtype=np.uint8)
    junk = rng.integers(0, 256, 100, dtype=np.uint8)
    dut = BchEncoder()
    steps = byte_steps(junk, start=False)  # an abandoned partial sector, then start
    steps += byte_steps(sectors[0], rng, gap=0.3)
    first = len(steps) - 1
    steps += [{}] * 3  # parity and done hold while idle
    steps += [{"start": 1}, *byte_steps(sectors[1], rng, gap=0.5, start=False)]
    steps += [{}]
    out = run(dut, steps)
    host = bch.encode(sectors)
    assert out[first][0] == host[0].tobytes() and out[first][2] == 1
    assert out[first + 3] == out[first]
    assert out[-1][0] == host[1].tobytes() and out[-1][2] == 1
    assert not any(done for _, _, done in out[first + 4:-2])


def test_parity_shifts_out_byte_by_byte_and_the_next_sector_starts_clean():
    rng = np.random.default_rng(4)
    sectors = rng.integers(0, 256, (2, 512), dtype=np.uint8)
    dut = BchEncoder()
    steps = [{"shift": 1}] * 2  # ignored before a sector is complete
    steps += [*byte_steps(sectors[0][:10], start=True), {"shift": 1}]
    steps += byte_steps(sectors[0][10:], start=False)
    end = len(steps) - 1
    steps += [{"shift": 1}] * 6 + [{}] + [{"shift": 1}] * 8  # 14 shifts, one idle clock
    steps += byte_steps(sectors[1], start=False)  # no start: done starts a new sector
    steps += [{}]
    out = run(dut, steps)
    host = bch.encode(sectors)
    shifted = [out[end][1]] + [o[1] for o in out[end + 1:end + 7] + out[end + 8:end + 14]]
    assert bytes(shifted) == host[0].tobytes()
    assert all(o[2] for o in out[end:end + 16])  # done holds while shifting
    assert out[end + 15][0] == bytes(13)  # all shifted out
    assert out[-1][0] == host[1].tobytes()


@pytest.mark.parametrize(("m", "t", "data_bytes"), [(5, 1, 2), (5, 2, 2), (13, 4, 16),
                                                    (8, 4, 8), (10, 3, 20)])
def test_other_codes_equal_host_and_bchlib(m, t, data_bytes):
    """Small codes, parity of less than a byte (5 bits) or not whole bytes (52 bits)."""
    rng = np.random.default_rng(m * t)
    sectors = rng.integers(0, 256, (4, data_bytes), dtype=np.uint8)
    dut = BchEncoder(m, t, data_bytes)
    steps, ends = [], []
    for s in sectors:
        steps += byte_steps(s, rng, gap=0.2, start=False)
        ends.append(len(steps) - 1)
    out = run(dut, [*steps, {}])
    ref = bchlib.BCH(t=t, m=m)
    for s, end, expected in zip(sectors, ends, dut.code.encode(sectors), strict=True):
        assert out[end][0] == expected.tobytes() == ref.encode(bytes(s))


def test_bad_parameters_are_refused(refused):
    refused(lambda: BchEncoder(m=4), "m must be in 5..15, not 4")
    refused(lambda: BchEncoder(t=0), "t must be at least 1 with m * t below 2**m - 1 = 8191, "
            "not 0")
    refused(lambda: BchEncoder(data_bytes=0), "data_bytes must be at least 1, not 0")
    refused(lambda: BchEncoder(data_bytes=1011),
            "1011 data bytes and 104 parity bits exceed the code length 2**13 - 1 = 8191 bits")
    refused(lambda: BchEncoder(prim_poly=0x2019),
            "prim_poly must be a primitive polynomial of degree 13, not 0x2019")


def test_converts_to_verilog():
    text = verilog.convert(BchEncoder(), name="bch_encoder", emit_src=False)
    assert "module bch_encoder" in text
    for port in ("start", "data", "valid", "shift", "parity", "parity_byte", "done"):
        assert port in text
