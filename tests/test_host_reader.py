"""The image reader: every intact page decoded, every bad page reported."""

import atexit
import dataclasses
import re
import shutil
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odoscope.host import format as F  # noqa: N812
from odoscope.host.image import (
    FlashImage,
    build_header_page,
    finish_pages,
    pack_data_pages,
    write_image,
)
from odoscope.host.reader import (
    KEEP_PROBLEMS,
    DecodeReport,
    iter_record_chunks,
    read_image,
    scan_image,
)

P = F.PAGE_SIZE
SMALL = F.NandGeometry(blocks=8)


def header(n: int = 3, **kw) -> F.SessionHeader:
    kw.setdefault("session_id", 0xC0FFEE)
    return F.SessionHeader(n, 800, (80000.0,) * n, tuple(360.0 * i / n for i in range(n)),
                           0.125, **kw)


def records(h: F.SessionHeader, count: int, seed: int = 0, first: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rec = np.zeros(count, h.record.dtype)
    rec["sample_index"] = first + np.arange(count)
    rec["timestamp"] = np.cumsum(rng.integers(1, 10**6, count))
    rec["position"] = np.arange(1, count + 1)
    rec["long"] = rng.integers(-(2**31), 2**31, (count, h.n_odometers))
    rec["imu_roll"] = rng.normal(0, 90, count)
    rec["imu_counter"] = np.arange(count)
    rec["status"] = rng.integers(0, 16, count)
    return rec


def write(tmp_path, h, rec, **kw):
    path = tmp_path / "run.img"
    write_image(path, h, rec, **kw)
    return path


def pages_of(path, size=P) -> np.ndarray:
    data = np.fromfile(path, np.uint8)
    return data[: len(data) // size * size].reshape(-1, size).copy()


def save(path, pages) -> None:
    path.write_bytes(np.asarray(pages, np.uint8).tobytes())


def smash(path, page, offset=100, length=40, size=P):
    """Damage beyond what the ECC corrects: ``length`` bytes of a sector inverted."""
    data = bytearray(path.read_bytes())
    for k in range(length):
        data[page * size + offset + k] ^= 0xFF
    path.write_bytes(bytes(data))


def flip_bits(path, page, bits, size=P):
    data = bytearray(path.read_bytes())
    for b in bits:
        data[page * size + b // 8] ^= 1 << (b % 8)
    path.write_bytes(bytes(data))


def causes(report) -> list[str]:
    return [str(p) for p in report.bad_pages]


# --------------------------------------------------------------------------- basics


@pytest.mark.parametrize("count", [0, 1, 42, 43, 1000])
def test_records_round_trip_exactly(tmp_path, count):
    h = header()
    rec = records(h, count)
    image = read_image(write(tmp_path, h, rec))
    assert np.array_equal(image.records, rec)
    assert image.report.records == count and image.report.n_bad_pages == 0
    assert image.report.data_pages == -(-count // 42)
    assert image.session.complete and image.session.end.records_written == count
    assert image.report.errors == []


def test_chunked_reading_equals_whole_reading(tmp_path):
    h = header(4)
    rec = records(h, 5000)
    path = write(tmp_path, h, rec)
    parts = [r for _, r in iter_record_chunks(path, chunk_pages=7)]
    assert len(parts) > 10
    assert np.array_equal(np.concatenate(parts), rec)


def test_bit_flips_within_the_ecc_are_corrected_and_counted(tmp_path):
    h = header()
    rec = records(h, 42 * 5)
    path = write(tmp_path, h, rec)
    rng = np.random.default_rng(3)
    for page, sector in ((1, 0), (2, 3), (3, 1)):  # 8 bits in one sector, 3 in another
        flip_bits(path, page, sector * 4096 + rng.choice(4096, 8, replace=False))
    flip_bits(path, 4, [9, 5000, 9000])
    image = read_image(path)
    assert np.array_equal(image.records, rec)
    r = image.report
    assert (r.corrected_bits, r.corrected_sectors, r.uncorrectable_sectors) == (27, 6, 0)
    assert r.n_bad_pages == 0


def test_damage_beyond_the_ecc_skips_only_that_page_and_names_it(tmp_path):
    h = header()
    rec = records(h, 42 * 5)
    path = write(tmp_path, h, rec)
    smash(path, 3)
    image = read_image(path)
    assert image.report.n_bad_pages == 1
    problem = image.report.bad_pages[0]
    assert problem.page == 3 and problem.key == "ecc"
    assert problem.cause.startswith("uncorrectable ECC errors in 1 of 4 sectors and CRC mismatch")
    assert image.report.uncorrectable_sectors == 1
    keep = np.ones(len(rec), bool)
    keep[2 * 42 : 3 * 42] = False
    assert np.array_equal(image.records, rec[keep])
    assert image.report.missing_page_seqs == 1 and image.session.missing_ranges == [(2, 2)]


def test_damage_to_the_spare_area_does_not_affect_the_main_area(tmp_path):
    h = header()
    rec = records(h, 100)
    path = write(tmp_path, h, rec)
    data = bytearray(path.read_bytes())
    data[2 * P + 2105] = 0  # a reserved byte
    data[2 * P + 2050] ^= 0x0F  # parity bits: the main area still matches its CRC
    path.write_bytes(bytes(data))
    image = read_image(path)
    assert np.array_equal(image.records, rec) and image.report.n_bad_pages == 0
    assert image.report.corrected_bits == 0
    full = read_image(path, full_ecc=True)  # every page's ECC decoded: the flips counted
    assert np.array_equal(full.records, rec) and full.report.corrected_bits == 4


def test_unknown_magic_and_erased_pages_are_told_apart(tmp_path):
    h = header()
    rec = records(h, 42 * 3)
    path = write(tmp_path, h, rec)
    with open(path, "ab") as f:
        f.write(b"\xff" * P * 2)
        f.write(b"\x00" * P)
    report = read_image(path).report
    assert report.erased_pages == 2
    assert causes(report) == ["page 7: unknown magic 0x00000000"]


def test_erased_sectors_with_flipped_bits_are_erased_not_corrected(tmp_path):
    h = header()
    rec = records(h, 42)
    path = write(tmp_path, h, rec)
    with open(path, "ab") as f:
        f.write(b"\xff" * P * 3)
    rng = np.random.default_rng(1)
    for page in (3, 4):
        flip_bits(path, page, [s * 4096 + int(b) for s in range(4)
                               for b in rng.choice(4096, 8, replace=False)])
    flip_bits(path, 5, [10, 20, 30, 40, 50, 60, 70, 80, 90])  # 9 bits in sector 0: not erased
    report = read_image(path).report
    assert report.erased_pages == 2 and report.erased_bitflips == 64
    assert report.corrected_bits == 0 and report.erased_runs == 1
    assert causes(report) == ["page 5: unknown magic 0xBFEFFBFF"]


def test_truncated_file_keeps_complete_pages(tmp_path):
    h = header()
    rec = records(h, 42 * 3)
    path = write(tmp_path, h, rec)
    path.write_bytes(path.read_bytes()[: -P - 1000])  # the end page and part of page 3
    image = read_image(path)
    assert image.report.truncated_bytes == P - 1000
    assert np.array_equal(image.records, rec[: 42 * 2])
    assert "truncated" in image.report.summary()
    assert "page 3: truncated, 1112 of 2112 bytes present" in image.report.errors


def test_corrupt_header_still_recovers_records(tmp_path):
    h = header()
    rec = records(h, 100)
    path = write(tmp_path, h, rec)
    smash(path, 0, 10)
    image = read_image(path)
    assert image.header is None
    assert np.array_equal(image.records, rec)
    assert any("no intact session header" in e for e in image.report.errors)


def test_unknown_version_is_reported_per_page(tmp_path):
    h = header()
    rec = records(h, 100)
    pages = pack_data_pages(h, rec)
    pages[1, 4] = 9  # format_version
    finish_pages(pages[1])
    path = tmp_path / "v.img"
    path.write_bytes(build_header_page(h).tobytes() + pages.tobytes())
    report = read_image(path).report
    assert causes(report) == [
        "page 2: data page of unsupported format version 9 (this reader knows 1)"]


def test_pages_of_another_session_are_a_session_of_their_own(tmp_path):
    h = header()
    other = F.SessionHeader(3, 800, (80000.0,) * 3, (0, 120, 240), 0.125, session_id=1)
    path = tmp_path / "mix.img"
    path.write_bytes(build_header_page(h).tobytes()
                     + pack_data_pages(h, records(h, 10)).tobytes()
                     + pack_data_pages(other, records(other, 10, seed=1)).tobytes())
    image = read_image(path)
    assert [s.session_id for s in image.sessions] == [0xC0FFEE, 1]
    assert image.session.session_id == 0xC0FFEE and len(image.records) == 10
    assert image.report.selection == ("no complete session among 2: the one with the most data "
                                      "pages, with a header")
    assert len(read_image(path, session=1).records) == 10


def test_without_the_crc_check_every_page_with_a_known_magic_is_taken(tmp_path):
    h = header()
    rec = records(h, 42 * 3)
    path = write(tmp_path, h, rec, layout="data")
    flip_bits(path, 2, [8 * 100 + 3], size=F.PAGE_DATA_SIZE)
    assert len(read_image(path).records) == 42 * 2
    trusted = read_image(path, check_crc=False)
    assert len(trusted.records) == 42 * 3 and trusted.report.n_bad_pages == 0


def test_iter_record_chunks_fills_the_report_before_the_first_chunk(tmp_path):
    h = header()
    path = write(tmp_path, h, records(h, 42 * 3))
    report = DecodeReport()
    chunks = iter_record_chunks(path, report=report)
    _, first = next(chunks)
    assert report.records == 42 * 3 and report.session_id == 0xC0FFEE
    assert len(first) == 42 * 3 and report.sessions[0].complete


def test_empty_or_tiny_file_is_a_clear_error(tmp_path):
    path = tmp_path / "tiny.img"
    path.write_bytes(b"abc")
    with pytest.raises(F.FormatError, match=r"no complete page \(3 bytes; a page is 2112\)"):
        read_image(path)
    with pytest.raises(F.FormatError, match="cannot read"):
        read_image(tmp_path / "missing.img")
    with pytest.raises(F.FormatError, match="is a folder"):
        read_image(tmp_path)


def test_garbage_file_is_a_clear_error(tmp_path):
    path = tmp_path / "garbage.img"
    path.write_bytes(np.random.default_rng(0).bytes(P * 3))
    with pytest.raises(F.FormatError, match="no intact session header and no intact data"):
        read_image(path)


# --------------------------------------------------------------------------- layouts


def test_data_only_dump_is_detected_and_decoded_with_crc_only(tmp_path):
    h = header()
    rec = records(h, 42 * 4)
    path = write(tmp_path, h, rec, layout="data")
    assert path.stat().st_size == 6 * F.PAGE_DATA_SIZE
    image = read_image(path)
    assert image.report.layout == "data" and "multiple of 2048 bytes" in image.report.layout_reason
    assert np.array_equal(image.records, rec)
    flip_bits(path, 2, [800], size=F.PAGE_DATA_SIZE)  # no ECC: one bit loses the page
    image = read_image(path)
    assert causes(image.report)[0].startswith("page 2: CRC mismatch")
    assert len(image.records) == 42 * 3
    assert "no spare area" in image.report.ecc_summary()


def test_layout_is_chosen_by_content_when_the_size_fits_both(tmp_path):
    h = header()
    # 32 raw pages are exactly 33 data pages
    flash = FlashImage(SMALL)
    flash.append_session(h, records(h, 42 * 29), session_id=5)
    path = tmp_path / "both.img"
    raw = flash.tobytes() + b"\xff" * P
    assert len(raw) == 32 * P == 33 * F.PAGE_DATA_SIZE
    path.write_bytes(raw)
    image = read_image(path)
    assert image.report.layout == "raw" and "among the first pages" in image.report.layout_reason
    assert len(image.records) == 42 * 29
    forced = read_image(path, layout="raw")
    assert forced.report.layout_reason == "as asked"
    data = tmp_path / "data.img"
    data.write_bytes(b"".join(raw[k * P : k * P + 2048] for k in range(32))
                     + b"\xff" * 2048)
    assert read_image(data).report.layout == "data"
    with pytest.raises(F.FormatError, match="unknown layout 'nand'"):
        read_image(path, layout="nand")


# --------------------------------------------------------------------------- blocks


def test_factory_bad_blocks_are_counted_not_reported_page_by_page(tmp_path):
    h = header()
    flash = FlashImage(SMALL, factory_bad_blocks=[0, 2])
    w = flash.append_session(h, records(h, 42 * 80))
    assert w.header_row == 64 and w.data_rows[63] == 192  # blocks 0 and 2 skipped
    path = tmp_path / "bad.img"
    flash.dump(path, whole_chip=True)
    image = read_image(path)
    assert len(image.records) == 42 * 80 and image.report.n_bad_pages == 0
    assert image.report.bad_blocks == 2
    assert "bad blocks: 2 skipped" in image.report.ecc_summary()


def test_bad_blocks_of_the_nand_model_are_skipped(tmp_path):
    nand = pytest.importorskip("odoscope.sim.nand")
    h = header()
    chip = nand.NandChip(SMALL, bad_blocks={1: 0, 3: 1}, seed=4)  # marks on page 0, page 1
    model = np.frombuffer(chip.raw(), np.uint8).reshape(-1, P)
    flash = FlashImage(SMALL, factory_bad_blocks=[1, 3])
    flash.append_session(h, records(h, 42 * 100))
    ours = np.frombuffer(flash.tobytes(whole_chip=True), np.uint8).reshape(-1, P).copy()
    for b in (1, 3):
        ours[b * 64 : (b + 1) * 64] = model[b * 64 : (b + 1) * 64]
    path = tmp_path / "model.img"
    save(path, ours)
    image = read_image(path)
    assert len(image.records) == 42 * 100 and image.report.n_bad_pages == 0
    assert image.report.bad_blocks == 2


def test_pages_in_a_block_marked_bad_after_a_program_failure_are_kept(tmp_path):
    h = header()
    rec = records(h, 42 * 20)
    flash = FlashImage(SMALL)
    w = flash.append_session(h, rec, program_failures=[6], failed_page="intact")
    assert w.failed_rows == (6,) and w.data_rows[5] == 64  # page_seq 5 again in block 1
    path = tmp_path / "fail.img"
    flash.dump(path)
    image = read_image(path)
    assert np.array_equal(image.records, rec)
    r = image.report
    assert r.marked_blocks == 1 and r.bad_blocks == 0
    assert r.duplicate_pages == 1 and r.n_bad_pages == 0  # the copy on row 6, identical
    assert image.session.end.program_failures == 1
    # the program failed for good: a torn copy is reported, not an erased block
    flash = FlashImage(SMALL)
    flash.append_session(h, rec, program_failures=[6], failed_page="torn", seed=2)
    flash.dump(path)
    image = read_image(path)
    assert np.array_equal(image.records, rec)
    assert [p.page for p in image.report.bad_pages] == [6]


# --------------------------------------------------------------------------- sessions


def three_sessions(tmp_path, power_loss=True):
    h = header()
    flash = FlashImage(SMALL)
    a = flash.append_session(h, records(h, 42 * 10, seed=1))
    b = flash.append_session(header(4), records(header(4), 38 * 5, seed=2))
    c = flash.append_session(h, records(h, 42 * 7, seed=3),
                             power_loss_at=5 if power_loss else None)
    path = tmp_path / "three.img"
    flash.dump(path, whole_chip=True)
    return path, (a, b, c)


def test_sessions_are_listed_and_the_last_complete_one_is_chosen(tmp_path):
    path, (a, b, c) = three_sessions(tmp_path)
    image = read_image(path)
    assert [s.session_id for s in image.sessions] == [0, 12, 19]
    assert [s.session_id for s in image.sessions] == [a.session_id, b.session_id, c.session_id]
    assert [s.complete for s in image.sessions] == [True, True, False]
    assert image.session.session_id == b.session_id and len(image.records) == 38 * 5
    assert image.report.selection == "the last complete session of 3"
    assert image.header.n_odometers == 4
    lost = image.sessions[2]
    assert lost.status() == f"no end page (power loss?), torn page {c.torn_row}"
    assert lost.records == 42 * 4 and lost.torn_page == c.torn_row == 24
    assert [p.key for p in image.report.bad_pages] == ["torn"]
    path, _ = three_sessions(tmp_path, power_loss=False)
    assert read_image(path).session.session_id == 19


def test_a_session_is_chosen_by_id(tmp_path):
    path, (_, _, c) = three_sessions(tmp_path)
    first = read_image(path, session=0)
    assert first.report.selection == "as asked" and len(first.records) == 42 * 10
    assert np.array_equal(first.records, records(header(), 42 * 10, seed=1))
    parts = [r for _, r in iter_record_chunks(path, session=c.session_id)]
    assert np.array_equal(np.concatenate(parts), records(header(), 42 * 7, seed=3)[: 42 * 4])
    with pytest.raises(F.FormatError, match=r"no session 0x00000007 in this image \(sessions: "
                       r"0x00000000, 0x0000000C, 0x00000013\)"):
        read_image(path, session=7)


def test_power_loss_leaves_a_torn_page_and_no_end_page(tmp_path):
    h = header()
    flash = FlashImage(SMALL)
    w = flash.append_session(h, records(h, 42 * 10), power_loss_at=8, seed=5)
    path = tmp_path / "cut.img"
    flash.dump(path)
    image = read_image(path)
    s = image.session
    assert not s.complete and not s.last_flag and s.torn_page == w.torn_row == 8
    assert len(image.records) == 42 * 7
    assert image.report.bad_pages[0].cause.startswith("torn: fails its checks right after")
    assert image.report.problems.count("torn") == 1


# --------------------------------------------------------------------------- the defects


def test_without_header_pages_failing_their_crc_are_not_decoded(tmp_path):
    h = header()
    rec = records(h, 42 * 4)
    path = write(tmp_path, h, rec, layout="data")
    size = F.PAGE_DATA_SIZE
    smash(path, 0, 10, size=size)  # the header is lost
    flip_bits(path, 2, [8 * 200], size=size)  # a CRC failure in records of page_seq 1
    image = read_image(path)
    assert image.header is None
    assert np.array_equal(image.records, np.concatenate([rec[:42], rec[84:]]))
    assert [p.page for p in image.report.bad_pages] == [0, 2]


def raw_header(h: F.SessionHeader, **values):
    raw = h.pack()
    for k, v in values.items():
        raw[k] = v
    return raw


@pytest.mark.parametrize("values, message", [
    ({"clock_hz": 0}, "clock_hz must be in 1..4294967295 Hz, not 0"),
    ({"counts_per_m": [np.nan, 1, 1] + [0] * 13},
     "counts_per_m[0] must be a finite number, not nan"),
    ({"counts_per_m": [1, np.inf, 1] + [0] * 13},
     "counts_per_m[1] must be a finite number, not inf"),
    ({"counts_per_m": [1, 1, -5] + [0] * 13}, "counts_per_m[2] must be > 0, not -5"),
    ({"angle_deg": [0, np.inf, 0] + [0] * 13}, "angle_deg[1] must be a finite number, not inf"),
    ({"odometer_radius_m": 0.0}, "odometer_radius_m must be > 0, not 0"),
    ({"odometer_radius_m": np.nan}, "odometer_radius_m must be a finite number, not nan"),
    ({"pipe_outer_diameter_m": -1.0}, "pipe_outer_diameter_m must be >= 0, not -1"),
    ({"enable_mask": 0x18}, "enable_mask 0x18 has bits beyond the 3 odometers (0..0x7)"),
    ({"n_odometers": 0}, "n_odometers 0 is outside 1..16"),
    ({"sampling_distance": 0}, "sampling distance is 0"),
    ({"record_size": 52}, "record_size 52 does not match n_odometers 3 (48)"),
    ({"records_per_page": 7}, "records_per_page 7 does not match record_size 48 (42)"),
    ({"header_size": 100}, "header_size 100 is not 168"),
])
def test_header_values_are_range_checked_by_name(tmp_path, values, message):
    h = header()
    with pytest.raises(F.FormatError, match="^" + re.escape(f"session header: {message}") + "$"):
        F.SessionHeader.unpack(raw_header(h, **values))
    rec = records(h, 50)
    page = np.full(P, 0xFF, np.uint8)
    page[: F.SESSION_HEADER.size] = np.frombuffer(raw_header(h, **values).tobytes(), np.uint8)
    path = tmp_path / "h.img"
    path.write_bytes(finish_pages(page).tobytes() + pack_data_pages(h, rec).tobytes())
    image = read_image(path)
    assert image.header is None and np.array_equal(image.records, rec)
    assert causes(image.report) == [f"page 0: session header: {message}"]
    assert image.session.header_problem == f"page 0: session header: {message}"


def test_many_bad_pages_are_counted_per_cause_with_bounded_memory(tmp_path):
    h = header()
    rec = records(h, 42 * 3)
    path = write(tmp_path, h, rec)
    n = 40_000
    junk = np.full((n, P), 0xFF, np.uint8)
    junk[::2, :4] = 0  # every other page: unknown magic; the others erased
    with open(path, "ab") as f:
        f.write(junk.tobytes())
    image = read_image(path)
    r = image.report
    assert np.array_equal(image.records, rec)
    assert r.n_bad_pages == n // 2 and len(r.bad_pages) == KEEP_PROBLEMS
    assert (r.erased_pages == n // 2 and r.erased_runs == 0) or r.erased_pages == n // 2
    assert r.problems.causes()["magic"] == {"pages": n // 2, "runs": n // 2, "first": 5,
                                            "last": 5 + n - 2}
    assert r.problems.summary_lines() == [f"{n // 2} pages with an unknown magic in {n // 2} runs"
                                          f" (pages 5..{5 + n - 2})"]


def test_sparse_image_memory_stays_bounded(tmp_path):
    path = tmp_path / "sparse.img"
    h = header()
    write_image(path, h, records(h, 42 * 2))
    with open(path, "r+b") as f:
        f.truncate(40_000 * P)  # zeros: every page an unknown magic, every block "bad"
    tracemalloc.start()
    image = read_image(path, layout="data")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert image.header is not None and len(image.records) == 84
    assert len(image.report.bad_pages) == KEEP_PROBLEMS
    assert peak < 64e6, peak
    raw = read_image(path)
    assert len(raw.records) == 84 and raw.report.bad_blocks == 40_000 // 64 - 1


@pytest.mark.slow
def test_info_json_of_a_3_gb_sparse_image_stays_small(tmp_path):
    path = tmp_path / "sparse3g.img"
    h = header()
    write_image(path, h, records(h, 42 * 2))
    with open(path, "r+b") as f:
        f.truncate(3 * 2**30)  # 1.6 GB of memory and minutes before
    # VmHWM: ru_maxrss would keep the pytest process's high-water mark across the exec
    code = ("import sys; from odoscope.host.cli import main; "
            "sys.stdout = open('/dev/null', 'w'); main(['info', '--json', sys.argv[1]]); "
            "print([l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]"
            "[0], file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, check=True)
    peak_mb = int(proc.stderr.split()[-1]) / 1024
    assert peak_mb < 300, peak_mb


def test_without_header_a_stale_page_of_another_session_does_not_hide_the_session(tmp_path):
    h = header()
    stale = pack_data_pages(header(session_id=7), records(h, 42, seed=9), first_page_seq=40,
                            last=False)
    rec = records(h, 42 * 6)
    pages = np.concatenate([stale, pack_data_pages(h, rec)])  # the header page is lost
    path = tmp_path / "stale.img"
    save(path, pages)
    image = read_image(path)
    assert image.session.session_id == 0xC0FFEE and np.array_equal(image.records, rec)
    assert image.report.selection == "no complete session among 2: the one with the most data pages"
    assert [s.data_pages for s in image.sessions] == [1, 6]


def test_swapped_pages_are_reordered_not_missing(tmp_path):
    h = header()
    rec = records(h, 42 * 6)
    path = write(tmp_path, h, rec)
    pages = pages_of(path)
    pages[[2, 5]] = pages[[5, 2]]
    save(path, pages)
    chunks = [r for _, r in iter_record_chunks(path)]
    assert np.array_equal(np.concatenate(chunks), rec)  # in page_seq order
    image = read_image(path)
    assert image.report.missing_page_seqs == 0 and image.report.n_bad_pages == 0


def test_duplicated_pages_are_removed_not_counted_as_negative_missing(tmp_path):
    h = header()
    rec = records(h, 42 * 6)
    path = write(tmp_path, h, rec)
    pages = pages_of(path)
    save(path, np.concatenate([pages[:4], pages[2:4], pages[4:]]))
    image = read_image(path)
    assert np.array_equal(image.records, rec)
    assert image.report.missing_page_seqs == 0 and image.report.duplicate_pages == 2
    assert image.session.data_pages == 6


def test_conflicting_copies_of_a_page_are_reported(tmp_path):
    h = header()
    rec = records(h, 42 * 6)
    path = write(tmp_path, h, rec)
    pages = pages_of(path)
    other = pack_data_pages(h, records(h, 42 * 6, seed=5, first=10_000), last=False)[3]
    save(path, np.concatenate([pages[:5], other[None], pages[5:]]))  # page_seq 3 again
    image = read_image(path)
    assert np.array_equal(image.records, rec)  # the copy that fits its neighbours is kept
    assert causes(image.report) == [
        "page 5: page_seq 3 of session 0x00C0FFEE written twice with different content; the "
        "copy on page 4 is kept"]
    assert image.session.conflicting_pages == 1


def test_lost_trailing_pages_are_reported(tmp_path):
    h = header()
    rec = records(h, 42 * 6)
    path = write(tmp_path, h, rec)
    pages = pages_of(path)
    save(path, np.concatenate([pages[:5], pages[7:]]))  # page_seq 4 and 5 lost, end page kept
    image = read_image(path)
    s = image.session
    assert s.expected_pages == 6 and s.missing_page_seqs == 2 and s.missing_ranges == [(4, 5)]
    assert image.report.missing_page_seqs == 2
    save(path, pages[:5])  # ... and the end page: nothing says how many pages there were
    s = read_image(path).session
    assert not s.complete and not s.last_flag and s.status() == "no end page (power loss?)"
    save(path, np.concatenate([pages[:6], pages[6:7]]))  # the flagged last page, no end page
    s = read_image(path).session
    assert s.last_flag and s.missing_page_seqs == 0
    assert s.status() == "no end page, last data page flagged (end page lost)"


def test_erased_page_inside_a_session_is_reported_with_its_number(tmp_path):
    h = header()
    rec = records(h, 42 * 6)
    path = write(tmp_path, h, rec)
    pages = pages_of(path)
    pages[3] = 0xFF
    save(path, pages)
    image = read_image(path)
    assert causes(image.report) == [
        "page 3: erased, inside session 0x00C0FFEE (its pages 0..7)"]
    assert image.report.erased_pages == 1 and image.session.missing_ranges == [(2, 2)]


def forged(h, rec, seq, **fields):
    """A data page whose header fields are changed, CRC and ECC valid."""
    page = pack_data_pages(h, rec, first_page_seq=seq, last=False)[0]
    head = page[: F.DATA_PAGE_HEADER.size].view(F.DATA_PAGE_HEADER.dtype)
    for k, v in fields.items():
        head[k] = v
    return finish_pages(page)


def test_page_seq_first_sample_and_sample_indexes_are_cross_checked(tmp_path):
    h = header()
    rec = records(h, 42 * 6)
    pages = pages_of(write(tmp_path, h, rec))
    bad_first = forged(h, rec[42:84], 1, first_sample=5)
    jumbled = rec[84:126].copy()
    jumbled["sample_index"][[10, 11]] = jumbled["sample_index"][[11, 10]]
    not_rising = forged(h, jumbled, 2)
    late = forged(h, rec[126:168], 3, page_seq=4)  # page_seq 4 holding samples before 5's
    path = tmp_path / "forged.img"
    save(path, np.concatenate([pages[:2], [bad_first, not_rising], pages[4:5], [late],
                               pages[6:]]))
    image = read_image(path)
    assert causes(image.report) == [
        "page 2: first record's sample_index 42 differs from the page's first_sample 5",
        "page 3: sample_index goes from 95 to 94 at record 11: not increasing",
        "page 5: samples 126..167 of page_seq 4 do not follow those of page_seq 3 (..167)"]
    assert image.session.missing_ranges == [(1, 2)]


@pytest.mark.parametrize("layout", ["raw", "data"])
@pytest.mark.parametrize("change", [1, -1, 3, -700, 2500, -2500])
def test_inserted_or_deleted_bytes_resynchronise_on_the_page_magic(tmp_path, layout, change):
    h = header()
    rec = records(h, 42 * 8)
    path = write(tmp_path, h, rec, layout=layout)
    size = P if layout == "raw" else F.PAGE_DATA_SIZE
    data = bytearray(path.read_bytes())
    at = 3 * size + 1000  # inside page 3, page_seq 2
    if change > 0:
        data[at:at] = bytes((7 + k) % 256 for k in range(change))
        touched = {3}
    else:
        del data[at : at - change]
        touched = set(range(3, 3 + (1000 - change - 1) // size + 1))
    path.write_bytes(bytes(data))
    image = read_image(path, layout=layout)
    lost_seqs = {page - 1 for page in touched}
    keep = np.concatenate([rec[42 * k : 42 * (k + 1)] for k in range(8) if k not in lost_seqs])
    assert np.array_equal(image.records, keep), (image.report.errors, causes(image.report))
    assert image.report.realigned >= 1
    assert image.session.missing_page_seqs == len(lost_seqs)
    assert image.session.complete


# --------------------------------------------------------------------------- any damage


DATA_PAGES = 6
_BASES: dict = {}
_SCRATCH: list[Path] = []


def _scratch() -> Path:
    if not _SCRATCH:
        _SCRATCH.append(Path(tempfile.mkdtemp(prefix="odoscope-damage-")))
        atexit.register(shutil.rmtree, _SCRATCH[0], True)
    return _SCRATCH[0]


def base_image(layout: str, n: int):
    """A session of DATA_PAGES data pages (the last one partial, a gap of dropped samples
    in page 2) as the logger writes it, and two erased pages after it: (pages as bytes,
    header, end, records of each data page)."""
    key = (layout, n)
    if key not in _BASES:
        h = header(n, session_id=0)
        rpp = F.records_per_page(h.record.size)
        rec = records(h, rpp * DATA_PAGES - 5, seed=n)
        rec["sample_index"][2 * rpp + 3 :] += 4  # 4 samples dropped
        rec["status"][2 * rpp + 3] |= F.Status.OVERFLOW
        flash = FlashImage(SMALL)
        w = flash.append_session(h, rec)
        size = P if layout == "raw" else F.PAGE_DATA_SIZE
        data = flash.tobytes(layout) + b"\xff" * (2 * size)
        pages = [data[k : k + size] for k in range(0, len(data), size)]
        per_page = [rec[k : k + rpp] for k in range(0, len(rec), rpp)]
        _BASES[key] = (pages, dataclasses.replace(h, session_id=w.session_id), w.end, per_page)
    return _BASES[key]


def bad_header_page(h: F.SessionHeader, raw: bool, field: str, value) -> bytes:
    packed = h.pack()
    packed[field] = value
    page = np.full(P, 0xFF, np.uint8)
    page[: F.SESSION_HEADER.size] = np.frombuffer(packed.tobytes(), np.uint8)
    finish_pages(page)
    return page.tobytes() if raw else page[: F.PAGE_DATA_SIZE].tobytes()


BAD_HEADER_VALUES = [("clock_hz", 0), ("counts_per_m", [np.nan] * 16),
                     ("angle_deg", [np.inf] * 16), ("odometer_radius_m", -1.0),
                     ("n_odometers", 0), ("n_odometers", 17), ("sampling_distance", 0),
                     ("record_size", 7), ("enable_mask", 0xFFFF),
                     ("pipe_outer_diameter_m", np.nan), ("header_size", 0)]


def damage(data, pieces: list, origin: list, raw: bool, h: F.SessionHeader, touched: set,
           max_ops: int) -> None:
    """Apply 1..max_ops random damages to the pages ``pieces`` (bytes, in file order;
    ``origin[i]`` the original page of piece i, None for foreign bytes); ``touched``
    collects the original pages whose bytes changed or went."""
    size = P if raw else F.PAGE_DATA_SIZE
    for _ in range(data.draw(st.integers(1, max_ops), label="ops")):
        keep = [k for k, piece in enumerate(pieces) if piece]
        pieces[:], origin[:] = [pieces[k] for k in keep], [origin[k] for k in keep]
        kind = data.draw(st.sampled_from(["flip", "overwrite", "erase", "swap", "duplicate",
                                          "drop", "insert", "delete", "truncate",
                                          "garbage header"]), label="damage")
        n = len(pieces)
        if n == 0:
            return
        i = data.draw(st.integers(0, n - 1), label="page")

        def touch(k):
            if origin[k] is not None:
                touched.add(origin[k])

        if kind == "flip":
            page = bytearray(pieces[i])
            for b in data.draw(st.lists(st.integers(0, 8 * len(page) - 1), min_size=1,
                                        max_size=80), label="bits"):
                page[b // 8] ^= 1 << (b % 8)
            pieces[i] = bytes(page)
            touch(i)
        elif kind == "overwrite":
            page = bytearray(pieces[i])
            at = data.draw(st.integers(0, len(page) - 1), label="offset")
            new = data.draw(st.binary(min_size=1, max_size=300), label="bytes")
            page[at : at + len(new)] = new[: len(page) - at]
            if bytes(page) != pieces[i]:
                touch(i)
            pieces[i] = bytes(page)
        elif kind == "erase":
            j = data.draw(st.integers(i, min(n - 1, i + 3)), label="to")
            for k in range(i, j + 1):
                if pieces[k] != b"\xff" * len(pieces[k]):
                    touch(k)
                pieces[k] = b"\xff" * len(pieces[k])
        elif kind == "swap":
            j = data.draw(st.integers(0, n - 1), label="with")
            pieces[i], pieces[j] = pieces[j], pieces[i]
            origin[i], origin[j] = origin[j], origin[i]
        elif kind == "duplicate":
            j = data.draw(st.integers(0, n - 1), label="over")
            if pieces[j] != pieces[i]:
                touch(j)
            pieces[j], origin[j] = pieces[i], origin[i]
        elif kind == "drop":
            touch(i)
            del pieces[i], origin[i]
        elif kind == "insert":
            at = data.draw(st.integers(0, len(pieces[i])), label="offset")
            new = data.draw(st.binary(min_size=1, max_size=3 * size), label="bytes")
            pieces[i] = pieces[i][:at] + new + pieces[i][at:]
            touch(i)
        elif kind == "delete":
            at = data.draw(st.integers(0, len(pieces[i]) - 1), label="offset")
            count = data.draw(st.integers(1, 3 * size), label="count")
            while count > 0 and i < len(pieces):
                piece = pieces[i]
                cut = min(count, len(piece) - at)
                pieces[i] = piece[:at] + piece[at + cut :]
                touch(i)
                count -= cut
                at = 0
                i += 1
        elif kind == "truncate":
            at = data.draw(st.integers(0, len(pieces[i]) - 1), label="offset")
            for k in range(i, n):
                touch(k)
            pieces[i] = pieces[i][:at]
            del pieces[i + 1 :], origin[i + 1 :]
        else:  # a header page with an out-of-range value, CRC and ECC valid
            field, value = data.draw(st.sampled_from(BAD_HEADER_VALUES), label="value")
            k = origin.index(0) if 0 in origin else i
            touch(k)
            pieces[k], origin[k] = bad_header_page(h, raw, field, value), None


def check_any_damage(data, layout: str, max_ops: int) -> None:
    """Damage a session's dump at random; then: no exception but FormatError, every
    record decoded is one the logger wrote, every untouched data page is recovered with
    identical records, the untouched header and end page too, and every damaged data page
    that is lost is reported (missing page_seq, or trailing pages of a session without
    an end page)."""
    n = data.draw(st.sampled_from([1, 3, 8]), label="odometers")
    pages, h, end, per_page = base_image(layout, n)
    pieces, origin = list(pages), list(range(len(pages)))
    touched: set[int] = set()
    damage(data, pieces, origin, layout == "raw", h, touched, max_ops)
    blob = b"".join(pieces)
    forced = data.draw(st.sampled_from([None, layout]), label="layout")
    path = _scratch() / "damaged.img"  # one file per worker, rewritten every time
    path.write_bytes(blob)
    try:
        scan = scan_image(path, layout=forced)
    except F.FormatError as e:
        assert len(blob) < len(pages[0]) or "no complete page" in str(e), e
        assert set(range(len(pages) - 2)) <= touched | {None}
        return
    if forced is None and scan.report.layout != layout:
        try:  # too little left to tell the layout: ask for it
            scan = scan_image(path, layout=layout)
        except F.FormatError:
            assert set(range(len(pages) - 2)) <= touched
            return
    chosen = scan.select()  # the default choice decodes too
    if chosen is not None:
        assert sum(len(r) for r in scan.iter_records(chosen)) == chosen.records
    session = next((s for s in scan.sessions if s.session_id == h.session_id), None)
    intact = set(range(len(pages) - 2)) - touched
    if session is None:
        assert not intact, (intact, scan.report.errors, [str(p) for p in scan.report.bad_pages])
        return
    got = list(scan.iter_records(session))
    got = np.concatenate(got) if got else np.zeros(0, h.record.dtype)
    original = np.concatenate(per_page)
    by_index = {int(s): k for k, s in enumerate(original["sample_index"])}
    # nothing invented: every record decoded is one the logger wrote, unchanged
    for r in got:
        k = by_index.get(int(r["sample_index"]))
        assert k is not None and r.tobytes() == original[k].tobytes()
    found = set(got["sample_index"].tolist())
    missing = {s for a, b in session.missing_ranges for s in range(a, b + 1)}
    lost = []
    for seq, recs in enumerate(per_page):
        page = 1 + seq
        complete = set(recs["sample_index"].tolist()) <= found
        if page in intact:  # untouched: recovered, whatever happened around it
            assert complete, (seq, session.summary(), scan.report.errors)
        elif not complete:  # damaged and lost: reported by its page_seq
            lost.append(seq)
            assert seq in missing or (seq >= session.expected_pages and session.end is None
                                      and not session.last_flag), (seq, session.summary())
    if 0 in intact:
        assert session.header == h
    elif session.header is None and chosen is session:
        assert any("no intact session header" in e for e in scan.report.errors)
    if len(pages) - 3 in intact:
        assert session.end == end
    if lost or session.header is None or session.end is None:
        r = scan.report
        assert r.n_bad_pages or r.truncated_bytes or session.missing_page_seqs or \
            not session.complete or session.header is None


HYPOTHESIS = settings(deadline=None, max_examples=1000,
                      suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@HYPOTHESIS
@given(st.data())
def test_any_damage_to_a_raw_dump_keeps_intact_pages_and_reports_damaged_ones(data):
    check_any_damage(data, "raw", max_ops=3)


@HYPOTHESIS
@given(st.data())
def test_any_damage_to_a_data_dump_keeps_intact_pages_and_reports_damaged_ones(data):
    check_any_damage(data, "data", max_ops=3)


@settings(HYPOTHESIS, max_examples=600)
@given(st.data())
def test_much_damage_keeps_intact_pages_and_reports_damaged_ones(data):
    check_any_damage(data, data.draw(st.sampled_from(["raw", "data"])), max_ops=8)


@pytest.mark.slow
@settings(HYPOTHESIS, max_examples=5000)
@given(st.data())
def test_any_damage_longer_run(data):
    check_any_damage(data, data.draw(st.sampled_from(["raw", "data"])), max_ops=8)


def test_a_shifted_page_is_found_right_after_a_partial_magic(tmp_path):
    # found by the damage property: "OD" + "ODOD...": the magics overlap
    pages, _, _, per_page = base_image("raw", 1)
    path = tmp_path / "odod.img"
    path.write_bytes(pages[3][:2] + pages[2] + pages[1])
    image = read_image(path, session=0)
    assert image.report.layout == "raw"
    assert np.array_equal(image.records, np.concatenate(per_page[:2]))
    assert image.report.realigned == 1 and image.report.n_bad_pages == 0
