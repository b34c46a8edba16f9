"""PageBuffer in amaranth.sim: the 2112 bytes it sends for a page, against the host's
finishing of the same main area (CRC-32 and spare area with BCH parity:
odoscope.host.image.finish_pages); back-pressure; the other buffer written while one is
sent; a page sent again from the start."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from odoscope.host import image
from odoscope.host.format import PAGE_DATA_SIZE, PAGE_SIZE
from odoscope.rtl.page_buffer import PageBuffer


def expected_page(head: np.ndarray, stored: np.ndarray, body_end: int) -> np.ndarray:
    page = np.full(PAGE_SIZE, 0xFF, np.uint8)
    page[: len(head)] = head
    page[len(head):body_end] = stored[len(head):body_end]
    return image.finish_pages(page)


def run(pages, *, ready=lambda t: True, fill_other=None, restart_at=None):
    """Fill both buffers, then send each of ``pages`` = (buf, head bytes, body_end) in
    turn; ``fill_other``: bytes written to the other buffer while a page is sent;
    ``restart_at``: a clock of the first page at which ``start`` is given again.
    Returns the stored bytes of both buffers, the pages received and, per page, the
    clocks at which ``valid`` was low after the first byte."""
    rng = np.random.default_rng(1)
    stored = rng.integers(0, 256, (2, PAGE_DATA_SIZE), dtype=np.uint8)
    dut = PageBuffer()
    got, gaps = [], []

    async def tb(ctx):
        for b in range(2):
            for a in range(PAGE_DATA_SIZE):
                ctx.set(dut.w_en, 1)
                ctx.set(dut.w_buf, b)
                ctx.set(dut.w_addr, a)
                ctx.set(dut.w_data, int(stored[b, a]))
                await ctx.tick()
        ctx.set(dut.w_en, 0)
        t = 0
        for k, (buf, head, body_end) in enumerate(pages):
            ctx.set(dut.buf, buf)
            ctx.set(dut.head_len, len(head))
            ctx.set(dut.body_end, body_end)
            ctx.set(dut.start, 1)
            await ctx.tick()
            ctx.set(dut.start, 0)
            data, low, clock = [], [], 0
            while len(data) < PAGE_SIZE:
                addr = ctx.get(dut.head_addr)
                ctx.set(dut.head_data, int(head[addr]) if addr < len(head) else 0x5A)
                if fill_other is not None and clock < PAGE_DATA_SIZE:
                    ctx.set(dut.w_en, 1)
                    ctx.set(dut.w_buf, 1 - buf)
                    ctx.set(dut.w_addr, clock)
                    ctx.set(dut.w_data, int(fill_other[clock]))
                else:
                    ctx.set(dut.w_en, 0)
                r = ready(t)
                ctx.set(dut.page.ready, r)
                if k == 0 and clock == restart_at:
                    ctx.set(dut.start, 1)
                    data = []
                elif ctx.get(dut.page.valid):
                    if r:
                        data.append(ctx.get(dut.page.payload))
                elif data:
                    low.append(len(data))
                await ctx.tick()
                ctx.set(dut.start, 0)
                t += 1
                clock += 1
            ctx.set(dut.w_en, 0)
            got.append(np.array(data, np.uint8))
            gaps.append(low)
            for _ in range(3):
                assert not ctx.get(dut.page.valid)
                await ctx.tick()
            assert not ctx.get(dut.busy)
            if fill_other is not None:
                stored[1 - buf] = fill_other

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return stored, got, gaps


def test_a_data_page_is_header_body_padding_crc_and_spare():
    head = np.arange(24, dtype=np.uint8) + 100
    initial = np.random.default_rng(1).integers(0, 256, (2, PAGE_DATA_SIZE), dtype=np.uint8)
    _, got, gaps = run([(0, head, 24 + 42 * 48), (1, head, 24 + 7 * 48)])
    assert np.array_equal(got[0], expected_page(head, initial[0], 24 + 42 * 48))
    assert np.array_equal(got[1], expected_page(head, initial[1], 24 + 7 * 48))
    # the stream pauses only after each 512-byte sector, while its parity is stored
    for low in gaps:
        assert sorted(set(low)) == [512, 1024, 1536, 2048]
        assert all(low.count(k) == 14 for k in (512, 1024, 1536, 2048))


def test_a_page_without_body_and_with_a_long_header():
    head = np.random.default_rng(2).integers(0, 256, 168, dtype=np.uint8)
    initial = np.random.default_rng(1).integers(0, 256, (2, PAGE_DATA_SIZE), dtype=np.uint8)
    _, got, _ = run([(1, head, 168)])
    assert np.array_equal(got[0], expected_page(head, initial[1], 168))
    assert np.all(got[0][168:2044] == 0xFF)


@pytest.mark.parametrize("seed", [3, 4])
def test_back_pressure_and_the_other_buffer_written_meanwhile(seed):
    rng = np.random.default_rng(seed)
    pattern = rng.random(20_000) < 0.4
    other = rng.integers(0, 256, PAGE_DATA_SIZE, dtype=np.uint8)
    head = rng.integers(0, 256, 24, dtype=np.uint8)
    initial = np.random.default_rng(1).integers(0, 256, (2, PAGE_DATA_SIZE), dtype=np.uint8)
    _, got, _ = run([(0, head, 2040), (1, head, 2040)], ready=lambda t: bool(pattern[t]),
                    fill_other=other)
    assert np.array_equal(got[0], expected_page(head, initial[0], 2040))
    assert np.array_equal(got[1], expected_page(head, other, 2040))


def test_start_again_sends_the_page_again_from_its_first_byte():
    head = np.arange(24, dtype=np.uint8)
    initial = np.random.default_rng(1).integers(0, 256, (2, PAGE_DATA_SIZE), dtype=np.uint8)
    _, got, _ = run([(0, head, 500)], restart_at=700)
    assert np.array_equal(got[0], expected_page(head, initial[0], 500))
