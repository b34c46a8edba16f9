"""The image writer: pages, sessions and whole flash images exactly as the gateware
writes them.

The page layouts are declared in :mod:`odoscope.host.format`; this module only packs
values into them. Every page it builds is complete: the main area with its CRC-32, the
spare area with the bad-block marker (FFh), the BCH parity of the four sectors
(:mod:`odoscope.host.bch`) and FFh in the reserved bytes, so that a simulated image is
byte for byte a raw NAND dump (docs/nand.md).

- :func:`build_header_page`, :func:`build_data_page`, :func:`pack_data_pages`,
  :func:`build_end_page`: single pages, as the gateware's page writer makes them.
- :class:`FlashImage`: a NAND chip (blocks of pages with spare areas, factory bad
  blocks, erase and program with NAND semantics) on which sessions are appended as the
  logger does, with program failures (the block marked bad, the page programmed again
  in the next good block) and power loss (a torn page, no end page).
- :func:`write_image`: one session in a fresh chip, dumped to a file.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import bch
from .format import (
    CRC_SIZE,
    DATA_MAGIC,
    DATA_PAGE_HEADER,
    ECC_BYTES,
    ECC_OFFSET,
    ECC_SECTORS,
    ERASED,
    FORMAT_VERSION,
    MT29F4G08ABADA,
    PAGE_DATA_SIZE,
    PAGE_FLAG_LAST,
    PAGE_SIZE,
    EndFlag,
    NandGeometry,
    SessionEnd,
    SessionHeader,
    Status,
    records_per_page,
)

__all__ = [
    "LAYOUTS",
    "FlashImage",
    "SessionWrite",
    "build_data_page",
    "build_end_page",
    "build_header_page",
    "crc32_main",
    "finish_pages",
    "pack_data_pages",
    "session_end_for",
    "write_image",
]

#: Dump layouts: ``raw`` pages of main + spare area (what a NAND programmer reads),
#: ``data`` main areas only (2048-byte pages: no bad-block marker, no ECC).
LAYOUTS = ("raw", "data")

_ECC_SLICE = slice(PAGE_DATA_SIZE + ECC_OFFSET,
                   PAGE_DATA_SIZE + ECC_OFFSET + ECC_SECTORS * ECC_BYTES)


def crc32_main(main: np.ndarray) -> int:
    """CRC-32 (``zlib.crc32``) of a main area's bytes before its CRC field."""
    return zlib.crc32(memoryview(np.ascontiguousarray(main[: PAGE_DATA_SIZE - CRC_SIZE])))


def finish_pages(pages: np.ndarray) -> np.ndarray:
    """Fill, in place, the CRC field of the main area and the spare area (bad-block
    marker FFh, BCH parity, reserved FFh) of ``pages`` ((n, PAGE_SIZE) or (PAGE_SIZE,)
    uint8, main areas already written); returns ``pages``."""
    many = pages.reshape(-1, PAGE_SIZE)
    span = PAGE_DATA_SIZE - CRC_SIZE
    crcs = np.fromiter((zlib.crc32(memoryview(p[:span])) for p in many), np.uint32, len(many))
    many[:, span:PAGE_DATA_SIZE] = crcs.astype("<u4").view(np.uint8).reshape(-1, CRC_SIZE)
    many[:, PAGE_DATA_SIZE:] = ERASED
    if len(many):
        many[:, _ECC_SLICE] = bch.encode_pages(np.ascontiguousarray(many[:, :PAGE_DATA_SIZE]))
    return pages


def _page_with(content: np.ndarray) -> np.ndarray:
    page = np.full(PAGE_SIZE, ERASED, np.uint8)
    page[: len(content)] = content
    return finish_pages(page)


def build_header_page(header: SessionHeader) -> np.ndarray:
    """One page (``PAGE_SIZE`` bytes, uint8) holding the session header, its CRC and its
    ECC; the rest of the main area FFh."""
    return _page_with(np.frombuffer(header.pack().tobytes(), np.uint8))


def build_end_page(end: SessionEnd) -> np.ndarray:
    """One page (``PAGE_SIZE`` bytes, uint8) holding the session-end counters, CRC, ECC."""
    return _page_with(np.frombuffer(end.pack().tobytes(), np.uint8))


def build_data_page(header: SessionHeader, page_seq: int, records: np.ndarray,
                    last: bool = False) -> np.ndarray:
    """One data page (``PAGE_SIZE`` bytes, uint8) holding ``records`` (at most
    ``records_per_page``), unused slots erased, CRC and ECC filled."""
    pages = pack_data_pages(header, records, first_page_seq=page_seq, last=last)
    if len(pages) == 0:  # no record: a page that carries only the header (and the flag)
        pages = _data_pages_of(header, np.zeros(0, header.record.dtype), page_seq, last, 1)
    return pages[0]


def pack_data_pages(header: SessionHeader, records: np.ndarray, first_page_seq: int = 0,
                    last: bool = True) -> np.ndarray:
    """Pack ``records`` into data pages exactly as the gateware's page writer does.

    Records fill pages in order, ``records_per_page`` each; the final page may be
    partial. With ``last``, that final page carries ``PAGE_FLAG_LAST`` (the session was
    stopped). Every page has its CRC and its spare area (marker FFh, BCH parity).
    Returns a (pages, ``PAGE_SIZE``) uint8 array. An empty ``records`` gives no page.
    """
    records = np.asarray(records, dtype=header.record.dtype)
    rpp = records_per_page(header.record.size)
    return _data_pages_of(header, records, first_page_seq, last, -(-len(records) // rpp))


def _data_pages_of(header: SessionHeader, records: np.ndarray, first_page_seq: int,
                   last: bool, n_pages: int) -> np.ndarray:
    layout = header.record
    rs, rpp = layout.size, records_per_page(layout.size)
    pages = np.full((n_pages, PAGE_SIZE), ERASED, np.uint8)
    if n_pages == 0:
        return pages
    hdr = np.zeros(n_pages, DATA_PAGE_HEADER.dtype)
    hdr["magic"] = DATA_MAGIC
    hdr["format_version"] = FORMAT_VERSION
    hdr["record_size"] = rs
    hdr["session_id"] = header.session_id
    hdr["page_seq"] = first_page_seq + np.arange(n_pages)
    first = records["sample_index"][::rpp]
    hdr["first_sample"][: len(first)] = first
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
    return finish_pages(pages)


def session_end_for(header: SessionHeader, records: np.ndarray, data_pages: int,
                    **counters: int) -> SessionEnd:
    """The session-end counters of a session that wrote ``records`` in ``data_pages``
    data pages: samples = last ``sample_index`` + 1, overflow = samples not recorded,
    ``IMU_SEEN`` if a record holds valid IMU data. ``counters`` override any field of
    :class:`~odoscope.host.format.SessionEnd` (``qep_error_counts``, ``bad_blocks``...)."""
    records = np.asarray(records, dtype=header.record.dtype)
    samples = int(records["sample_index"][-1]) + 1 if len(records) else 0
    imu_seen = bool(np.any((records["status"] & Status.IMU_STALE) == 0)) if len(records) \
        else False
    values = {
        "session_id": header.session_id, "n_odometers": header.n_odometers,
        "data_pages": data_pages, "samples": samples, "records_written": len(records),
        "overflow_count": max(samples - len(records), 0),
        "end_flags": int(EndFlag.IMU_SEEN) if imu_seen else 0,
    }
    values.update(counters)
    return SessionEnd(**values)


@dataclass(frozen=True)
class SessionWrite:
    """Where :meth:`FlashImage.append_session` put a session.

    ``header_row``, ``data_rows`` (one per data page, in page_seq order) and ``end_row``
    (None without an end page) are row (page) addresses; ``failed_rows`` the rows whose
    program failed; ``torn_row`` the row cut by power loss (None without); ``records``
    the records programmed; ``end`` the counters written (None without an end page).
    """

    session_id: int
    header_row: int | None
    data_rows: tuple[int, ...]
    end_row: int | None
    failed_rows: tuple[int, ...]
    torn_row: int | None
    records: int
    end: SessionEnd | None


class FlashImage:
    """A NAND chip as the logger sees it: ``geometry.blocks`` blocks of
    ``geometry.pages_per_block`` pages of main + spare area, erased (FFh) when new.

    ``factory_bad_blocks`` are marked as the factory does (00h at column 2048 of pages 0
    and 1), hold random bytes otherwise (``seed``) and are never written. Programming
    follows NAND semantics: bits only go from 1 to 0 (``page & data``); a block is erased
    before its first page is programmed. Pages are stored only up to the last row
    written, so a chip of any size costs the memory of its used part.
    """

    def __init__(self, geometry: NandGeometry = MT29F4G08ABADA,
                 factory_bad_blocks: Collection[int] = (), seed: int = 0) -> None:
        if geometry.raw_page_size != PAGE_SIZE:
            raise ValueError(f"the page format needs {PAGE_SIZE}-byte pages with spare, not "
                             f"{geometry.raw_page_size}")
        self.geometry = geometry
        self._pages = np.full((0, PAGE_SIZE), ERASED, np.uint8)
        self._used = 0  # rows [0, _used) are stored; the rest reads erased
        self.factory_bad: set[int] = set()
        self.marked_bad: set[int] = set()
        self._programmed: set[int] = set()  # blocks programmed since their last erase
        rng = np.random.default_rng(seed)
        for b in sorted(factory_bad_blocks):
            self._check_block(b)
            self.factory_bad.add(int(b))
            rows = self._rows(b)
            self._store(rows.stop - 1)
            self._pages[rows] = rng.integers(0, 256, (rows.stop - rows.start, PAGE_SIZE),
                                             dtype=np.uint8)
            self._pages[rows.start : rows.start + 2, PAGE_DATA_SIZE] = 0x00

    # -- geometry ---------------------------------------------------------------------

    @property
    def pages_per_block(self) -> int:
        return self.geometry.pages_per_block

    @property
    def bad_blocks(self) -> set[int]:
        """Factory bad blocks and blocks the logger marked bad."""
        return self.factory_bad | self.marked_bad

    def _check_block(self, block: int) -> None:
        if not 0 <= block < self.geometry.blocks:
            raise ValueError(f"block {block} is outside 0..{self.geometry.blocks - 1}")

    def _rows(self, block: int) -> slice:
        return slice(block * self.pages_per_block, (block + 1) * self.pages_per_block)

    def _store(self, row: int) -> None:
        if row < len(self._pages):
            self._used = max(self._used, row + 1)
            return
        size = max(row + 1, 2 * len(self._pages), self.pages_per_block)
        size = min(-(-size // self.pages_per_block) * self.pages_per_block, self.geometry.pages)
        grown = np.full((size, PAGE_SIZE), ERASED, np.uint8)
        grown[: len(self._pages)] = self._pages
        self._pages = grown
        self._used = max(self._used, row + 1)

    # -- NAND operations ----------------------------------------------------------------

    def page(self, row: int) -> np.ndarray:
        """A copy of the page at ``row`` (main + spare, FFh if never written)."""
        if not 0 <= row < self.geometry.pages:
            raise ValueError(f"row {row} is outside 0..{self.geometry.pages - 1}")
        if row < self._used:
            return self._pages[row].copy()
        return np.full(PAGE_SIZE, ERASED, np.uint8)

    def erase(self, block: int) -> None:
        """Erase a block (every byte FFh). Factory bad blocks are refused."""
        self._check_block(block)
        if block in self.factory_bad:
            raise ValueError(f"block {block} is a factory bad block")
        rows = self._rows(block)
        if rows.start < self._used:
            self._pages[rows.start : min(rows.stop, self._used)] = ERASED
        self._programmed.discard(block)

    def program(self, row: int, page: np.ndarray) -> None:
        """Program one page (``PAGE_SIZE`` bytes): bits go from 1 to 0 only."""
        page = np.asarray(page, np.uint8).reshape(PAGE_SIZE)
        if not 0 <= row < self.geometry.pages:
            raise ValueError(f"row {row} is outside 0..{self.geometry.pages - 1}")
        if row // self.pages_per_block in self.factory_bad:
            raise ValueError(f"row {row} is in factory bad block {row // self.pages_per_block}")
        self._store(row)
        self._pages[row] &= page
        self._programmed.add(row // self.pages_per_block)

    def mark_bad(self, block: int) -> None:
        """Mark a block bad as the logger does after a failed program or erase: 00h
        programmed at column 2048 of its page 0 (its other pages stay as they are)."""
        self._check_block(block)
        row = block * self.pages_per_block
        self._store(row)
        self._pages[row, PAGE_DATA_SIZE] = 0x00
        self.marked_bad.add(block)

    def next_free_row(self) -> int:
        """The row after the last programmed page, as the gateware's start-up scan finds
        it (0 on an empty chip); a new session starts there."""
        used = np.flatnonzero(np.any(self._pages[: self._used] != ERASED, axis=1))
        for row in used[::-1]:
            if row // self.pages_per_block not in self.bad_blocks:
                return int(row) + 1
        return 0

    def _good_row(self, row: int) -> int:
        """``row``, or the first page of the next good block if ``row``'s block is bad."""
        while row < self.geometry.pages and row // self.pages_per_block in self.bad_blocks:
            row = (row // self.pages_per_block + 1) * self.pages_per_block
        if row >= self.geometry.pages:
            raise ValueError("the flash is full: no good block left")
        return row

    # -- sessions ---------------------------------------------------------------------

    def append_session(self, header: SessionHeader, records: np.ndarray, *,
                       session_id: int | None = None, end: bool | SessionEnd = True,
                       program_failures: Collection[int] = (),
                       failed_page: str = "torn", power_loss_at: int | None = None,
                       seed: int = 0) -> SessionWrite:
        """Write one session after the last programmed page, as the logger does.

        Pages are programmed in order: the session header, the data pages (``page_seq``
        from 0), then, if ``end``, the session-end page (``end`` may give the counters;
        True computes them with :func:`session_end_for`). The last data page carries
        the last-page flag when the session stops normally.

        ``session_id``: None gives the row address of the header page, as the gateware
        does (docs/nand.md); an int keeps that id (``header.session_id`` is ignored).

        ``program_failures``: indexes into that page order (0 = header, 1 = first data
        page, ...) whose first program fails: the page is left as ``failed_page``
        (``torn``: part of its bits programmed, ``intact``: fully programmed although
        the status failed, ``erased``: nothing programmed), the block is marked bad and
        the page is programmed again at the start of the next good block.

        ``power_loss_at``: the index of the page whose program is cut: that page is torn
        (part of its bits programmed) and nothing after it is written (no last-page
        flag, no end page). ``seed`` drives which bits a torn page keeps.
        """
        if failed_page not in ("torn", "intact", "erased"):
            raise ValueError(f"failed_page must be torn, intact or erased, not {failed_page!r}")
        rng = np.random.default_rng(seed)
        row = self._good_row(self.next_free_row())
        sid = row if session_id is None else int(session_id)
        header = dataclasses.replace(header, session_id=sid)
        records = np.asarray(records, dtype=header.record.dtype)
        stopped = power_loss_at is None
        data = pack_data_pages(header, records, last=stopped)
        pages: list[np.ndarray | None] = [build_header_page(header), *data]
        if stopped and end is not False:
            pages.append(None)  # the end page, built when its counters are known
        failures = {int(i) for i in program_failures}
        rows: list[int] = []
        failed_rows: list[int] = []
        torn_row = None
        end_counters: SessionEnd | None = None
        for k, page in enumerate(pages):
            if page is None:
                end_counters = end if isinstance(end, SessionEnd) else session_end_for(
                    header, records, len(data), program_failures=len(failed_rows),
                    bad_blocks=len(self.bad_blocks))
                page = build_end_page(end_counters)
            row = self._good_row(row)
            block = row // self.pages_per_block
            if row % self.pages_per_block == 0 and block not in self._programmed:
                self.erase(block)
            if k == power_loss_at:
                self.program(row, _torn(page, rng))
                torn_row = row
                break
            if k in failures:
                if failed_page == "intact":
                    self.program(row, page)
                elif failed_page == "torn":
                    self.program(row, _torn(page, rng))
                failed_rows.append(row)
                self.mark_bad(block)
                row = self._good_row(row + 1)
                if row % self.pages_per_block == 0:
                    self.erase(row // self.pages_per_block)
            self.program(row, page)
            rows.append(row)
            row += 1
        data_rows = tuple(rows[1 : 1 + len(data)])
        rpp = records_per_page(header.record.size)
        complete_end = end_counters is not None and len(rows) == len(pages)
        return SessionWrite(
            session_id=sid, header_row=rows[0] if rows else None, data_rows=data_rows,
            end_row=rows[-1] if complete_end else None, failed_rows=tuple(failed_rows),
            torn_row=torn_row, records=min(len(data_rows) * rpp, len(records)),
            end=end_counters if complete_end else None)

    # -- dumps ------------------------------------------------------------------------

    def rows_used(self) -> int:
        """Rows up to the last one written or marked (what :meth:`dump` writes)."""
        return self._used

    def tobytes(self, layout: str = "raw", whole_chip: bool = False) -> bytes:
        """The dump as bytes (see :meth:`dump`)."""
        return self._dump_array(layout, whole_chip).tobytes()

    def dump(self, path: str | Path, layout: str = "raw", whole_chip: bool = False) -> int:
        """Write the chip to ``path`` as a NAND programmer reads it: ``layout`` ``raw``
        (main + spare areas) or ``data`` (main areas only). The dump stops after the last
        row written, unless ``whole_chip``. Returns the number of pages written."""
        pages = self._dump_array(layout, whole_chip)
        with open(path, "wb") as f:
            f.write(pages.tobytes())
        return len(pages)

    def _dump_array(self, layout: str, whole_chip: bool) -> np.ndarray:
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be raw or data, not {layout!r}")
        pages = self._pages[: self._used]
        if whole_chip and len(pages) < self.geometry.pages:
            full = np.full((self.geometry.pages, PAGE_SIZE), ERASED, np.uint8)
            full[: len(pages)] = pages
            pages = full
        return pages if layout == "raw" else pages[:, :PAGE_DATA_SIZE]


def _torn(page: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A page whose program was cut: each bit to be programmed (1 -> 0) made it with
    probability one half."""
    keep_erased = rng.integers(0, 256, PAGE_SIZE, dtype=np.uint8) & ~page
    return page | keep_erased


def write_image(path: str | Path, header: SessionHeader, records: np.ndarray, *,
                end: bool | SessionEnd = True, layout: str = "raw") -> int:
    """Write a complete image of one session: the session header page, ``records`` in
    data pages (the last one flagged) and, with ``end``, the session-end page, each with
    CRC and ECC, as in a fresh chip's raw dump (``layout="data"``: main areas only).
    The session id is ``header.session_id``. Returns the number of pages written."""
    flash = FlashImage()
    flash.append_session(header, records, session_id=header.session_id, end=end)
    return flash.dump(path, layout)
