"""The flash-image contract: layouts, their sizes and the generated docs."""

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


def test_format_doc_is_generated_from_the_declaration():
    text = F.format_markdown()
    for f in F.record_layout(3).fields + F.SESSION_HEADER.fields + F.DATA_PAGE_HEADER.fields:
        assert f"`{f.name}`" in text
    for flag in F.Status:
        assert f"`{flag.name}`" in text


def test_docs_format_md_is_up_to_date():
    from pathlib import Path
    doc = Path(__file__).resolve().parents[1] / "docs" / "format.md"
    assert doc.read_text() == F.format_markdown(), "run: make docs"
