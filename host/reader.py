"""The image reader: decodes every intact page, reports every bad one.

The page layouts are declared in :mod:`odoscope.host.format`.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .format import (
    CRC_SIZE,
    DATA_MAGIC,
    DATA_PAGE_HEADER,
    ERASED,
    FORMAT_VERSION,
    MAX_ODOMETERS,
    PAGE_DATA_SIZE,
    PAGE_SIZE,
    PAGES_PER_BLOCK,
    SESSION_HEADER,
    SESSION_MAGIC,
    FormatError,
    SessionHeader,
    _fixed_record_size,
    _n_odometers_from_record_size,
    record_layout,
    records_per_page,
)

__all__ = ["DecodeReport", "Image", "PageProblem", "iter_record_chunks", "read_image"]


@dataclass(frozen=True)
class PageProblem:
    """A page that could not be used, and why."""

    page: int
    cause: str

    def __str__(self) -> str:
        return f"page {self.page}: {self.cause}"


@dataclass
class DecodeReport:
    """What the reader found. ``bad_pages`` lists every page that was skipped."""

    pages: int = 0
    header_pages: int = 0
    data_pages: int = 0
    erased_pages: int = 0
    records: int = 0
    truncated_bytes: int = 0
    bad_pages: list[PageProblem] = field(default_factory=list)
    missing_page_seqs: int = 0
    errors: list[str] = field(default_factory=list)

    @property
    def n_bad_pages(self) -> int:
        return len(self.bad_pages)

    def summary(self) -> str:
        text = (f"{self.pages} pages: {self.header_pages} header, {self.data_pages} data, "
                f"{self.erased_pages} erased, {self.n_bad_pages} bad; {self.records} records")
        if self.missing_page_seqs:
            text += f"; {self.missing_page_seqs} data pages missing from the sequence"
        if self.truncated_bytes:
            text += f"; truncated ({self.truncated_bytes} bytes of an incomplete page ignored)"
        return text


@dataclass
class Image:
    """A decoded image: its session header (None if no intact one was found), all
    intact records sorted by ``sample_index``, and the report."""

    header: SessionHeader | None
    records: np.ndarray
    report: DecodeReport


class _PageFile:
    """An image file seen as pages; each chunk is its own short-lived memory map, so the
    resident memory stays at one chunk whatever the file size."""

    def __init__(self, path: str | Path, report: DecodeReport) -> None:
        path = Path(path)
        if path.is_dir():
            raise FormatError(f"{path}: is a folder, not an image")
        try:
            size = path.stat().st_size
        except OSError as e:
            raise FormatError(f"{path}: cannot read: {e.strerror}") from None
        n_pages, rest = divmod(size, PAGE_SIZE)
        report.pages = n_pages
        report.truncated_bytes = rest
        if rest:
            report.errors.append(
                f"page {n_pages}: truncated, {rest} of {PAGE_SIZE} bytes present")
        if n_pages == 0:
            raise FormatError(f"{path}: no complete page ({size} bytes; a page is {PAGE_SIZE})")
        self.path = path
        self.n_pages = n_pages

    def __len__(self) -> int:
        return self.n_pages

    def chunk(self, start: int, count: int) -> np.ndarray:
        count = min(count, self.n_pages - start)
        return np.memmap(self.path, np.uint8, "r", offset=start * PAGE_SIZE,
                         shape=(count, PAGE_SIZE))


def _page_crcs(pages: np.ndarray, which: np.ndarray) -> np.ndarray:
    """CRC-32 of the main area (less the CRC field) of the pages ``which``."""
    flat = memoryview(np.ascontiguousarray(pages).reshape(-1))
    span = PAGE_DATA_SIZE - CRC_SIZE
    crc = zlib.crc32
    return np.fromiter((crc(flat[j * PAGE_SIZE : j * PAGE_SIZE + span]) for j in which.tolist()),
                       np.uint32, len(which))


def _data_page_cause(h: np.void, expect_rs: int | None, session_id: int | None) -> str:
    rs = int(h["record_size"])
    if int(h["format_version"]) != FORMAT_VERSION:
        return (f"data page of unsupported format version {int(h['format_version'])} "
                f"(this reader knows {FORMAT_VERSION})")
    if expect_rs is not None and rs != expect_rs:
        return f"record size {rs} differs from the session's {expect_rs}"
    if _n_odometers_from_record_size(rs) is None:
        return f"invalid record size {rs}"
    if int(h["record_count"]) > records_per_page(rs):
        return f"record count {int(h['record_count'])} exceeds {records_per_page(rs)}"
    return f"belongs to session 0x{int(h['session_id']):08X}, not 0x{session_id:08X}"


def _classify(pages: np.ndarray, first: int, report: DecodeReport, check_crc: bool,
              expect_rs: int | None, session_id: int | None):
    """Classify a chunk of pages. Returns (header raws, data page mask, data headers).
    Vectorised over the chunk; only failing pages are looked at one by one."""
    pages = np.asarray(pages)
    main = pages[:, :PAGE_DATA_SIZE]
    magic = np.ascontiguousarray(main[:, :4]).view("<u4")[:, 0]
    is_hdr = magic == SESSION_MAGIC
    is_data = magic == DATA_MAGIC
    other = ~(is_hdr | is_data)
    if other.any():
        idx = np.flatnonzero(other)
        erased = np.all(main[idx] == ERASED, axis=1)
        for j in idx[~erased]:
            report.bad_pages.append(
                PageProblem(first + int(j), f"unknown magic 0x{int(magic[j]):08X}"))
        report.erased_pages += int(erased.sum())
    ok = is_hdr | is_data
    if check_crc:
        stored = np.ascontiguousarray(main[:, PAGE_DATA_SIZE - CRC_SIZE:]).view("<u4")[:, 0]
        which = np.flatnonzero(ok)
        computed = _page_crcs(pages, which)
        for k in np.flatnonzero(computed != stored[which]):
            j = int(which[k])
            ok[j] = False
            report.bad_pages.append(PageProblem(
                first + j, f"CRC mismatch (stored 0x{int(stored[j]):08X}, "
                f"computed 0x{int(computed[k]):08X})"))
    headers = []
    for j in np.flatnonzero(ok & is_hdr):
        raw = np.frombuffer(main[j, : SESSION_HEADER.size].tobytes(), SESSION_HEADER.dtype)[0]
        if int(raw["format_version"]) != FORMAT_VERSION:
            report.bad_pages.append(PageProblem(
                first + int(j), f"session header of unsupported format version "
                f"{int(raw['format_version'])} (this reader knows {FORMAT_VERSION})"))
            continue
        headers.append((first + int(j), raw))
    data = ok & is_data
    dh = np.ascontiguousarray(main[:, : DATA_PAGE_HEADER.size]).view(DATA_PAGE_HEADER.dtype)[:, 0]
    rs = dh["record_size"].astype(np.int64)
    valid_rs = (rs > _fixed_record_size()) & ((rs - _fixed_record_size()) % 4 == 0) & (
        (rs - _fixed_record_size()) // 4 <= MAX_ODOMETERS)
    rpp = np.where(valid_rs, (PAGE_DATA_SIZE - DATA_PAGE_HEADER.size - CRC_SIZE)
                   // np.maximum(rs, 1), 0)
    good = (dh["format_version"] == FORMAT_VERSION) & valid_rs & (dh["record_count"] <= rpp)
    if expect_rs is not None:
        good &= rs == expect_rs
    if session_id is not None:
        good &= dh["session_id"] == session_id
    for j in np.flatnonzero(data & ~good):
        data[j] = False
        report.bad_pages.append(PageProblem(first + int(j),
                                            _data_page_cause(dh[j], expect_rs, session_id)))
    report.header_pages += len(headers)
    return headers, data, dh


def _find_header(pages: _PageFile, report: DecodeReport, check_crc: bool,
                 scan_pages: int = 4 * PAGES_PER_BLOCK) -> SessionHeader | None:
    """The first intact session header among the first ``scan_pages`` pages (a bad
    first block moves it)."""
    scratch = DecodeReport()
    n = min(scan_pages, len(pages))
    headers, _, _ = _classify(pages.chunk(0, n), 0, scratch, check_crc, None, None)
    for page_no, raw in headers:
        try:
            return SessionHeader.unpack(raw)
        except FormatError as e:
            report.errors.append(f"page {page_no}: {e}")
    return None


def iter_record_chunks(path: str | Path, chunk_pages: int = 4096, check_crc: bool = True,
                       report: DecodeReport | None = None
                       ) -> Iterator[tuple[SessionHeader | None, np.ndarray]]:
    """Decode an image of any size chunk by chunk, memory-mapped.

    Yields ``(header, records)`` per chunk of ``chunk_pages`` pages, records in page
    order. Pages that are corrupt (CRC, magic, version, size, foreign session) are
    skipped and listed in ``report``; every intact page is decoded. Peak memory is a
    few chunks, whatever the image size. Raises :class:`FormatError` only when the
    file has no complete page or no record layout can be determined.
    """
    report = report if report is not None else DecodeReport()
    pages = _PageFile(path, report)
    header = _find_header(pages, report, check_crc)
    expect_rs = header.record.size if header else None
    session_id = header.session_id if header else None
    if header is None:
        report.errors.append("no intact session header: calibration unknown, records "
                             "decoded from the data pages' record size")
    last_seq = None
    for start in range(0, len(pages), chunk_pages):
        chunk = pages.chunk(start, chunk_pages)
        _, data, dh = _classify(chunk, start, report, check_crc, expect_rs, session_id)
        idx = np.flatnonzero(data)
        if len(idx) == 0:
            continue
        if expect_rs is None:
            expect_rs = int(dh["record_size"][idx[0]])
            session_id = int(dh["session_id"][idx[0]])
            again = DecodeReport()
            _, data, dh = _classify(chunk, start, again, False, expect_rs, session_id)
            report.bad_pages.extend(p for p in again.bad_pages
                                    if p not in report.bad_pages)
            idx = np.flatnonzero(data)
        seqs = dh["page_seq"][idx].astype(np.int64)
        if len(seqs):
            prev = np.concatenate([[last_seq if last_seq is not None else seqs[0] - 1],
                                   seqs[:-1]])
            gaps = seqs - prev - 1
            report.missing_page_seqs += int(gaps[gaps > 0].sum())
            last_seq = int(seqs[-1])
        n_odo = _n_odometers_from_record_size(expect_rs)
        layout = record_layout(n_odo)
        rpp = records_per_page(expect_rs)
        h = DATA_PAGE_HEADER.size
        body = np.ascontiguousarray(chunk[idx, h : h + rpp * expect_rs])
        recs = body.view(layout.dtype).reshape(len(idx), rpp)
        counts = dh["record_count"][idx].astype(np.int64)
        keep = np.arange(rpp)[None, :] < counts[:, None]
        out = recs[keep]
        report.data_pages += len(idx)
        report.records += len(out)
        yield header, out


def read_image(path: str | Path, check_crc: bool = True) -> Image:
    """Decode a whole image into memory. See :func:`iter_record_chunks` for the rules;
    records are returned sorted by ``sample_index``."""
    report = DecodeReport()
    header = None
    chunks = []
    for chunk_header, recs in iter_record_chunks(path, check_crc=check_crc, report=report):
        header = chunk_header
        chunks.append(recs)
    if header is None:
        header = _find_header(_PageFile(path, DecodeReport()), DecodeReport(), check_crc)
    if chunks:
        records = np.concatenate(chunks)
    else:
        n = header.n_odometers if header else 1
        records = np.zeros(0, record_layout(n).dtype)
        if header is None:
            raise FormatError(f"{path}: no intact session header and no intact data page "
                              f"({report.summary()})")
    order = np.argsort(records["sample_index"], kind="stable")
    if np.any(order != np.arange(len(order))):
        records = records[order]
    return Image(header, records, report)
