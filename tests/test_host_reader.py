"""The image reader: every intact page decoded, every bad page reported."""

import numpy as np
import pytest

from odoscope.host import format as F  # noqa: N812
from odoscope.host.image import _crc32, build_header_page, pack_data_pages, write_image
from odoscope.host.reader import iter_record_chunks, read_image


def header(n: int = 3, **kw) -> F.SessionHeader:
    return F.SessionHeader(n, 800, (80000.0,) * n, tuple(360.0 * i / n for i in range(n)),
                           0.125, session_id=0xC0FFEE, **kw)


def records(h: F.SessionHeader, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rec = np.zeros(count, h.record.dtype)
    rec["sample_index"] = np.arange(count)
    rec["timestamp"] = np.cumsum(rng.integers(1, 10**6, count))
    rec["position"] = np.arange(1, count + 1)
    rec["long"] = rng.integers(-(2**31), 2**31, (count, h.n_odometers))
    rec["imu_roll"] = rng.normal(0, 90, count)
    rec["imu_counter"] = np.arange(count)
    rec["status"] = rng.integers(0, 16, count)
    return rec


def write(tmp_path, h, rec):
    path = tmp_path / "run.img"
    write_image(path, h, rec)
    return path


@pytest.mark.parametrize("count", [0, 1, 42, 43, 1000])
def test_records_round_trip_exactly(tmp_path, count):
    h = header()
    rec = records(h, count)
    image = read_image(write(tmp_path, h, rec))
    assert np.array_equal(image.records, rec)
    assert image.report.records == count and image.report.n_bad_pages == 0
    assert image.report.data_pages == -(-count // 42)


def test_chunked_reading_equals_whole_reading(tmp_path):
    h = header(4)
    rec = records(h, 5000)
    path = write(tmp_path, h, rec)
    parts = [r for _, r in iter_record_chunks(path, chunk_pages=7)]
    assert len(parts) > 10
    assert np.array_equal(np.concatenate(parts), rec)


def corrupt(path, page, offset, value=0x55):
    data = bytearray(path.read_bytes())
    data[page * F.PAGE_SIZE + offset] ^= value
    path.write_bytes(bytes(data))


def test_crc_failure_skips_only_that_page_and_names_it(tmp_path):
    h = header()
    rec = records(h, 42 * 5)
    path = write(tmp_path, h, rec)
    corrupt(path, 3, 100)
    image = read_image(path)
    assert image.report.n_bad_pages == 1
    problem = image.report.bad_pages[0]
    assert problem.page == 3 and problem.cause.startswith("CRC mismatch")
    keep = np.ones(len(rec), bool)
    keep[2 * 42 : 3 * 42] = False
    assert np.array_equal(image.records, rec[keep])
    assert image.report.missing_page_seqs == 1


def test_bad_spare_area_does_not_affect_main_area(tmp_path):
    h = header()
    rec = records(h, 50)
    path = write(tmp_path, h, rec)
    corrupt(path, 1, 2050)
    image = read_image(path)
    assert np.array_equal(image.records, rec) and image.report.n_bad_pages == 0


def test_unknown_magic_and_erased_pages_are_told_apart(tmp_path):
    h = header()
    rec = records(h, 42 * 3)
    path = write(tmp_path, h, rec)
    with open(path, "ab") as f:
        f.write(b"\xff" * F.PAGE_SIZE * 2)
        f.write(b"\x00" * F.PAGE_SIZE)
    report = read_image(path).report
    assert report.erased_pages == 2
    assert [str(p) for p in report.bad_pages] == ["page 6: unknown magic 0x00000000"]


def test_truncated_file_keeps_complete_pages(tmp_path):
    h = header()
    rec = records(h, 42 * 3)
    path = write(tmp_path, h, rec)
    path.write_bytes(path.read_bytes()[: -1000])
    image = read_image(path)
    assert image.report.truncated_bytes == F.PAGE_SIZE - 1000
    assert np.array_equal(image.records, rec[: 42 * 2])
    assert "truncated" in image.report.summary()


def test_corrupt_header_still_recovers_records(tmp_path):
    h = header()
    rec = records(h, 100)
    path = write(tmp_path, h, rec)
    corrupt(path, 0, 10)
    image = read_image(path)
    assert image.header is None
    assert np.array_equal(image.records, rec)
    assert any("no intact session header" in e for e in image.report.errors)


def test_unknown_version_is_reported_per_page(tmp_path):
    h = header()
    rec = records(h, 100)
    pages = pack_data_pages(h, rec)
    pages[1, 4] = 9  # format_version
    pages[1, 2044:2048] = np.frombuffer(_crc32(pages[1]).to_bytes(4, "little"), np.uint8)
    path = tmp_path / "v.img"
    path.write_bytes(build_header_page(h).tobytes() + pages.tobytes())
    report = read_image(path).report
    assert [str(p) for p in report.bad_pages] == [
        "page 2: data page of unsupported format version 9 (this reader knows 1)"]


def test_foreign_session_pages_are_skipped(tmp_path):
    h = header()
    other = F.SessionHeader(3, 800, (80000.0,) * 3, (0, 120, 240), 0.125, session_id=1)
    path = tmp_path / "mix.img"
    path.write_bytes(build_header_page(h).tobytes()
                     + pack_data_pages(h, records(h, 10)).tobytes()
                     + pack_data_pages(other, records(other, 10)).tobytes())
    image = read_image(path)
    assert len(image.records) == 10
    assert "belongs to session 0x00000001" in image.report.bad_pages[0].cause


def test_empty_or_tiny_file_is_a_clear_error(tmp_path):
    path = tmp_path / "tiny.img"
    path.write_bytes(b"abc")
    with pytest.raises(F.FormatError, match=r"no complete page \(3 bytes; a page is 2112\)"):
        read_image(path)
    with pytest.raises(F.FormatError, match="cannot read"):
        read_image(tmp_path / "missing.img")


def test_garbage_file_is_a_clear_error(tmp_path):
    path = tmp_path / "garbage.img"
    path.write_bytes(np.random.default_rng(0).bytes(F.PAGE_SIZE * 3))
    with pytest.raises(F.FormatError, match="no intact session header and no intact data"):
        read_image(path)
