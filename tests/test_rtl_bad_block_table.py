"""BadBlockTable in amaranth.sim: every entry written and read back, the read of a block
written in the same clock, the parameter check."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.rtl.bad_block_table import BadBlockTable


def run(depth, steps):
    """``steps``: (write (block, bad) or None, read block) per clock; returns ``bad`` of
    the clock after each read."""
    dut = BadBlockTable(depth)
    out = []

    async def tb(ctx):
        for write, read in steps:
            ctx.set(dut.w_en, write is not None)
            if write is not None:
                ctx.set(dut.w_addr, write[0])
                ctx.set(dut.w_bad, write[1])
            ctx.set(dut.r_addr, read)
            await ctx.tick()
            out.append(ctx.get(dut.bad))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return out


@pytest.mark.parametrize("depth", [1, 7, 64])
def test_every_entry_reads_back(depth):
    bad = np.random.default_rng(depth).random(depth) < 0.3
    steps = [((b, int(bad[b])), 0) for b in range(depth)]
    steps += [(None, b) for b in range(depth)]
    got = run(depth, steps)[depth:]
    assert got == bad.astype(int).tolist()


def test_a_block_written_and_read_in_one_clock_reads_the_new_entry():
    got = run(8, [((3, 0), 0), ((3, 1), 3), ((3, 0), 3), (None, 3)])
    assert got[1:] == [1, 0, 0]


def test_parameters_are_checked(refused):
    refused(lambda: BadBlockTable(0), "max_blocks must be an integer in 1..1048576, not 0")
    refused(lambda: BadBlockTable(True), "max_blocks must be an integer in 1..1048576, not True")
