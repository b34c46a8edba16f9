"""The image writer: session header and data pages exactly as the gateware writes them.

The page layouts are declared in :mod:`odoscope.host.format`; this module only packs
values into them (CRC filled, unused bytes erased).
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from .format import (
    CRC_SIZE,
    DATA_MAGIC,
    DATA_PAGE_HEADER,
    ERASED,
    FORMAT_VERSION,
    PAGE_DATA_SIZE,
    PAGE_FLAG_LAST,
    PAGE_SIZE,
    SESSION_HEADER,
    SessionHeader,
    records_per_page,
)

__all__ = ["build_data_page", "build_header_page", "pack_data_pages", "write_image"]


def _crc32(main: np.ndarray) -> int:
    return zlib.crc32(memoryview(main[: PAGE_DATA_SIZE - CRC_SIZE])) & 0xFFFFFFFF


def _finish_page(page: np.ndarray) -> np.ndarray:
    page[PAGE_DATA_SIZE - CRC_SIZE : PAGE_DATA_SIZE] = np.frombuffer(
        _crc32(page).to_bytes(4, "little"), np.uint8)
    return page


def build_header_page(header: SessionHeader) -> np.ndarray:
    """One page (``PAGE_SIZE`` bytes, uint8) holding the session header and its CRC."""
    page = np.full(PAGE_SIZE, ERASED, np.uint8)
    page[: SESSION_HEADER.size] = np.frombuffer(header.pack().tobytes(), np.uint8)
    return _finish_page(page)


def build_data_page(header: SessionHeader, page_seq: int, records: np.ndarray,
                    last: bool = False) -> np.ndarray:
    """One data page (``PAGE_SIZE`` bytes, uint8) holding ``records`` (at most
    ``records_per_page``), unused slots erased, CRC filled, spare area erased."""
    return pack_data_pages(header, records, first_page_seq=page_seq, last=last)[0]


def pack_data_pages(header: SessionHeader, records: np.ndarray, first_page_seq: int = 0,
                    last: bool = True) -> np.ndarray:
    """Pack ``records`` into data pages exactly as the gateware's page writer does.

    Records fill pages in order, ``records_per_page`` each; the final page may be
    partial. With ``last``, that final page carries ``PAGE_FLAG_LAST`` (the session was
    stopped). Returns a (pages, ``PAGE_SIZE``) uint8 array. An empty ``records`` gives
    no page.
    """
    layout = header.record
    records = np.asarray(records, dtype=layout.dtype)
    rs, rpp = layout.size, records_per_page(layout.size)
    n_pages = -(-len(records) // rpp)
    pages = np.full((n_pages, PAGE_SIZE), ERASED, np.uint8)
    if n_pages == 0:
        return pages
    hdr = np.zeros(n_pages, DATA_PAGE_HEADER.dtype)
    hdr["magic"] = DATA_MAGIC
    hdr["format_version"] = FORMAT_VERSION
    hdr["record_size"] = rs
    hdr["session_id"] = header.session_id
    hdr["page_seq"] = first_page_seq + np.arange(n_pages)
    hdr["first_sample"] = records["sample_index"][::rpp]
    counts = np.full(n_pages, rpp)
    counts[-1] = len(records) - rpp * (n_pages - 1)
    hdr["record_count"] = counts
    if last:
        hdr["page_flags"][-1] = PAGE_FLAG_LAST
    h = DATA_PAGE_HEADER.size
    pages[:, :h] = hdr.view(np.uint8).reshape(n_pages, h)
    body = np.full((n_pages * rpp) * rs, ERASED, np.uint8)
    body[: len(records) * rs] = records.view(np.uint8)
    pages[:, h : h + rpp * rs] = body.reshape(n_pages, rpp * rs)
    for page in pages:
        _finish_page(page)
    return pages


def write_image(path: str | Path, header: SessionHeader, records: np.ndarray) -> int:
    """Write a complete image: the session header page, then ``records`` in data pages.

    Returns the number of pages written.
    """
    pages = pack_data_pages(header, records)
    with open(path, "wb") as f:
        f.write(build_header_page(header).tobytes())
        f.write(pages.tobytes())
    return 1 + len(pages)
