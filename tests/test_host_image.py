"""The image writer: pages, sessions and flash images exactly as the gateware writes them."""

import dataclasses
import zlib

import numpy as np
import pytest

from odoscope.host import bch
from odoscope.host import format as F  # noqa: N812
from odoscope.host.image import (
    FlashImage,
    build_data_page,
    build_end_page,
    build_header_page,
    crc32_main,
    pack_data_pages,
    session_end_for,
    write_image,
)
from odoscope.host.reader import read_image

P = F.PAGE_SIZE
SMALL = F.NandGeometry(blocks=8)


def header(n: int = 3, **kw) -> F.SessionHeader:
    kw.setdefault("session_id", 0xC0FFEE)
    return F.SessionHeader(n, 800, (80000.0,) * n, tuple(360.0 * i / n for i in range(n)),
                           0.125, **kw)


def records(h: F.SessionHeader, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rec = np.zeros(count, h.record.dtype)
    rec["sample_index"] = np.arange(count)
    rec["timestamp"] = np.cumsum(rng.integers(1, 10**6, count))
    rec["position"] = np.arange(1, count + 1)
    rec["long"] = rng.integers(-(2**31), 2**31, (count, h.n_odometers))
    rec["status"] = rng.integers(0, 16, count)
    return rec


def check_page(page: np.ndarray) -> None:
    """CRC of the main area, marker and reserved bytes FFh, BCH parity of each sector."""
    assert page.shape == (P,) and page.dtype == np.uint8
    assert zlib.crc32(page[:2044].tobytes()) == int.from_bytes(page[2044:2048].tobytes(),
                                                               "little")
    assert crc32_main(page) == int.from_bytes(page[2044:2048].tobytes(), "little")
    assert np.all(page[2048:2050] == 0xFF) and np.all(page[2102:] == 0xFF)
    assert np.array_equal(page[2050:2102], bch.encode_pages(page[None, :2048])[0])


def test_session_header_round_trips_through_its_page(tmp_path):
    h = header(8, pipe_outer_diameter_m=0.25, firmware_id=0x01020304)  # exact in f32
    path = tmp_path / "run.img"
    write_image(path, h, records(h, 5))
    back = read_image(path).header
    assert back == h
    check_page(build_header_page(h))


def test_unused_slots_are_erased_and_every_page_has_crc_and_ecc():
    h = header()
    pages = pack_data_pages(h, records(h, 43))
    body_end = 24 + 1 * h.record.size
    assert np.all(pages[1, body_end:2044] == 0xFF)
    for p in pages:
        check_page(p)
    head = pages[:, :24].copy().view(F.DATA_PAGE_HEADER.dtype)[:, 0]
    assert head["page_seq"].tolist() == [0, 1] and head["record_count"].tolist() == [42, 1]
    assert head["page_flags"].tolist() == [0, F.PAGE_FLAG_LAST]
    assert head["first_sample"].tolist() == [0, 42]
    assert np.array_equal(build_data_page(h, 7, records(h, 3), last=True)[24:24 + 3 * 48],
                          records(h, 3).view(np.uint8))


def test_the_session_end_page_holds_the_counters():
    h = header(4)
    rec = records(h, 100)
    rec = rec[rec["sample_index"] != 50]  # one sample dropped
    end = session_end_for(h, rec, 3, qep_error_counts=(1, 0, 2, 0), bad_blocks=2)
    assert (end.samples, end.records_written, end.overflow_count, end.data_pages) == \
        (100, 99, 1, 3)
    assert end.flags == F.EndFlag.IMU_SEEN and end.session_id == 0xC0FFEE
    page = build_end_page(end)
    check_page(page)
    raw = np.frombuffer(page[: F.SESSION_END.size].tobytes(), F.SESSION_END.dtype)[0]
    assert int(raw["magic"]) == F.SESSION_END_MAGIC
    assert F.SessionEnd.unpack(raw) == end
    with pytest.raises(ValueError, match="qep_error_counts needs one value per odometer"):
        session_end_for(h, rec, 3, qep_error_counts=(1, 2))


def test_write_image_is_a_fresh_chip_dump_of_one_session(tmp_path):
    h = header()
    rec = records(h, 100)
    path = tmp_path / "run.img"
    assert write_image(path, h, rec) == 1 + 3 + 1
    pages = np.fromfile(path, np.uint8).reshape(-1, P)
    for p in pages:
        check_page(p)
    assert pages[0, :4].tobytes() == b"ODOS" and pages[4, :4].tobytes() == b"ODOE"
    assert write_image(path, h, rec, end=False) == 4
    assert write_image(path, h, rec, layout="data") == 5
    assert path.stat().st_size == 5 * F.PAGE_DATA_SIZE


def test_a_flash_image_appends_sessions_like_the_logger(tmp_path):
    flash = FlashImage(SMALL)
    h = header()
    a = flash.append_session(h, records(h, 42 * 3))
    b = flash.append_session(h, records(h, 10, seed=1), end=False)
    assert (a.header_row, a.data_rows, a.end_row, a.session_id) == (0, (1, 2, 3), 4, 0)
    assert (b.header_row, b.data_rows, b.end_row, b.session_id) == (5, (6,), None, 5)
    assert flash.next_free_row() == 7 and flash.rows_used() == 7
    page = flash.page(1)
    assert page[8:12].view("<u4")[0] == 0  # the session id is the header's row address
    assert np.all(flash.page(100) == 0xFF)
    assert len(flash.tobytes()) == 7 * P and len(flash.tobytes("data")) == 7 * 2048
    assert len(flash.tobytes(whole_chip=True)) == SMALL.raw_size
    image = read_image_of(flash, tmp_path)
    assert [s.session_id for s in image.sessions] == [0, 5]


def read_image_of(flash, tmp_path, **kw):
    path = tmp_path / "flash.img"
    flash.dump(path)
    return read_image(path, **kw)


def test_programming_only_clears_bits_and_erasing_sets_them():
    flash = FlashImage(SMALL)
    page = np.full(P, 0xF0, np.uint8)
    flash.program(3, page)
    flash.program(3, np.full(P, 0x3C, np.uint8))
    assert np.all(flash.page(3) == 0x30)
    flash.erase(0)
    assert np.all(flash.page(3) == 0xFF)
    with pytest.raises(ValueError, match=r"row 512 is outside 0\.\.511"):
        flash.program(512, page)


def test_factory_bad_blocks_are_marked_and_skipped():
    flash = FlashImage(SMALL, factory_bad_blocks=[0, 1])
    for row in (0, 1, 64, 65):
        assert flash.page(row)[2048] == 0x00
    w = flash.append_session(header(), records(header(), 42))
    assert w.header_row == 128
    with pytest.raises(ValueError, match="row 3 is in factory bad block 0"):
        flash.program(3, np.zeros(P, np.uint8))
    with pytest.raises(ValueError, match="block 1 is a factory bad block"):
        flash.erase(1)


def test_a_failed_program_marks_the_block_and_moves_on(tmp_path):
    flash = FlashImage(SMALL)
    h = header()
    rec = records(h, 42 * 70)
    w = flash.append_session(h, rec, program_failures=[3], failed_page="erased")
    assert w.failed_rows == (3,) and w.data_rows[:3] == (1, 2, 64)
    assert flash.page(0)[2048] == 0x00 and 0 in flash.marked_bad
    assert np.all(flash.page(3) == 0xFF) and w.end.program_failures == 1
    assert w.end.bad_blocks == 1
    image = read_image_of(flash, tmp_path)
    assert np.array_equal(image.records, rec) and image.report.n_bad_pages == 0


def test_power_loss_tears_one_page_and_writes_nothing_after(tmp_path):
    flash = FlashImage(SMALL)
    h = header()
    w = flash.append_session(h, records(h, 42 * 10), power_loss_at=4, seed=3)
    assert w.torn_row == 4 and w.end is None and w.end_row is None and w.records == 42 * 3
    torn = flash.page(4)
    intact = pack_data_pages(dataclasses.replace(h, session_id=0), records(h, 42 * 10),
                             last=False)[3]
    assert np.all(torn & intact == intact) and not np.array_equal(torn, intact)
    assert np.all(flash.page(5) == 0xFF)
