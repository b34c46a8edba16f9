"""The flash-image contract: layouts, their sizes, value ranges and the generated docs."""

import re

import numpy as np
import pytest

from odoscope.host import format as F  # noqa: N812


@pytest.mark.parametrize("n", [1, 3, 4, 8, 16])
def test_record_layout_size_and_dtype_agree(n):
    layout = F.record_layout(n)
    assert layout.dtype.itemsize == layout.size == 36 + 4 * n
    assert layout.dtype["long"].shape == (n,)
    assert F.records_per_page(layout.size) == (2048 - 24 - 4) // layout.size


def test_layout_offsets_follow_declaration_order():
    off = F.record_layout(3).offsets()
    assert off["sample_index"] == 0 and off["timestamp"] == 8 and off["long"] == 20
    assert off["imu_roll"] == 32 and off["reserved"] == 47


def test_record_layout_rejects_bad_odometer_count():
    with pytest.raises(ValueError, match=r"n_odometers must be in 1..16, not 17"):
        F.record_layout(17)


def header(**kw) -> F.SessionHeader:
    args = dict(n_odometers=3, sampling_distance=800, counts_per_m=(80000.0,) * 3,
                angle_deg=(0.0, 120.0, 240.0), odometer_radius_m=0.125)
    args.update(kw)
    return F.SessionHeader(**args)


@pytest.mark.parametrize("kw, message", [
    ({"clock_hz": 0}, "clock_hz must be in 1..4294967295 Hz, not 0"),
    ({"counts_per_m": (1.0, float("nan"), 1.0)},
     "counts_per_m[1] must be a finite number, not nan"),
    ({"counts_per_m": (1.0, 1.0, 0.0)}, "counts_per_m[2] must be > 0, not 0"),
    ({"angle_deg": (0.0, float("-inf"), 0.0)}, "angle_deg[1] must be a finite number, not -inf"),
    ({"odometer_radius_m": 0.0}, "odometer_radius_m must be > 0, not 0"),
    ({"pipe_outer_diameter_m": float("nan")},
     "pipe_outer_diameter_m must be a finite number, not nan"),
    ({"enable_mask": 8}, "enable_mask 0x8 has bits beyond the 3 odometers (0..0x7)"),
    ({"session_id": -1}, "session_id must be in 0..4294967295, not -1"),
    ({"sampling_distance": 0}, "sampling_distance must be a positive count, not 0"),
])
def test_session_header_values_are_range_checked_by_name(kw, message):
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        header(**kw)


def test_session_header_packs_and_unpacks():
    h = header(enable_mask=0b101, clock_hz=48_000_000, session_id=7, firmware_id=9)
    raw = h.pack()
    assert int(raw["magic"]) == F.SESSION_MAGIC and int(raw["record_size"]) == 48
    assert F.SessionHeader.unpack(raw) == h
    assert h.sampling_distance_m == pytest.approx(0.01)


def test_session_end_packs_and_unpacks_and_checks_its_values():
    end = F.SessionEnd(session_id=64, n_odometers=2, data_pages=3, samples=120,
                       records_written=110, overflow_count=10, end_flags=3,
                       qep_error_counts=(4, 0), program_failures=1, bad_blocks=2)
    raw = end.pack()
    assert raw.dtype == F.SESSION_END.dtype and int(raw["magic"]) == F.SESSION_END_MAGIC
    assert raw["qep_error_counts"].tolist() == [4, 0] + [0] * 14
    assert F.SessionEnd.unpack(raw) == end
    assert end.flags == F.EndFlag.FLASH_FULL | F.EndFlag.IMU_SEEN
    assert end.to_dict()["flags"] == ["FLASH_FULL", "IMU_SEEN"]
    raw["n_odometers"] = 0
    with pytest.raises(F.FormatError, match=r"^session end: n_odometers 0 is outside 1\.\.16$"):
        F.SessionEnd.unpack(raw)
    with pytest.raises(ValueError, match=r"^qep_error_counts\[0\] must be in 0\.\.65535"):
        F.SessionEnd(1, 1, 0, 0, 0, qep_error_counts=(70000,))


def test_odometers_for_record_size():
    assert [F.odometers_for_record_size(F.record_layout(n).size) for n in (1, 8, 16)] == \
        [1, 8, 16]
    assert [F.odometers_for_record_size(s) for s in (0, 36, 42, 102, 0xFFFF)] == [None] * 5


def test_nand_geometry_sizes():
    g = F.MT29F4G08ABADA
    assert (g.raw_page_size, g.pages, g.raw_size) == (2112, 262144, 262144 * 2112)
    with pytest.raises(ValueError, match="blocks must be a positive integer, not 0"):
        F.NandGeometry(blocks=0)
    assert np.dtype(F.SPARE_LAYOUT.dtype).itemsize == F.PAGE_SPARE_SIZE


def test_format_doc_is_generated_from_the_declaration():
    text = F.format_markdown()
    for layout in (F.record_layout(3), F.SESSION_HEADER, F.DATA_PAGE_HEADER, F.SESSION_END,
                   F.SPARE_LAYOUT):
        for f in layout.fields:
            assert f"`{f.name}`" in text
    for title in ("## Session-end page", "## Spare area and ECC", "## Reading rules"):
        assert title in text
    for flag in F.Status:
        assert f"`{flag.name}`" in text


def test_docs_format_md_is_up_to_date():
    from pathlib import Path
    doc = Path(__file__).resolve().parents[1] / "docs" / "format.md"
    assert doc.read_text() == F.format_markdown(), "run: make docs"
