"""The image reader: every intact page decoded, every bad page reported.

Reads a raw NAND dump (pages of main + spare area, :data:`~odoscope.host.format.PAGE_SIZE`
bytes, as the gateware writes them and the NAND model dumps them) or a data-only dump
(main areas only, 2048-byte pages: CRC, no ECC), of any size, memory-mapped chunk by
chunk. The page layouts are declared in :mod:`odoscope.host.format`; the reading rules
are in ``docs/format.md`` (generated from :func:`odoscope.host.format.format_markdown`).

Two passes:

1. :func:`scan_image` classifies every page (erased, intact after ECC and CRC, or
   bad with its cause), re-synchronises on the page magic after inserted or deleted
   bytes, recognises bad blocks, and keeps a compact index of the intact pages (a few
   dozen bytes each; bad pages are counted, and only the first
   :data:`KEEP_PROBLEMS` are kept in full). From the index it builds the sessions
   (:class:`SessionInfo`): pages grouped by session id, ordered by ``page_seq``,
   duplicates removed, cross-checked, missing, torn and trailing pages found.
2. :meth:`ImageScan.iter_records` reads the records of one session, in ``page_seq``
   order, a chunk at a time.

:func:`read_image` and :func:`iter_record_chunks` do both. Only :class:`FormatError`
is raised for a bad file, with a one-line message.
"""

from __future__ import annotations

import bisect
import dataclasses
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import bch
from .format import (
    CRC_SIZE,
    DATA_MAGIC,
    DATA_PAGE_HEADER,
    ECC_BYTES,
    ECC_OFFSET,
    ECC_SECTOR_SIZE,
    ECC_SECTORS,
    ECC_T,
    ERASED,
    FORMAT_VERSION,
    MAX_ODOMETERS,
    PAGE_DATA_SIZE,
    PAGE_FLAG_LAST,
    PAGE_SIZE,
    PAGES_PER_BLOCK,
    SESSION_END,
    SESSION_END_MAGIC,
    SESSION_HEADER,
    SESSION_MAGIC,
    FormatError,
    SessionEnd,
    SessionHeader,
    odometers_for_record_size,
    record_layout,
    records_per_page,
)

__all__ = [
    "CAUSES",
    "KEEP_PROBLEMS",
    "DecodeReport",
    "Image",
    "ImageScan",
    "PageProblem",
    "ProblemLog",
    "SessionInfo",
    "detect_layout",
    "iter_record_chunks",
    "read_image",
    "scan_image",
    "select_session",
]

#: Problems kept in full (page number and cause); beyond them only counts and runs.
KEEP_PROBLEMS = 1000
#: Runs of erased pages kept (to find erased pages inside sessions); beyond, counted.
KEEP_RUNS = 10_000
#: Warnings kept in :attr:`DecodeReport.errors`; beyond, counted.
KEEP_WARNINGS = 100
#: ECC-corrected pages whose corrected main area is kept for the second pass.
KEEP_CORRECTED = 4096
#: Missing page_seq ranges kept per session.
KEEP_RANGES = 100

#: What each problem key means (plural, as summaries print it).
CAUSES = {
    "magic": "pages with an unknown magic",
    "crc": "pages with a CRC mismatch",
    "ecc": "pages with uncorrectable ECC errors",
    "version": "pages of an unsupported format version",
    "record": "data pages with an invalid record size or count",
    "records": "data pages whose records disagree with their page header",
    "header": "session header pages with invalid values",
    "end": "session-end pages with invalid values",
    "size": "data pages whose record size differs from their session's",
    "torn": "torn pages (program cut by power loss?)",
    "erased": "erased pages inside a session",
    "conflict": "pages written twice with different content",
    "order": "data pages whose samples disagree with their page_seq",
    "beyond": "data pages beyond their session's last page",
}

_HDR, _DATA, _END = 0, 1, 2
_KIND_NAMES = ("session header", "data page", "session-end page")
_MAGICS = np.array([SESSION_MAGIC, DATA_MAGIC, SESSION_END_MAGIC], np.uint32)
_MAGIC_TAILS = np.frombuffer(b"SDE", np.uint8)


def _magic_offsets(buf: bytes) -> list[int]:
    """Every offset in ``buf`` where a page magic (``ODOS``, ``ODOD``, ``ODOE``) starts,
    overlapping ones included (``ODODOD`` holds two)."""
    a = np.frombuffer(buf, np.uint8)
    if len(a) < 4:
        return []
    at = np.flatnonzero(a[:-3] == ord("O"))
    at = at[(a[at + 1] == ord("D")) & (a[at + 2] == ord("O")) & np.isin(a[at + 3], _MAGIC_TAILS)]
    return at.tolist()

_VALID, _ERASED_PAGE, _BROKEN = 0, 1, 2
# broken-page causes (codes of the classification arrays)
_C_MAGIC, _C_CRC, _C_ECC, _C_VERSION, _C_RECORD, _C_MSG = 1, 2, 3, 4, 5, 6
_RECORD_FIXED = record_layout(1).size - 4  # record bytes besides the long counters
_ECC_SPAN = slice(PAGE_DATA_SIZE + ECC_OFFSET, PAGE_DATA_SIZE + ECC_OFFSET
                  + ECC_SECTORS * ECC_BYTES)
_ONES = np.array([bin(i).count("1") for i in range(256)], np.uint8)
_ALL_ONES = np.uint64(2**64 - 1)
_bitwise_count = getattr(np, "bitwise_count", None)  # numpy >= 2.0

_INDEX = np.dtype([
    ("slot", "<i8"), ("offset", "<i8"), ("kind", "u1"), ("session_id", "<u4"),
    ("page_seq", "<u4"), ("first_sample", "<u4"), ("last_sample", "<u4"),
    ("record_count", "<u2"), ("record_size", "<u2"), ("flags", "<u2"), ("crc", "<u4"),
    ("fixed", "?"),
])


# --------------------------------------------------------------------------- reports


@dataclass(frozen=True)
class PageProblem:
    """A page that could not be used (or that disagrees with its session), and why.

    ``page`` is the page's number in the file (its index counted in pages, continued
    across re-synchronisations); ``key`` the cause's key in :data:`CAUSES`."""

    page: int
    cause: str
    key: str = ""

    def __str__(self) -> str:
        return f"page {self.page}: {self.cause}"


class ProblemLog:
    """Problems counted per cause, with their runs of consecutive pages, and the first
    ``keep`` of them in full. Memory stays bounded whatever the number of bad pages."""

    def __init__(self, keep: int = KEEP_PROBLEMS) -> None:
        self.keep = keep
        self.kept: list[PageProblem] = []
        self._count: dict[str, int] = {}
        self._runs: dict[str, int] = {}
        self._first: dict[str, int] = {}
        self._last: dict[str, int] = {}

    def add(self, key: str, page: int, cause: str) -> None:
        """One problem on ``page``."""
        self.add_pages(key, np.array([page]), lambda i: cause)

    def add_pages(self, key: str, pages: np.ndarray, cause: Callable[[int], str]) -> None:
        """Problems of one cause on ``pages`` (increasing); ``cause(i)`` gives the text of
        the i-th, asked only for those kept in full."""
        pages = np.asarray(pages, np.int64)
        if len(pages) == 0:
            return
        runs = 1 + int(np.count_nonzero(np.diff(pages) != 1))
        if self._last.get(key) == int(pages[0]) - 1:
            runs -= 1
        self._count[key] = self._count.get(key, 0) + len(pages)
        self._runs[key] = self._runs.get(key, 0) + runs
        self._first[key] = min(self._first.get(key, int(pages[0])), int(pages[0]))
        self._last[key] = max(self._last.get(key, int(pages[-1])), int(pages[-1]))
        for i in range(min(self.keep - len(self.kept), len(pages))):
            self.kept.append(PageProblem(int(pages[i]), cause(i), key))

    def relabel(self, page: int, old: str, new: str, cause: str) -> None:
        """Move the problem of ``page`` from cause ``old`` to ``new`` with a new text."""
        if self._count.get(old, 0) == 0:
            return
        self._count[old] -= 1
        if self._count[old] == 0:
            for d in (self._count, self._runs, self._first, self._last):
                d.pop(old, None)
        self._count[new] = self._count.get(new, 0) + 1
        self._runs[new] = self._runs.get(new, 0) + 1
        self._first[new] = min(self._first.get(new, page), page)
        self._last[new] = max(self._last.get(new, page), page)
        for i, p in enumerate(self.kept):
            if p.page == page and p.key == old:
                self.kept[i] = PageProblem(page, cause, new)
                break

    def count(self, key: str | None = None) -> int:
        """Problems of cause ``key`` (all causes: None)."""
        return sum(self._count.values()) if key is None else self._count.get(key, 0)

    @property
    def total(self) -> int:
        return self.count()

    def causes(self) -> dict[str, dict[str, int]]:
        """Per cause key: ``pages``, ``runs``, ``first`` and ``last`` page."""
        return {k: {"pages": n, "runs": self._runs[k], "first": self._first[k],
                    "last": self._last[k]} for k, n in sorted(self._count.items())}

    def summary_lines(self) -> list[str]:
        """One line per cause, e.g. ``12345 erased pages inside a session in 17 runs
        (pages 64..12800)``."""
        out = []
        for key, c in self.causes().items():
            label = CAUSES.get(key, key)
            if c["pages"] == 1:
                out.append(f"1 {label.replace('pages', 'page', 1)} (page {c['first']})")
            else:
                out.append(f"{c['pages']} {label} in {c['runs']} run"
                           f"{'s' if c['runs'] > 1 else ''} (pages {c['first']}..{c['last']})")
        return out


@dataclass
class SessionInfo:
    """One session found in the image.

    Pages are numbered as in the file (:class:`PageProblem`). ``header`` / ``end``: the
    intact session header and session-end page (None if lost; ``header_problem`` says
    why a header page was rejected). ``data_pages``: distinct intact data pages,
    ``records`` their records; ``expected_pages``: data pages the session wrote, from
    its end page, else its last-page flag, else its highest ``page_seq`` + 1;
    ``missing_page_seqs`` of them not found (``missing_ranges``: the first
    :data:`KEEP_RANGES` as inclusive ``(first, last)``); ``torn_page``: the page cut
    by power loss, if one was found.
    """

    session_id: int
    first_page: int
    last_page: int
    header: SessionHeader | None = None
    header_page: int | None = None
    header_problem: str | None = None
    end: SessionEnd | None = None
    end_page: int | None = None
    record_size: int | None = None
    data_pages: int = 0
    records: int = 0
    first_sample: int | None = None
    last_sample: int | None = None
    expected_pages: int = 0
    missing_page_seqs: int = 0
    missing_ranges: list[tuple[int, int]] = field(default_factory=list)
    duplicate_pages: int = 0
    conflicting_pages: int = 0
    last_flag: bool = False
    torn_page: int | None = None
    _rows: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def complete(self) -> bool:
        """The session was stopped: its session-end page is intact."""
        return self.end is not None

    @property
    def n_odometers(self) -> int | None:
        return odometers_for_record_size(self.record_size) if self.record_size else None

    def status(self) -> str:
        """How the session ended, in words."""
        if self.end is not None:
            e = self.end
            flags = "".join(f", {f.name}" for f in e.flags)
            return (f"end page: {e.data_pages} data pages, {e.samples} samples, "
                    f"{e.records_written} records written, {e.overflow_count} overflow, "
                    f"{e.lost_records} lost{flags}")
        text = "no end page (power loss?)"
        if self.last_flag:
            text = "no end page, last data page flagged (end page lost)"
        if self.torn_page is not None:
            text += f", torn page {self.torn_page}"
        return text

    def summary(self) -> str:
        """One line: id, pages, records, samples, how it ended."""
        samples = (f"samples {self.first_sample}..{self.last_sample}"
                   if self.first_sample is not None else "no sample")
        missing = f", {self.missing_page_seqs} missing" if self.missing_page_seqs else ""
        header = "" if self.header is not None else ", no intact header"
        return (f"session 0x{self.session_id:08X}: pages {self.first_page}..{self.last_page}, "
                f"{self.data_pages} data pages{missing}, {self.records} records, {samples}"
                f"{header}; {self.status()}")

    def to_dict(self) -> dict:
        """JSON-ready description (finite numbers only)."""
        return {
            "session_id": self.session_id, "first_page": self.first_page,
            "last_page": self.last_page, "complete": self.complete,
            "header_page": self.header_page, "header_problem": self.header_problem,
            "header": self.header.to_dict() if self.header is not None else None,
            "end_page": self.end_page, "end": self.end.to_dict() if self.end else None,
            "status": self.status(), "record_size": self.record_size,
            "n_odometers": self.n_odometers, "data_pages": self.data_pages,
            "records": self.records, "first_sample": self.first_sample,
            "last_sample": self.last_sample, "expected_pages": self.expected_pages,
            "missing_page_seqs": self.missing_page_seqs,
            "missing_ranges": [list(r) for r in self.missing_ranges],
            "duplicate_pages": self.duplicate_pages,
            "conflicting_pages": self.conflicting_pages, "last_flag": self.last_flag,
            "torn_page": self.torn_page,
        }


@dataclass
class DecodeReport:
    """What the reader found.

    Whole image: ``pages`` (page slots read), ``header_pages`` / ``intact_data_pages`` /
    ``end_pages`` (intact pages of each kind, every session),
    ``erased_pages`` (in ``erased_runs`` runs), ``truncated_bytes``, ``layout`` and
    ``layout_reason``, ECC (``corrected_bits`` in ``corrected_sectors``,
    ``uncorrectable_sectors``, ``erased_bitflips``: 0 bits in erased sectors),
    ``bad_blocks`` (factory or marked bad, no intact page: skipped), ``marked_blocks``
    (marked bad by the logger, intact pages kept), ``realigned`` (times the reader
    re-synchronised on the page magic), ``sessions``, ``problems``.

    The chosen session (``session_id``, chosen as ``selection`` says):
    ``data_pages``, ``records``, ``missing_page_seqs``, ``duplicate_pages``.

    ``errors`` holds warnings (the first :data:`KEEP_WARNINGS`); ``bad_pages`` the first
    problems in full and ``n_bad_pages`` their total.
    """

    pages: int = 0
    header_pages: int = 0
    data_pages: int = 0
    end_pages: int = 0
    intact_data_pages: int = 0
    erased_pages: int = 0
    erased_runs: int = 0
    records: int = 0
    truncated_bytes: int = 0
    missing_page_seqs: int = 0
    duplicate_pages: int = 0
    errors: list[str] = field(default_factory=list)
    layout: str = "raw"
    layout_reason: str = ""
    corrected_bits: int = 0
    corrected_sectors: int = 0
    uncorrectable_sectors: int = 0
    erased_bitflips: int = 0
    bad_blocks: int = 0
    marked_blocks: int = 0
    realigned: int = 0
    sessions: list[SessionInfo] = field(default_factory=list)
    session_id: int | None = None
    selection: str = ""
    problems: ProblemLog = field(default_factory=ProblemLog)
    warnings_dropped: int = 0

    @property
    def bad_pages(self) -> list[PageProblem]:
        """The first :data:`KEEP_PROBLEMS` problems, in full."""
        return self.problems.kept

    @property
    def n_bad_pages(self) -> int:
        return self.problems.total

    def warn(self, message: str) -> None:
        """Add a warning (kept up to :data:`KEEP_WARNINGS`, then counted)."""
        if len(self.errors) < KEEP_WARNINGS:
            self.errors.append(message)
        else:
            self.warnings_dropped += 1

    def summary(self) -> str:
        """One line: the image's pages by kind, then the chosen session's data pages,
        records and missing pages, and the truncation."""
        text = (f"{self.pages} pages: {self.header_pages} header, {self.intact_data_pages} "
                f"data, {self.end_pages} end, {self.erased_pages} erased, {self.n_bad_pages} "
                "bad; ")
        if self.session_id is not None and len(self.sessions) > 1:
            text += (f"session 0x{self.session_id:08X}: {self.data_pages} data pages, "
                     f"{self.records} records")
        else:
            text += f"{self.records} records"
        if self.missing_page_seqs:
            text += f", {self.missing_page_seqs} data pages missing from the sequence"
        if self.truncated_bytes:
            text += f"; truncated ({self.truncated_bytes} bytes of an incomplete page ignored)"
        return text

    def ecc_summary(self) -> str:
        """One line on ECC and bad blocks."""
        if self.layout == "data":
            return "ECC: none (data-only dump: CRC only); bad blocks: unknown (no spare area)"
        def n(count: int, what: str) -> str:
            return f"{count} {what}{'' if count == 1 else 's'}"

        text = (f"ECC: {n(self.corrected_bits, 'bit')} corrected in "
                f"{n(self.corrected_sectors, 'sector')}, "
                f"{n(self.uncorrectable_sectors, 'uncorrectable sector')}")
        if self.erased_bitflips:
            text += f", {self.erased_bitflips} flipped bits in erased sectors"
        text += f"; bad blocks: {self.bad_blocks} skipped"
        if self.marked_blocks:
            text += f", {self.marked_blocks} marked bad by the logger (intact pages kept)"
        return text

    def to_dict(self) -> dict:
        """JSON-ready report (finite numbers only)."""
        return {
            "summary": self.summary(), "layout": self.layout,
            "layout_reason": self.layout_reason, "pages": self.pages,
            "header_pages": self.header_pages, "data_pages": self.data_pages,
            "intact_data_pages": self.intact_data_pages, "end_pages": self.end_pages,
            "erased_pages": self.erased_pages,
            "erased_runs": self.erased_runs, "records": self.records,
            "truncated_bytes": self.truncated_bytes,
            "missing_page_seqs": self.missing_page_seqs,
            "duplicate_pages": self.duplicate_pages,
            "ecc": {"corrected_bits": self.corrected_bits,
                    "corrected_sectors": self.corrected_sectors,
                    "uncorrectable_sectors": self.uncorrectable_sectors,
                    "erased_bitflips": self.erased_bitflips},
            "bad_blocks": self.bad_blocks, "marked_blocks": self.marked_blocks,
            "realigned": self.realigned,
            "session_id": self.session_id, "selection": self.selection,
            "sessions": [s.to_dict() for s in self.sessions],
            "n_bad_pages": self.n_bad_pages, "problems": self.problems.causes(),
            "bad_pages": [{"page": p.page, "cause": p.cause, "key": p.key}
                          for p in self.bad_pages],
            "errors": list(self.errors), "warnings_dropped": self.warnings_dropped,
        }


@dataclass
class Image:
    """A decoded image: the chosen session's header (None if no intact one was found),
    all its intact records sorted by ``sample_index``, the report, every session found
    and the chosen one."""

    header: SessionHeader | None
    records: np.ndarray
    report: DecodeReport
    sessions: list[SessionInfo] = field(default_factory=list)
    session: SessionInfo | None = None


# --------------------------------------------------------------------------- the file


class _Source:
    """An image file seen as pages of ``page_size`` bytes from any byte offset; each
    chunk is its own short-lived memory map, so the resident memory stays at one chunk
    whatever the file size."""

    def __init__(self, path: str | Path, page_size: int) -> None:
        self.path = Path(path)
        self.size = _file_size(self.path)
        self.page_size = page_size
        self._file = None
        if self.size < page_size:
            raise FormatError(f"{self.path}: no complete page ({self.size} bytes; a page is "
                              f"{page_size})")

    def map(self, offset: int, count: int) -> np.ndarray:
        return np.memmap(self.path, np.uint8, "r", offset=offset,
                         shape=(count, self.page_size))

    def read(self, offset: int, nbytes: int) -> bytes:
        if self._file is None:
            self._file = open(self.path, "rb")  # closed by close()
        self._file.seek(offset)
        return self._file.read(nbytes)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _file_size(path: Path) -> int:
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, not an image")
    try:
        return path.stat().st_size
    except OSError as e:
        raise FormatError(f"{path}: cannot read: {e.strerror}") from None


def detect_layout(path: str | Path, layout: str | None = None) -> tuple[str, str]:
    """The dump layout of ``path``: ``raw`` (pages with spare area, 2112 bytes) or
    ``data`` (main areas only, 2048 bytes), and why. ``layout`` given: that one. Else
    the file size decides when it is a multiple of one page size only; otherwise the
    first pages do (the layout under which more of them are intact), else the first
    intact main area found anywhere (raw if its BCH parity follows it); ``raw`` when
    nothing tells. Raises FormatError for an unknown ``layout`` or an unreadable file."""
    if layout is not None:
        if layout not in ("raw", "data"):
            raise FormatError(f"unknown layout {layout!r} (raw or data)")
        return layout, "as asked"
    path = Path(path)
    size = _file_size(path)
    raw_fit, data_fit = size % PAGE_SIZE == 0, size % PAGE_DATA_SIZE == 0
    if size and raw_fit != data_fit:
        got, other = (PAGE_SIZE, PAGE_DATA_SIZE) if raw_fit else (PAGE_DATA_SIZE, PAGE_SIZE)
        return ("raw" if raw_fit else "data",
                f"the file size is a multiple of {got} bytes, not of {other}")
    intact = {}
    for name, p in (("raw", PAGE_SIZE), ("data", PAGE_DATA_SIZE)):
        n = min(size // p, 4 * PAGES_PER_BLOCK)
        if n == 0:
            intact[name] = 0
            continue
        pages = np.memmap(path, np.uint8, "r", shape=(n, p))
        magic = np.ascontiguousarray(pages[:, :4]).view("<u4")[:, 0]
        known = np.flatnonzero(np.isin(magic, _MAGICS))
        stored = np.ascontiguousarray(pages[known, PAGE_DATA_SIZE - CRC_SIZE:PAGE_DATA_SIZE])
        intact[name] = int(np.count_nonzero(
            _crcs(pages, known) == stored.view("<u4")[:, 0])) if len(known) else 0
        del pages
    if intact["raw"] != intact["data"]:
        best = "raw" if intact["raw"] > intact["data"] else "data"
        return best, (f"among the first pages, {intact['raw']} are intact as {PAGE_SIZE}-byte "
                      f"pages, {intact['data']} as {PAGE_DATA_SIZE}-byte pages")
    found = _first_page_off_grid(path, size)
    if found is not None:
        at, with_ecc = found
        if with_ecc:
            return "raw", f"the intact page at byte {at} is followed by its ECC"
        return "data", f"the intact page at byte {at} is not followed by its ECC"
    return "raw", "assumed: neither the file size nor the first pages tell"


def _first_page_off_grid(path: Path, size: int) -> tuple[int, bool] | None:
    """The first intact main area anywhere in the first pages of the file, and whether
    its BCH parity follows it (as in a raw page), or None."""
    with open(path, "rb") as f:
        buf = f.read(min(size, 4 * PAGES_PER_BLOCK * PAGE_SIZE))
    span = PAGE_DATA_SIZE - CRC_SIZE
    for at in _magic_offsets(buf):
        if at + PAGE_DATA_SIZE > len(buf):
            break
        main = np.frombuffer(buf, np.uint8, PAGE_DATA_SIZE, at)
        if zlib.crc32(main[:span]) != int.from_bytes(buf[at + span : at + PAGE_DATA_SIZE],
                                                     "little"):
            continue
        parity = np.frombuffer(buf[at + PAGE_DATA_SIZE + ECC_OFFSET : at + PAGE_DATA_SIZE
                                   + ECC_OFFSET + ECC_SECTORS * ECC_BYTES], np.uint8)
        with_ecc = len(parity) == ECC_SECTORS * ECC_BYTES and np.array_equal(
            parity, bch.encode_pages(main[None, :].copy())[0])
        return at, with_ecc
    return None


# --------------------------------------------------------------------------- pages


def _crcs(pages: np.ndarray, which: np.ndarray) -> np.ndarray:
    """CRC-32 of the main area (less the CRC field) of the pages ``which``."""
    span = PAGE_DATA_SIZE - CRC_SIZE
    crc = zlib.crc32
    step = pages.shape[1]
    if pages.flags.c_contiguous:
        flat = memoryview(pages.reshape(-1))
        return np.fromiter((crc(flat[j * step : j * step + span]) for j in which.tolist()),
                           np.uint32, len(which))
    return np.fromiter((crc(memoryview(np.ascontiguousarray(pages[j, :span])))
                        for j in which.tolist()), np.uint32, len(which))


def _u32(a: np.ndarray, offset: int) -> np.ndarray:
    """The little-endian u32 at ``offset`` of each row, as a new writable array."""
    return np.array(a[:, offset : offset + 4]).view("<u4")[:, 0]


def _magic_distance(magic: np.ndarray) -> np.ndarray:
    """Bits by which each magic differs from the nearest known magic."""
    x = magic[:, None] ^ _MAGICS[None, :]
    ones = _ONES[x.view(np.uint8).reshape(len(magic), len(_MAGICS), 4)].sum(axis=2)
    return ones.min(axis=1)


def _zero_bits(a: np.ndarray) -> np.ndarray:
    """0 bits of each row of a uint8 array (rows of a multiple of 8 bytes)."""
    words = np.ascontiguousarray(a).view("<u8")
    if _bitwise_count is not None:
        return _bitwise_count(~words).sum(axis=-1, dtype=np.int64)
    return (8 * a.shape[-1] - _ONES[a].sum(axis=-1, dtype=np.int64))


def _sector_zero_bits(pages: np.ndarray, raw: bool) -> np.ndarray:
    """(n, ECC_SECTORS) 0 bits of each sector, with its parity bytes in the raw layout."""
    n = len(pages)
    main = np.ascontiguousarray(pages[:, :PAGE_DATA_SIZE]).reshape(n, ECC_SECTORS,
                                                                    ECC_SECTOR_SIZE)
    zeros = _zero_bits(main)
    if raw:
        ecc = np.full((n, ECC_SECTORS, 16), ERASED, np.uint8)
        ecc[:, :, :ECC_BYTES] = np.ascontiguousarray(pages[:, _ECC_SPAN]).reshape(
            n, ECC_SECTORS, ECC_BYTES)
        zeros += _zero_bits(ecc)
    return zeros


def _erased(pages: np.ndarray, raw: bool) -> tuple[np.ndarray, np.ndarray]:
    """Which pages are erased: every sector all FFh but for at most ECC_T 0 bits (with
    its parity bytes in the raw layout); and the 0 bits of each such page."""
    n = len(pages)
    erased = np.zeros(n, bool)
    flips = np.zeros(n, np.int64)
    if n == 0:
        return erased, flips
    main = np.ascontiguousarray(pages[:, :PAGE_DATA_SIZE])
    words = main.view("<u8").reshape(n, ECC_SECTORS, ECC_SECTOR_SIZE // 8)
    not_ones = np.count_nonzero(words != _ALL_ONES, axis=2)
    maybe = np.flatnonzero((not_ones <= ECC_T).all(axis=1))
    if len(maybe):
        zeros = _sector_zero_bits(pages[maybe], raw)
        ok = (zeros <= ECC_T).all(axis=1)
        erased[maybe[ok]] = True
        flips[maybe[ok]] = zeros[ok].sum(axis=1)
    return erased, flips


@dataclass
class _Classified:
    """The classification of a run of pages (index j = page j of the run)."""

    code: np.ndarray                 # _VALID, _ERASED_PAGE, _BROKEN
    cause: np.ndarray                # _C_* for broken pages
    detail: np.ndarray               # (n, 3) int64 numbers of the cause
    messages: dict[int, str]         # j -> text of a _C_MSG cause
    msg_keys: dict[int, str]         # j -> problem key of a _C_MSG cause
    header_sids: dict[int, int]      # j -> session id of a rejected header page
    rows: np.ndarray                 # _INDEX rows of the valid pages (slot = j)
    headers: dict[int, SessionHeader]
    ends: dict[int, SessionEnd]
    unc: np.ndarray                  # uncorrectable sectors of broken pages
    fixed_main: dict[int, np.ndarray] = field(default_factory=dict)  # j -> corrected main
    corrected_bits: np.ndarray | None = None  # per page: bits the ECC corrected
    corrected_sectors: np.ndarray | None = None  # per page: sectors it corrected
    erased_flips: np.ndarray | None = None  # per erased page: its 0 bits


def _classify(pages: np.ndarray, raw: bool, check_crc: bool, full_ecc: bool) -> _Classified:
    """Classify pages ((n, page size) uint8): erased, intact (after ECC correction in the
    raw layout) or broken with a cause; parse and check the intact ones."""
    n = len(pages)
    code = np.full(n, _VALID, np.int8)
    cause = np.zeros(n, np.int8)
    detail = np.zeros((n, 3), np.int64)
    unc = np.zeros(n, np.int8)
    messages: dict[int, str] = {}
    msg_keys: dict[int, str] = {}
    out = _Classified(code, cause, detail, messages, msg_keys, {}, np.zeros(0, _INDEX), {}, {},
                      unc)
    out.corrected_bits = np.zeros(n, np.int64)
    out.corrected_sectors = np.zeros(n, np.int64)
    out.erased_flips = np.zeros(n, np.int64)
    if n == 0:
        return out
    magic = _u32(pages, 0)
    known = np.isin(magic, _MAGICS)
    ok = known.copy()
    stored = _u32(pages, PAGE_DATA_SIZE - CRC_SIZE)
    computed = np.zeros(n, np.uint32)
    if check_crc:
        idx = np.flatnonzero(known)
        computed[idx] = _crcs(pages, idx)
        ok[idx] = computed[idx] == stored[idx]
    fixed_pages = None  # corrected copies of the pages the ECC made intact
    suspects = np.flatnonzero(~ok)
    if len(suspects):
        erased, flips = _erased(pages[suspects], raw)
        code[suspects[erased]] = _ERASED_PAGE
        out.erased_flips[suspects] = flips
        suspects = suspects[~erased]
    decode = suspects[:0]
    if raw and check_crc:
        decode = suspects[_magic_distance(magic[suspects]) <= ECC_T]
        if full_ecc:
            decode = np.union1d(decode, np.flatnonzero(ok))
    nerr = np.zeros((n, ECC_SECTORS), np.int64)
    fixed = np.zeros(0, np.int64)
    if len(decode):
        sub = np.ascontiguousarray(pages[decode])
        main, errs = bch.decode_pages(np.ascontiguousarray(sub[:, :PAGE_DATA_SIZE]),
                                      np.ascontiguousarray(sub[:, _ECC_SPAN]))
        nerr[decode] = errs
        changed = np.flatnonzero(np.any(main != sub[:, :PAGE_DATA_SIZE], axis=1))
        if len(changed):
            sub = sub[changed]
            sub[:, :PAGE_DATA_SIZE] = main[changed]
            j = decode[changed]
            magic[j] = _u32(sub, 0)
            stored[j] = _u32(sub, PAGE_DATA_SIZE - CRC_SIZE)
            computed[j] = _crcs(sub, np.arange(len(sub)))
            now_ok = np.isin(magic[j], _MAGICS) & (computed[j] == stored[j])
            fixed, fixed_pages = j[now_ok], sub[now_ok]
            ok[fixed] = True
    bad = np.flatnonzero(~ok & (code != _ERASED_PAGE))
    if len(bad):
        code[bad] = _BROKEN
        n_unc = np.count_nonzero(nerr[bad] < 0, axis=1)
        unc[bad] = n_unc
        is_known = np.isin(magic[bad], _MAGICS)
        cause[bad] = np.where(~is_known, _C_MAGIC, np.where(n_unc > 0, _C_ECC, _C_CRC))
        detail[bad, 0] = np.where(is_known, n_unc, magic[bad])
        detail[bad, 1] = stored[bad]
        detail[bad, 2] = computed[bad]
    good = ok & (code == _VALID)
    corrected = np.where(good[:, None], np.maximum(nerr, 0), 0)
    out.corrected_bits = corrected.sum(axis=1)
    out.corrected_sectors = np.count_nonzero(corrected, axis=1)
    is_fixed = np.zeros(n, bool)
    is_fixed[fixed] = True
    plain = np.flatnonzero(good & ~is_fixed)
    parts = [_parse_valid(pages, plain, plain, False, stored, out)]
    if len(fixed):
        parts.append(_parse_valid(fixed_pages, np.arange(len(fixed)), fixed, True, stored, out))
        out.fixed_main = {int(j): fixed_pages[k, :PAGE_DATA_SIZE] for k, j in enumerate(fixed)}
    out.rows = np.concatenate(parts) if len(parts) > 1 else parts[0]
    return out


def _kinds(magic: np.ndarray) -> np.ndarray:
    return np.select([magic == SESSION_MAGIC, magic == DATA_MAGIC], [_HDR, _DATA], _END)


def _parse_valid(src: np.ndarray, at: np.ndarray, ids: np.ndarray, fixed: bool,
                 stored: np.ndarray, out: _Classified) -> np.ndarray:
    """Check and index intact pages: ``src[at[i]]`` is the page of index ``ids[i]`` in the
    classified run. Rejects those whose fields are out of range or whose records disagree
    with their page header; returns the index rows (slot = index) of the others."""
    rows = np.zeros(len(ids), _INDEX)
    if len(ids) == 0:
        return rows
    code, cause, detail = out.code, out.cause, out.detail
    head = np.ascontiguousarray(src[at, : DATA_PAGE_HEADER.size]).view(
        DATA_PAGE_HEADER.dtype)[:, 0]
    kind = _kinds(head["magic"])
    version = head["format_version"].astype(np.int64)
    bad_version = version != FORMAT_VERSION
    for j, k, v in zip(ids[bad_version], kind[bad_version], version[bad_version], strict=True):
        code[j], cause[j] = _BROKEN, _C_VERSION
        detail[j, 0], detail[j, 1] = k, v
    keep = ~bad_version
    rows["slot"] = ids
    rows["kind"] = kind
    rows["session_id"] = head["session_id"]
    rows["crc"] = stored[ids]
    rows["fixed"] = fixed
    for pos in np.flatnonzero(keep & (kind != _DATA)).tolist():
        j = int(ids[pos])
        page = src[at[pos]]
        try:
            if kind[pos] == _HDR:
                raw = np.frombuffer(page[: SESSION_HEADER.size].tobytes(), SESSION_HEADER.dtype)
                out.headers[j] = SessionHeader.unpack(raw[0])
            else:
                raw = np.frombuffer(page[: SESSION_END.size].tobytes(), SESSION_END.dtype)
                out.ends[j] = SessionEnd.unpack(raw[0])
        except FormatError as e:
            keep[pos] = False
            code[j], cause[j] = _BROKEN, _C_MSG
            out.messages[j] = str(e)
            out.msg_keys[j] = "header" if kind[pos] == _HDR else "end"
            if kind[pos] == _HDR:
                out.header_sids[j] = int(raw[0]["session_id"])
    data = np.flatnonzero(keep & (kind == _DATA))
    if len(data):
        h = head[data]
        rs = h["record_size"].astype(np.int64)
        count = h["record_count"].astype(np.int64)
        extra = rs - _RECORD_FIXED
        valid_rs = (extra > 0) & (extra % 4 == 0) & (extra // 4 <= MAX_ODOMETERS)
        rpp = np.where(valid_rs, (PAGE_DATA_SIZE - DATA_PAGE_HEADER.size - CRC_SIZE)
                       // np.maximum(rs, 1), 0)
        bad = ~valid_rs | (count > rpp)
        for pos in np.flatnonzero(bad).tolist():
            j = int(ids[data[pos]])
            code[j], cause[j] = _BROKEN, _C_RECORD
            detail[j] = (rs[pos], count[pos], rpp[pos])
            keep[data[pos]] = False
        rows["page_seq"][data] = h["page_seq"]
        rows["first_sample"][data] = h["first_sample"]
        rows["record_count"][data] = h["record_count"]
        rows["record_size"][data] = h["record_size"]
        rows["flags"][data] = h["page_flags"]
        good = data[~bad]
        sizes = rs[~bad]
        while len(good):
            size = int(sizes[0])
            same = sizes == size
            _check_records(src, at[good[same]], size, rows, good[same], keep, out)
            good, sizes = good[~same], sizes[~same]
    return rows[keep]


def _check_records(src: np.ndarray, at: np.ndarray, rs: int, rows: np.ndarray,
                   sel: np.ndarray, keep: np.ndarray, out: _Classified) -> None:
    """Cross-check the records of data pages ``src[at]`` of record size ``rs`` with their
    header (``rows[sel]``): the first record's ``sample_index`` is ``first_sample`` and
    they increase. Sets ``last_sample``; rejects the pages that disagree."""
    rpp = records_per_page(rs)
    base = src if src.flags.c_contiguous else np.ascontiguousarray(src)
    si_all = np.ndarray((len(base), rpp), "<u4", buffer=base, offset=DATA_PAGE_HEADER.size,
                        strides=(base.shape[1], rs))
    si = si_all[at]
    count = rows["record_count"][sel].astype(np.int64)
    used = np.arange(rpp)[None, :] < count[:, None]
    first_ok = (count == 0) | (si[:, 0] == rows["first_sample"][sel])
    step_ok = (si[:, 1:] > si[:, :-1]) | ~used[:, 1:]
    rising = step_ok.all(axis=1)
    rows["last_sample"][sel] = np.where(
        count > 0, si[np.arange(len(si)), np.maximum(count - 1, 0)], rows["first_sample"][sel])
    for pos in np.flatnonzero(~(first_ok & rising)).tolist():
        j = int(rows["slot"][sel[pos]])
        out.code[j], out.cause[j] = _BROKEN, _C_MSG
        out.msg_keys[j] = "records"
        if not first_ok[pos]:
            out.messages[j] = (f"first record's sample_index {int(si[pos, 0])} differs from the "
                               f"page's first_sample {int(rows['first_sample'][sel[pos]])}")
        else:
            k = int(np.flatnonzero(~step_ok[pos])[0])
            out.messages[j] = (f"sample_index goes from {int(si[pos, k])} to "
                               f"{int(si[pos, k + 1])} at record {k + 1}: not increasing")
        keep[sel[pos]] = False


def _cause_text(cause: int, d: np.ndarray) -> str:
    """The text of a broken page's cause from its code and numbers."""
    if cause == _C_MAGIC:
        return f"unknown magic 0x{int(d[0]):08X}"
    if cause == _C_CRC:
        return f"CRC mismatch (stored 0x{int(d[1]):08X}, computed 0x{int(d[2]):08X})"
    if cause == _C_ECC:
        return (f"uncorrectable ECC errors in {int(d[0])} of {ECC_SECTORS} sectors and "
                f"CRC mismatch (stored 0x{int(d[1]):08X}, computed 0x{int(d[2]):08X})")
    if cause == _C_VERSION:
        return (f"{_KIND_NAMES[int(d[0])]} of unsupported format version {int(d[1])} "
                f"(this reader knows {FORMAT_VERSION})")
    rs, count, rpp = (int(x) for x in d)
    if odometers_for_record_size(rs) is None:
        return f"invalid record size {rs}"
    return f"record count {count} exceeds {rpp}"


_KEY_OF = {_C_MAGIC: "magic", _C_CRC: "crc", _C_ECC: "ecc", _C_VERSION: "version",
           _C_RECORD: "record"}
_KEY_NAMES = np.array(["", "magic", "crc", "ecc", "version", "record", ""], dtype=object)


# --------------------------------------------------------------------------- pass 1


class _Runs:
    """Runs of consecutive page numbers, the first ``keep`` kept."""

    def __init__(self, keep: int = KEEP_RUNS) -> None:
        self.keep = keep
        self.starts: list[int] = []
        self.ends: list[int] = []  # exclusive
        self.count = 0
        self.pages = 0
        self._end = -1

    def add(self, pages: np.ndarray) -> None:
        if len(pages) == 0:
            return
        self.pages += len(pages)
        cut = np.flatnonzero(np.diff(pages) != 1) + 1
        starts = np.concatenate([[0], cut])
        stops = np.concatenate([cut, [len(pages)]])
        firsts = pages[starts].astype(np.int64)
        ends = pages[stops - 1].astype(np.int64) + 1
        if firsts[0] == self._end:  # the previous run goes on
            if self.ends and self.ends[-1] == firsts[0]:
                self.ends[-1] = int(ends[0])
            firsts, ends = firsts[1:], ends[1:]
        self.count += len(firsts)
        room = self.keep - len(self.starts)
        self.starts.extend(firsts[:room].tolist())
        self.ends.extend(ends[:room].tolist())
        self._end = int(pages[-1]) + 1

    def inside(self, lo: int, hi: int) -> list[tuple[int, int]]:
        """Kept runs clipped to the open interval (lo, hi), as [start, stop)."""
        out = []
        k = bisect.bisect_right(self.ends, lo)
        while k < len(self.starts) and self.starts[k] < hi:
            a, b = max(self.starts[k], lo + 1), min(self.ends[k], hi)
            if a < b:
                out.append((a, b))
            k += 1
        return out


class _Scanner:
    """Pass 1: classify every page of the file, chunk by chunk."""

    def __init__(self, path: str | Path, layout: str, reason: str, check_crc: bool,
                 full_ecc: bool, chunk_pages: int) -> None:
        self.raw = layout == "raw"
        self.page_size = PAGE_SIZE if self.raw else PAGE_DATA_SIZE
        self.src = _Source(path, self.page_size)
        self.check_crc, self.full_ecc = check_crc, full_ecc
        self.chunk_pages = max(int(chunk_pages), 1)
        self.report = DecodeReport(layout=layout, layout_reason=reason)
        self.log = self.report.problems
        self.parts: list[np.ndarray] = []
        self.headers: dict[int, SessionHeader] = {}
        self.ends: dict[int, SessionEnd] = {}
        self.header_problems: dict[int, tuple[int, str]] = {}
        self.erased = _Runs()
        self.marked: list[int] = []
        self.transitions: dict[int, tuple[int, int, str]] = {}
        self.fixed_main: dict[int, np.ndarray] = {}  # offset -> corrected main area
        self._pending: dict | None = None  # rows of the open block
        self._prev: tuple[int, int, int] = (-2, _ERASED_PAGE, -1)  # slot, code, session

    # -- the loop ---------------------------------------------------------------------

    def run(self) -> None:
        try:
            self._run()
        finally:
            self.src.close()

    def _run(self) -> None:
        p, size, ppb = self.page_size, self.src.size, PAGES_PER_BLOCK
        pos, slot = 0, 0
        while True:
            while pos + p <= size:
                n = (slot + self.chunk_pages) // ppb * ppb - slot
                if n <= 0:
                    n = self.chunk_pages
                n = min(n, (size - pos) // p)
                pages = self.src.map(pos, n)
                c = _classify(pages, self.raw, self.check_crc, self.full_ecc)
                cut = self._resync(c, pos, slot)
                keep, next_pos, next_slot = (n, pos + n * p, slot + n) if cut is None else cut
                self._record(c, pages, keep, pos, slot)
                del pages
                pos, slot = next_pos, next_slot
            # bytes left over: a shifted page may still end the file
            at = self._search(max(pos - p + 1, 0), size, pos) if pos < size else None
            if at is None:
                break
            self._realigned(slot, at, at - (pos - p) - p)
            pos = at
        self._flush(final=True)
        self.report.pages = slot
        self.report.erased_runs = self.erased.count
        rest = size - pos
        if rest:
            self.report.truncated_bytes = rest
            self.report.warn(f"page {slot}: truncated, {rest} of {p} bytes present")

    def _search(self, lo: int, hi: int, pos: int) -> int | None:
        """The first offset in [lo, hi) where an intact page starts off the page grid of
        ``pos`` (after ``pos - page size``), or None."""
        p, size = self.page_size, self.src.size
        buf = self.src.read(lo, hi - lo)
        for k in _magic_offsets(buf):
            at = lo + k
            if (at - pos) % p == 0 or at + p > size or at <= pos - p:
                continue
            page = np.frombuffer(self.src.read(at, p), np.uint8).reshape(1, p)
            if _classify(page, self.raw, self.check_crc, self.full_ecc).code[0] == _VALID:
                return at
        return None

    def _realigned(self, number: int, at: int, delta: int) -> None:
        self.report.realigned += 1
        self.report.warn(f"page {number}: found at byte offset {at}, {delta:+d} bytes off the "
                         "page grid (bytes inserted or deleted before it); reading goes on "
                         "from there")

    def _resync(self, c: _Classified, pos: int, slot: int) -> tuple[int, int, int] | None:
        """After bytes inserted or deleted, pages no longer start on the page grid: look
        for an intact page starting off the grid near each broken page. Returns (pages
        of this chunk to keep, offset and number of the next page), or None."""
        broken = np.flatnonzero(c.code == _BROKEN)
        if len(broken) == 0:
            return None
        p, size = self.page_size, self.src.size
        # the windows around the broken pages, merged where they overlap
        lo = np.maximum(pos + broken * p - p + 1, max(pos - p + 1, 0))
        hi = np.minimum(pos + (broken + 1) * p + p - 1, size)
        starts = np.flatnonzero(np.concatenate([[True], lo[1:] > hi[:-1]]))
        stops = np.concatenate([starts[1:], [len(broken)]]) - 1
        for lo_, hi_ in zip(lo[starts].tolist(), hi[stops].tolist(), strict=True):
            at = self._search(lo_, hi_, pos)
            if at is None:
                continue
            r = at - pos
            o, x = divmod(r, p) if r > 0 else (-1, r + p)
            if x < p // 2:  # the page in which it starts is a remnant of it
                keep, number, delta = o, slot + max(o, 0), x
            else:
                keep, number, delta = o + 1, slot + o + 1, x - p
            self._realigned(number, at, delta)
            return min(max(keep, 0), len(c.code)), at, number
        return None

    def _record(self, c: _Classified, pages: np.ndarray, keep: int, pos: int, slot: int
                ) -> None:
        """Take the first ``keep`` pages of a classified chunk into the index and logs."""
        p = self.page_size
        r = self.report
        rows = c.rows[c.rows["slot"] < keep].copy()
        local = rows["slot"].copy()
        rows["offset"] = pos + local * p
        rows["slot"] = slot + local
        if len(rows):
            self.parts.append(rows)
        for j, h in c.headers.items():
            if j < keep:
                self.headers[slot + j] = h
        for j, e in c.ends.items():
            if j < keep:
                self.ends[slot + j] = e
        for j, main in c.fixed_main.items():
            if j < keep and len(self.fixed_main) < KEEP_CORRECTED:
                self.fixed_main[pos + j * p] = main
        for j, sid in c.header_sids.items():
            if j < keep and sid not in self.header_problems:
                self.header_problems[sid] = (slot + j, c.messages[j])
        r.header_pages += int(np.count_nonzero(rows["kind"] == _HDR))
        r.end_pages += int(np.count_nonzero(rows["kind"] == _END))
        r.intact_data_pages += int(np.count_nonzero(rows["kind"] == _DATA))
        r.corrected_bits += int(c.corrected_bits[:keep].sum())
        r.corrected_sectors += int(c.corrected_sectors[:keep].sum())
        r.erased_bitflips += int(c.erased_flips[:keep].sum())
        code = c.code[:keep]
        sid = np.full(keep, -1, np.int64)
        sid[local] = rows["session_id"]
        marker = np.zeros(keep, bool)
        if self.raw and keep:
            numbers = slot + np.arange(keep)
            first_pages = np.flatnonzero(numbers % PAGES_PER_BLOCK < 2)
            marker[first_pages] = pages[first_pages, PAGE_DATA_SIZE] != ERASED
        self._feed(slot, code, sid, marker, c)

    # -- blocks -----------------------------------------------------------------------

    def _feed(self, slot: int, code: np.ndarray, sid: np.ndarray, marker: np.ndarray,
              c: _Classified) -> None:
        """Queue classified pages; they are accounted for block by block once their block
        is complete (a bad block, marked and without any intact page, is counted and its
        pages are not reported one by one)."""
        n = len(code)
        part = {"numbers": slot + np.arange(n, dtype=np.int64), "code": code.copy(),
                "sid": sid, "marker": marker, "unc": c.unc[:n].copy(),
                "cause": c.cause[:n].copy(), "detail": c.detail[:n].copy(),
                "msgs": {slot + j: (c.msg_keys[j], t) for j, t in c.messages.items() if j < n}}
        if self._pending is not None:
            old = self._pending
            part = {k: (np.concatenate([old[k], part[k]]) if k != "msgs"
                        else {**old[k], **part[k]}) for k in part}
            self._pending = None
        self._judge(part, final=False)

    def _flush(self, final: bool = True) -> None:
        if self._pending is not None:
            part, self._pending = self._pending, None
            self._judge(part, final=True)

    def _judge(self, part: dict, final: bool) -> None:
        numbers = part["numbers"]
        if len(numbers) == 0:
            return
        ppb = PAGES_PER_BLOCK
        stop = len(numbers)
        if not final and (int(numbers[-1]) + 1) % ppb:
            stop = int(np.searchsorted(numbers, int(numbers[-1]) // ppb * ppb))
            self._pending = {k: (v[stop:] if k != "msgs" else v) for k, v in part.items()}
        if stop == 0:
            return
        blocks = numbers[:stop] // ppb
        edges = np.flatnonzero(np.diff(blocks)) + 1
        firsts = np.concatenate([[0], edges])
        marked = np.logical_or.reduceat(part["marker"][:stop], firsts)
        if not marked.any():
            self._emit(part, 0, stop, bad=False, marked_blocks=0)
            return
        valid = np.logical_or.reduceat(part["code"][:stop] == _VALID, firsts)
        stops = np.concatenate([edges, [stop]])
        for a, b, mk, ok in zip(firsts.tolist(), stops.tolist(), marked.tolist(),
                                valid.tolist(), strict=True):
            self._emit(part, a, b, bad=mk and not ok, marked_blocks=int(mk and ok))

    def _emit(self, part: dict, a: int, b: int, bad: bool, marked_blocks: int) -> None:
        """Account for pages [a, b) of ``part``: erased runs, and the broken pages unless
        they lie in a bad block."""
        r = self.report
        numbers, code = part["numbers"][a:b], part["code"][a:b]
        erased = numbers[code == _ERASED_PAGE]
        self.erased.add(erased)
        r.erased_pages += len(erased)
        prev = self._prev
        self._prev = (int(numbers[-1]), int(code[-1]), int(part["sid"][b - 1]))
        if bad:
            r.bad_blocks += 1
            self._prev = (int(numbers[-1]), _BROKEN, -1)
            return
        if marked_blocks:
            r.marked_blocks += marked_blocks
            self.marked.append(int(numbers[0]) // PAGES_PER_BLOCK)
        broken = np.flatnonzero(code == _BROKEN) + a
        if len(broken) == 0:
            return
        r.uncorrectable_sectors += int(part["unc"][broken].sum())
        cause, detail, msgs = part["cause"], part["detail"], part["msgs"]
        keys = _KEY_NAMES[cause[broken]]
        for i in np.flatnonzero(cause[broken] == _C_MSG).tolist():
            keys[i] = msgs[int(part["numbers"][broken[i]])][0]
        for key in dict.fromkeys(keys.tolist()):
            js = broken[keys == key]

            def text(i: int, js: np.ndarray = js) -> str:
                j = int(js[i])
                if cause[j] == _C_MSG:
                    return msgs[int(part["numbers"][j])][1]
                return _cause_text(int(cause[j]), detail[j])

            self.log.add_pages(key, part["numbers"][js], text)
        # a broken page right after an intact page: torn, if that page ends its session
        prev_code = np.concatenate([[prev[1]], code[:-1]])
        prev_sid = np.concatenate([[prev[2]], part["sid"][a : b - 1]])
        prev_num = np.concatenate([[prev[0]], numbers[:-1]])
        after = np.flatnonzero((code == _BROKEN) & (prev_code == _VALID)
                               & (prev_num == numbers - 1))
        for k in after.tolist():
            key = str(keys[np.searchsorted(broken, a + k)])
            self.transitions[int(prev_sid[k])] = (int(prev_num[k]), int(numbers[k]), key)

    # -- results ----------------------------------------------------------------------

    def index(self) -> np.ndarray:
        return np.concatenate(self.parts) if self.parts else np.zeros(0, _INDEX)


# --------------------------------------------------------------------------- sessions


def _mode(values: np.ndarray) -> int:
    """The most frequent value (the first one seen among equally frequent ones)."""
    if values.min() == values.max():
        return int(values[0])
    uniq, first, counts = np.unique(values, return_index=True, return_counts=True)
    best = np.flatnonzero(counts == counts.max())
    return int(uniq[best[np.argmin(first[best])]])


def _ranges(seqs: np.ndarray, expected: int) -> tuple[int, list[tuple[int, int]]]:
    """Missing values of 0..expected-1 given the sorted distinct ``seqs``: their number
    and the first :data:`KEEP_RANGES` inclusive ranges."""
    inside = seqs[seqs < expected]
    missing = expected - len(inside)
    if missing <= 0:
        return 0, []
    bounds = np.concatenate([[-1], inside, [expected]])
    gaps = np.flatnonzero(np.diff(bounds) > 1)
    return missing, [(int(bounds[g]) + 1, int(bounds[g + 1]) - 1) for g in gaps[:KEEP_RANGES]]


class _Planner:
    """From the index of intact pages to the sessions, their checks and problems."""

    def __init__(self, scanner: _Scanner) -> None:
        self.sc = scanner
        self.report = scanner.report
        self.log = scanner.report.problems
        self.marked = set(scanner.marked)

    def sessions(self, index: np.ndarray) -> list[SessionInfo]:
        if len(index) == 0:
            return []
        order = np.lexsort((index["slot"], index["session_id"]))
        index = index[order]
        cuts = np.flatnonzero(np.diff(index["session_id"])) + 1
        out = [self._session(rows) for rows in np.split(index, cuts)]
        out.sort(key=lambda s: s.first_page)
        self._erased_inside(out)
        return out

    def _session(self, rows: np.ndarray) -> SessionInfo:
        sc, log = self.sc, self.log
        sid = int(rows["session_id"][0])
        info = SessionInfo(sid, int(rows["slot"].min()), int(rows["slot"].max()))
        heads = rows[rows["kind"] == _HDR]
        ends = rows[rows["kind"] == _END]
        data = rows[rows["kind"] == _DATA]
        if len(heads):
            info.header_page = int(heads["slot"][0])
            info.header = sc.headers[info.header_page]
            if len(np.unique(heads["crc"])) > 1:
                self.report.warn(f"session 0x{sid:08X}: header pages differ (pages "
                                 + ", ".join(str(int(x)) for x in heads["slot"][:5])
                                 + f"); page {info.header_page} used")
        elif sid in sc.header_problems:
            page, text = sc.header_problems[sid]
            info.header_problem = f"page {page}: {text}"
        if len(ends):
            info.end_page = int(ends["slot"][0])
            info.end = sc.ends[info.end_page]
            if len(np.unique(ends["crc"])) > 1:
                self.report.warn(f"session 0x{sid:08X}: session-end pages differ; page "
                                 f"{info.end_page} used")
        if len(data):
            rs = info.header.record.size if info.header is not None else _mode(
                data["record_size"])
            info.record_size = rs
            other = data[data["record_size"] != rs]
            if len(other):
                whose = "session header's" if info.header is not None else "session's"
                other = other[np.argsort(other["slot"])]
                sizes = other["record_size"]
                log.add_pages("size", other["slot"], lambda i: (
                    f"record size {int(sizes[i])} differs from the {whose} {rs}"))
                data = data[data["record_size"] == rs]
        elif info.header is not None:
            info.record_size = info.header.record.size
        data = self._unique(info, data)
        self._check_order(data)
        info.data_pages = len(data)
        info.records = int(data["record_count"].sum(dtype=np.int64))
        nonempty = data[data["record_count"] > 0]
        if len(nonempty):
            info.first_sample = int(nonempty["first_sample"].min())
            info.last_sample = int(nonempty["last_sample"].max())
        seqs = data["page_seq"].astype(np.int64)
        flagged = seqs[(data["flags"] & PAGE_FLAG_LAST) != 0]
        info.last_flag = len(flagged) > 0
        if info.end is not None:
            expected, why = info.end.data_pages, f"its end page counts {info.end.data_pages}"
        elif info.last_flag:
            expected, why = int(flagged.min()) + 1, (f"page_seq {int(flagged.min())} has the "
                                                     "last-page flag")
        else:
            expected, why = (int(seqs.max()) + 1 if len(seqs) else 0), ""
        info.expected_pages = expected
        beyond = data[seqs >= expected]
        if len(beyond) and why:
            slots = np.sort(beyond["slot"])
            seq_of = dict(zip(beyond["slot"].tolist(), beyond["page_seq"].tolist(), strict=True))
            log.add_pages("beyond", slots, lambda i: (
                f"page_seq {seq_of[int(slots[i])]} is beyond the last page of session "
                f"0x{sid:08X} ({why})"))
        info.missing_page_seqs, info.missing_ranges = _ranges(seqs, expected)
        if info.end is None:
            tr = sc.transitions.get(sid)
            if tr is not None and tr[0] == info.last_page and tr[2] in ("crc", "ecc", "magic"):
                info.torn_page = tr[1]
                log.relabel(tr[1], tr[2], "torn", f"torn: fails its checks right after the "
                            f"last intact page of session 0x{sid:08X}, which has no end page "
                            "(program cut by power loss?)")
        elif info.missing_page_seqs == 0 and info.records != info.end.records_written:
            self.report.warn(f"session 0x{sid:08X}: its end page counts "
                             f"{info.end.records_written} records written, {info.records} "
                             "found")
        info._rows = data
        return info

    def _unique(self, info: SessionInfo, data: np.ndarray) -> np.ndarray:
        """Data pages ordered by page_seq, one per page_seq: identical copies of a page
        written twice are dropped; copies that differ are reported, and the one whose
        samples fit between its neighbours' is kept (else the first)."""
        data = data[np.lexsort((data["slot"], data["page_seq"]))]
        if len(data) < 2:
            return data
        same = np.flatnonzero(data["page_seq"][1:] == data["page_seq"][:-1]) + 1
        if len(same) == 0:
            return data
        drop = np.zeros(len(data), bool)
        starts = np.flatnonzero(np.diff(np.concatenate([[-1], data["page_seq"]])) != 0)
        ends = np.concatenate([starts[1:], [len(data)]])
        multi = np.flatnonzero(ends - starts > 1)
        fields = ("crc", "record_count", "first_sample", "flags")
        for g in multi.tolist():
            a, b = int(starts[g]), int(ends[g])
            group = data[a:b]
            distinct: list[int] = []
            for k in range(b - a):
                if any(all(group[f][k] == group[f][d] for f in fields) for d in distinct):
                    drop[a + k] = True
                    info.duplicate_pages += 1
                else:
                    distinct.append(k)
            if len(distinct) == 1:
                continue
            lo = int(data["last_sample"][a - 1]) if a > 0 else -1
            hi = int(data["first_sample"][b]) if b < len(data) else 2**32
            fits = [k for k in distinct if group["record_count"][k] == 0 or (
                lo < int(group["first_sample"][k]) and int(group["last_sample"][k]) < hi)]
            chosen = fits[0] if fits else distinct[0]
            for k in distinct:
                if k != chosen:
                    drop[a + k] = True
                    info.conflicting_pages += 1
                    self.log.add("conflict", int(group["slot"][k]), (
                        f"page_seq {int(group['page_seq'][k])} of session "
                        f"0x{info.session_id:08X} written twice with different content; "
                        f"the copy on page {int(group['slot'][chosen])} is kept"))
        self.report.duplicate_pages += info.duplicate_pages
        return data[~drop]

    def _check_order(self, data: np.ndarray) -> None:
        """Consecutive pages by page_seq must hold increasing samples."""
        full = data[data["record_count"] > 0]
        if len(full) < 2:
            return
        first = full["first_sample"][1:].astype(np.int64)
        prev_last = full["last_sample"][:-1].astype(np.int64)
        for k in np.flatnonzero(first <= prev_last).tolist():
            self.log.add("order", int(full["slot"][k + 1]), (
                f"samples {int(full['first_sample'][k + 1])}..{int(full['last_sample'][k + 1])}"
                f" of page_seq {int(full['page_seq'][k + 1])} do not follow those of page_seq "
                f"{int(full['page_seq'][k])} (..{int(full['last_sample'][k])})"))

    def _erased_inside(self, sessions: list[SessionInfo]) -> None:
        """Erased pages between the first and last page of a session are damage, unless
        their block was marked bad by the logger (a failed program leaves the rest of
        its block erased)."""
        for s in sessions:
            for a, b in self.sc.erased.inside(s.first_page, s.last_page):
                pages = np.arange(a, b)
                if self.marked:
                    pages = pages[~np.isin(pages // PAGES_PER_BLOCK, list(self.marked))]
                self.log.add_pages("erased", pages, lambda i, s=s: (
                    f"erased, inside session 0x{s.session_id:08X} (its pages "
                    f"{s.first_page}..{s.last_page})"))


def select_session(sessions: list[SessionInfo], session: int | None = None
                   ) -> tuple[SessionInfo | None, str]:
    """The session to decode, and why it was chosen.

    ``session`` given: the session with that id (FormatError if there is none). Else:
    the only session; else the last complete one (with an intact end page) among those
    with records; else, among those with records, the one with the most data pages,
    preferring those with an intact header (the last of equals); None in an image
    without any session.
    """
    if session is not None:
        for s in sessions:
            if s.session_id == session:
                return s, "as asked"
        known = ", ".join(f"0x{s.session_id:08X}" for s in sessions[:20]) or "none"
        raise FormatError(f"no session 0x{session:08X} in this image (sessions: {known})")
    if not sessions:
        return None, "no session found"
    if len(sessions) == 1:
        return sessions[0], "the only session"
    with_records = [s for s in sessions if s.records]
    complete = [s for s in with_records if s.complete]
    if complete:
        return complete[-1], f"the last complete session of {len(sessions)}"
    pool = with_records or sessions
    best = max(range(len(pool)), key=lambda i: (pool[i].header is not None,
                                                pool[i].data_pages, i))
    return pool[best], (f"no complete session among {len(sessions)}: the one with the "
                        "most data pages" + (", with a header" if pool[best].header else ""))


# --------------------------------------------------------------------------- pass 2


class ImageScan:
    """The result of pass 1 over an image: the report, the sessions and the index of
    intact pages (a few dozen bytes per page). :meth:`iter_records` reads records."""

    def __init__(self, path: Path, scanner: _Scanner, sessions: list[SessionInfo]) -> None:
        self.path = path
        self.report = scanner.report
        self.sessions = sessions
        self.layout = scanner.report.layout
        self.page_size = scanner.page_size
        self._fixed_main = scanner.fixed_main

    def select(self, session: int | None = None) -> SessionInfo | None:
        """Choose a session (:func:`select_session`) and set the report's per-session
        fields (``session_id``, ``selection``, ``data_pages``, ``records``,
        ``missing_page_seqs``)."""
        chosen, why = select_session(self.sessions, session)
        r = self.report
        r.selection = why
        r.session_id = chosen.session_id if chosen is not None else None
        r.data_pages = chosen.data_pages if chosen is not None else 0
        r.records = chosen.records if chosen is not None else 0
        r.missing_page_seqs = chosen.missing_page_seqs if chosen is not None else 0
        if chosen is not None and chosen.header is None:
            text = ("no intact session header" + (f" ({chosen.header_problem})"
                                                  if chosen.header_problem else "")
                    + ": calibration unknown, records decoded from the data pages' record "
                    "size")
            if text not in r.errors:
                r.warn(text)
        return chosen

    def iter_records(self, session: SessionInfo, chunk_pages: int = 4096
                     ) -> Iterator[np.ndarray]:
        """The records of ``session``'s data pages in page_seq order, at most
        ``chunk_pages`` pages at a time. Raises FormatError if the file was shortened
        since the scan."""
        rows = session._rows
        if rows is None or len(rows) == 0 or session.record_size is None:
            return
        rs = session.record_size
        layout = record_layout(odometers_for_record_size(rs))
        rpp = records_per_page(rs)
        h = DATA_PAGE_HEADER.size
        p = self.page_size
        step = max(int(chunk_pages), 1)
        for start in range(0, len(rows), step):
            batch = rows[start : start + step]
            body = np.empty((len(batch), rpp * rs), np.uint8)
            offsets = batch["offset"]
            if _file_size(self.path) < int(offsets.max()) + p:
                raise FormatError(f"{self.path}: shorter than when it was scanned")
            cuts = np.flatnonzero(np.diff(offsets) != p) + 1
            for a, b in zip(np.concatenate([[0], cuts]).tolist(),
                            np.concatenate([cuts, [len(batch)]]).tolist(), strict=True):
                if b - a >= 8:
                    mm = np.memmap(self.path, np.uint8, "r", offset=int(offsets[a]),
                                   shape=(b - a, p))
                    body[a:b] = mm[:, h : h + rpp * rs]
                    del mm
                else:
                    with open(self.path, "rb") as f:
                        for k in range(a, b):
                            f.seek(int(offsets[k]))
                            page = np.frombuffer(f.read(p), np.uint8)
                            body[k] = page[h : h + rpp * rs]
            fixed = np.flatnonzero(batch["fixed"])
            if len(fixed):
                cached = [k for k in fixed.tolist() if int(offsets[k]) in self._fixed_main]
                for k in cached:
                    body[k] = self._fixed_main[int(offsets[k])][h : h + rpp * rs]
                rest = np.setdiff1d(fixed, cached)
                if len(rest):
                    body[rest] = self._corrected(offsets[rest])[:, h : h + rpp * rs]
            counts = batch["record_count"].astype(np.int64)
            recs = body.view(layout.dtype).reshape(len(batch), rpp)
            if counts.min() == rpp:
                yield recs.reshape(-1)
            else:
                yield recs[np.arange(rpp)[None, :] < counts[:, None]]

    def _corrected(self, offsets: np.ndarray) -> np.ndarray:
        """The ECC-corrected main areas of the raw pages at ``offsets``."""
        with open(self.path, "rb") as f:
            pages = []
            for off in offsets.tolist():
                f.seek(off)
                pages.append(np.frombuffer(f.read(self.page_size), np.uint8))
        pages = np.stack(pages)
        main, _ = bch.decode_pages(
            np.ascontiguousarray(pages[:, :PAGE_DATA_SIZE]),
            np.ascontiguousarray(pages[:, PAGE_DATA_SIZE + ECC_OFFSET : PAGE_DATA_SIZE
                                       + ECC_OFFSET + ECC_SECTORS * ECC_BYTES]))
        return main


def scan_image(path: str | Path, *, layout: str | None = None, check_crc: bool = True,
               full_ecc: bool = False, chunk_pages: int = 4096) -> ImageScan:
    """Pass 1 over an image of any size: classify every page, find the sessions.

    ``layout``: ``raw``, ``data`` or None (detected, :func:`detect_layout`).
    ``check_crc`` False trusts every page with a known magic (no CRC, no ECC).
    ``full_ecc`` decodes the ECC of every raw page, also those whose main area matches
    its CRC (by default those are taken as read, so bit flips confined to their parity
    bytes are not counted). Memory: one chunk of ``chunk_pages`` pages, the index of
    intact pages and the bounded problem log. Raises FormatError only for a file that
    cannot be read or holds no complete page.
    """
    path = Path(path)
    chosen, reason = detect_layout(path, layout)
    scanner = _Scanner(path, chosen, reason, check_crc, full_ecc, chunk_pages)
    scanner.run()
    sessions = _Planner(scanner).sessions(scanner.index())
    scanner.report.sessions = sessions
    return ImageScan(path, scanner, sessions)


def iter_record_chunks(path: str | Path, chunk_pages: int = 4096, check_crc: bool = True,
                       report: DecodeReport | None = None, *, session: int | None = None,
                       layout: str | None = None, full_ecc: bool = False
                       ) -> Iterator[tuple[SessionHeader | None, np.ndarray]]:
    """Decode one session of an image of any size chunk by chunk, memory-mapped.

    Yields ``(header, records)`` per chunk of at most ``chunk_pages`` data pages, in
    page_seq order (``header`` None when the session header was lost). The session is
    ``session`` (an id) or the default of :func:`select_session`. ``report``, if given,
    is filled with what the reader found (it is complete before the first yield). Peak
    memory is a few chunks plus the index of intact pages, whatever the image size.
    Raises :class:`FormatError` when the file cannot be read, has no complete page, or
    has no session ``session``.
    """
    scan = scan_image(path, layout=layout, check_crc=check_crc, full_ecc=full_ecc,
                      chunk_pages=chunk_pages)
    chosen = scan.select(session)
    if report is not None:
        for f in dataclasses.fields(DecodeReport):
            setattr(report, f.name, getattr(scan.report, f.name))
    if chosen is None:
        return
    for records in scan.iter_records(chosen, chunk_pages):
        yield chosen.header, records


def read_image(path: str | Path, session: int | None = None, *, layout: str | None = None,
               check_crc: bool = True, full_ecc: bool = False) -> Image:
    """Decode one session of an image into memory (the rules of :func:`scan_image`;
    the session as :func:`select_session` chooses it, ``session`` an id to choose
    another). Records are returned sorted by ``sample_index``. Raises
    :class:`FormatError` when the file cannot be read, has no complete page, has no
    session ``session``, or has neither an intact session header nor an intact data
    page."""
    scan = scan_image(path, layout=layout, check_crc=check_crc, full_ecc=full_ecc)
    chosen = scan.select(session)
    report = scan.report
    if chosen is None or (chosen.header is None and chosen.data_pages == 0):
        raise FormatError(f"{path}: no intact session header and no intact data page "
                          f"({report.summary()})")
    n = odometers_for_record_size(chosen.record_size) if chosen.record_size else 1
    dtype = record_layout(n).dtype
    rows = chosen._rows
    total = int(rows["record_count"].astype(np.int64).sum()) if rows is not None else 0
    # filled in place: the chunks and their concatenation never coexist
    records = np.empty(total, dtype)
    filled = 0
    for chunk in scan.iter_records(chosen):
        records[filled : filled + len(chunk)] = chunk
        filled += len(chunk)
    records = records[:filled]
    idx = records["sample_index"]
    if len(idx) > 1 and np.any(idx[1:] < idx[:-1]):
        records = records[np.argsort(idx, kind="stable")]
    return Image(chosen.header, records, report, scan.sessions, chosen)
