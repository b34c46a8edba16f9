"""The flash-image contract: session header, data pages and records, declared once.

Every byte the gateware writes is declared here, in pure Python, and nowhere else.
The numpy dtypes, the image writer (:mod:`odoscope.host.image`), the reader
(:mod:`odoscope.host.reader`), the golden model (:mod:`odoscope.sim.golden`) and the
gateware's record and page packing (:mod:`odoscope.rtl`) are all derived from these
declarations, so the writer and the decoder cannot drift apart. ``docs/format.md`` is
generated from them (``make docs``).

An image is a sequence of NAND pages of :data:`PAGE_SIZE` bytes: a main area of
:data:`PAGE_DATA_SIZE` bytes followed by a spare area of :data:`PAGE_SPARE_SIZE`
bytes (bad-block marker and ECC parity, see :data:`SPARE_LAYOUT`). A raw NAND dump
and an image written by ``odoscope simulate`` have the same layout. All multi-byte
fields are little-endian. The last four bytes of every main area hold the CRC-32
(IEEE 802.3, as ``zlib.crc32``) of the bytes before them. A page whose main area is
all ``FFh`` is erased (never written). Unused record slots are ``FFh``.

Ref: Micron MT29F4G08ABADA datasheet, 2048+64 byte pages, 64 pages per block,
     factory bad-block mark at column 2048 of page 0 or 1.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CRC_SIZE",
    "DATA_MAGIC",
    "DATA_PAGE_HEADER",
    "ECC_BYTES",
    "ECC_M",
    "ECC_OFFSET",
    "ECC_PRIM_POLY",
    "ECC_SECTORS",
    "ECC_SECTOR_SIZE",
    "ECC_T",
    "ERASED",
    "FORMAT_VERSION",
    "HEADER_RANGES",
    "IMU_SAMPLE",
    "MAX_ODOMETERS",
    "MT29F4G08ABADA",
    "PAGES_PER_BLOCK",
    "PAGE_DATA_SIZE",
    "PAGE_FLAG_LAST",
    "PAGE_SIZE",
    "PAGE_SPARE_SIZE",
    "SESSION_END",
    "SESSION_END_MAGIC",
    "SESSION_HEADER",
    "SESSION_MAGIC",
    "SPARE_LAYOUT",
    "EndFlag",
    "Field",
    "FormatError",
    "Layout",
    "NandGeometry",
    "SessionEnd",
    "SessionHeader",
    "Status",
    "format_markdown",
    "odometers_for_record_size",
    "record_layout",
    "records_per_page",
]

FORMAT_VERSION = 1
PAGE_DATA_SIZE = 2048
PAGE_SPARE_SIZE = 64
PAGE_SIZE = PAGE_DATA_SIZE + PAGE_SPARE_SIZE
PAGES_PER_BLOCK = 64
CRC_SIZE = 4
MAX_ODOMETERS = 16

SESSION_MAGIC = int.from_bytes(b"ODOS", "little")
DATA_MAGIC = int.from_bytes(b"ODOD", "little")
ERASED = 0xFF

_KINDS = {
    # kind: (numpy dtype, bytes, signed)
    "u8": ("<u1", 1, False),
    "u16": ("<u2", 2, False),
    "u32": ("<u4", 4, False),
    "u64": ("<u8", 8, False),
    "i32": ("<i4", 4, True),
    "f32": ("<f4", 4, False),
}


class FormatError(Exception):
    """An image, or a part of one, that does not follow this format. The message names
    the page and the cause and is meant to be shown to the user as it is."""


@dataclass(frozen=True)
class Field:
    """One field of a layout: ``count`` consecutive little-endian values of ``kind``.

    ``kind`` is one of ``u8 u16 u32 u64 i32 f32``; ``f32`` is an IEEE-754 single whose
    raw bits are stored as they are (the gateware copies the IMU's bits unchanged).
    """

    name: str
    kind: str
    count: int = 1
    doc: str = ""
    #: Always an array in the numpy dtype, even when ``count`` is 1 (per-odometer fields).
    vector: bool = False

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"field {self.name!r}: unknown kind {self.kind!r}")
        if self.count < 1:
            raise ValueError(f"field {self.name!r}: count must be at least 1, not {self.count}")

    @property
    def item_size(self) -> int:
        return _KINDS[self.kind][1]

    @property
    def size(self) -> int:
        return self.item_size * self.count

    @property
    def signed(self) -> bool:
        return _KINDS[self.kind][2]

    @property
    def bits(self) -> int:
        """Width of one item in bits."""
        return 8 * self.item_size


@dataclass(frozen=True)
class Layout:
    """An ordered, packed (no implicit padding) sequence of fields."""

    name: str
    fields: tuple[Field, ...]

    @property
    def size(self) -> int:
        return sum(f.size for f in self.fields)

    def offsets(self) -> dict[str, int]:
        """Byte offset of each field from the start of the layout."""
        result, offset = {}, 0
        for f in self.fields:
            result[f.name] = offset
            offset += f.size
        return result

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def dtype(self) -> np.dtype:
        """The numpy structured dtype of this layout (packed, little-endian)."""
        spec = []
        for f in self.fields:
            base = _KINDS[f.kind][0]
            spec.append((f.name, base, (f.count,)) if f.count > 1 or f.vector else (f.name, base))
        dtype = np.dtype(spec)
        assert dtype.itemsize == self.size
        return dtype


class Status(enum.IntFlag):
    """Bits of a record's ``status`` field (meanings in :data:`STATUS_DOC`)."""

    REVERSE = 1 << 0
    QEP_ERROR = 1 << 1
    IMU_STALE = 1 << 2
    OVERFLOW = 1 << 3


STATUS_DOC = {
    Status.REVERSE: "the sample was triggered by reverse travel: an enabled odometer's short "
    "counter reached -Sd and none reached +Sd; `position` went down by one",
    Status.QEP_ERROR: "a quadrature decoder saw an illegal transition (both channels changed "
    "in one filtered clock) since the previous record",
    Status.IMU_STALE: "the IMU fields hold no valid data: no packet received yet, or the last "
    "one is older than the IMU timeout",
    Status.OVERFLOW: "samples before this record were dropped (record FIFO full); the gap in "
    "`sample_index` is their number; `position` and the long counters stay exact",
}


# Ref: paper sec. 2.3.1 (long counters CntL of all odometers and IMU data stored at
#      every distance-sampling event).
def record_layout(n_odometers: int) -> Layout:
    """The record written at every sampling event, for ``n_odometers`` odometers."""
    if not 1 <= n_odometers <= MAX_ODOMETERS:
        raise ValueError(f"n_odometers must be in 1..{MAX_ODOMETERS}, not {n_odometers}")
    return Layout(
        f"record[{n_odometers}]",
        (
            Field("sample_index", "u32", doc="sequence number of the sampling event, from 0 "
                  "at arm; counts dropped events too"),
            Field("status", "u16", doc="Status flags (REVERSE, QEP_ERROR, IMU_STALE, OVERFLOW)"),
            Field("trigger_mask", "u16", doc="bit i set: odometer i reached +-Sd in the "
                  "triggering clock"),
            Field("timestamp", "u64", doc="system clock cycles since arm (see clock_hz)"),
            Field("position", "i32", doc="net sampling events: +1 forward, -1 reverse; "
                  "position x Sd is the paper's CntS distance"),
            Field("long", "i32", n_odometers, vector=True, doc="long counter CntL of each "
                  "odometer (signed counts since arm), latched in the triggering clock"),
            Field("imu_roll", "f32", doc="latest MTi-30 roll, degrees (raw float32 bits)"),
            Field("imu_pitch", "f32", doc="latest MTi-30 pitch, degrees (raw float32 bits)"),
            Field("imu_yaw", "f32", doc="latest MTi-30 yaw, degrees (raw float32 bits)"),
            Field("imu_counter", "u16", doc="MTi PacketCounter of that IMU packet"),
            Field("imu_fresh", "u8", doc="1 if that IMU packet arrived after the previous "
                  "record, else 0"),
            Field("reserved", "u8", doc="0"),
        ),
    )


SESSION_HEADER = Layout(
    "session header",
    (
        Field("magic", "u32", doc="'ODOS' (0x534F444F)"),
        Field("format_version", "u16", doc=f"{FORMAT_VERSION}"),
        Field("header_size", "u16", doc="bytes of this header"),
        Field("session_id", "u32", doc="row (page) address of this header page, written by "
              "the logger; repeated in every page of the session"),
        Field("firmware_id", "u32", doc="gateware build identifier"),
        Field("clock_hz", "u32", doc="system clock frequency; unit of record timestamps"),
        Field("n_odometers", "u8", doc="odometers in every record (1..16)"),
        Field("reserved0", "u8", doc="0"),
        Field("enable_mask", "u16", doc="bit i set: odometer i takes part in the trigger"),
        Field("sampling_distance", "u32", doc="Sd in counts (any odometer reaching +-Sd "
              "triggers a sample)"),
        Field("odometer_radius_m", "f32", doc="radius of the circle of odometer contact "
              "points, metres"),
        Field("pipe_outer_diameter_m", "f32", doc="pipe OD for bending strain, metres "
              "(0: unknown)"),
        Field("counts_per_m", "f32", MAX_ODOMETERS, doc="calibration of each odometer, "
              "counts per metre (4x decoded)"),
        Field("angle_deg", "f32", MAX_ODOMETERS, doc="angular position of each odometer "
              "around the tool, degrees"),
        Field("record_size", "u16", doc="bytes per record"),
        Field("records_per_page", "u16", doc="records per data page"),
    ),
)

DATA_PAGE_HEADER = Layout(
    "data page header",
    (
        Field("magic", "u32", doc="'ODOD' (0x444F444F)"),
        Field("format_version", "u16", doc=f"{FORMAT_VERSION}"),
        Field("record_size", "u16", doc="bytes per record (gives the odometer count)"),
        Field("session_id", "u32", doc="as in the session header"),
        Field("page_seq", "u32", doc="data page sequence number, from 0"),
        Field("first_sample", "u32", doc="sample_index of the first record in the page"),
        Field("record_count", "u16", doc="records in this page"),
        Field("page_flags", "u16", doc="bit 0: last page of the session (written at stop)"),
    ),
)

# Ref: Linux lib/bch.c (binary BCH codes, encode_bch); MT29F4G08ABADA datasheet (4-bit
#      ECC per 528 bytes required: t = 8 per 512 bytes exceeds it).
#: ECC of the main area: BCH over GF(2^ECC_M) with primitive polynomial ECC_PRIM_POLY,
#: correcting ECC_T bits per ECC_SECTOR_SIZE-byte sector, ECC_BYTES parity bytes per
#: sector, in the Linux kernel's ``encode_bch`` convention (data bit 7 first).
ECC_SECTOR_SIZE = 512
ECC_SECTORS = PAGE_DATA_SIZE // ECC_SECTOR_SIZE
ECC_M = 13
ECC_T = 8
ECC_PRIM_POLY = 0x201B
ECC_BYTES = 13
#: Spare-area offset of sector 0's parity; sector k's is at ``ECC_OFFSET + ECC_BYTES * k``.
ECC_OFFSET = 2

#: The spare area of every page. The bad-block marker must stay FFh on good blocks.
SPARE_LAYOUT = Layout(
    "spare area",
    (
        Field("bad_block_marker", "u16", doc="FFFFh on a good block (factory marks are not "
              "FFh at column 2048 of page 0 or 1; the logger marks a block bad by writing "
              "00h at column 2048 of its page 0)"),
        Field("ecc", "u8", ECC_SECTORS * ECC_BYTES, doc=f"BCH parity, {ECC_BYTES} bytes per "
              f"{ECC_SECTOR_SIZE}-byte sector of the main area, sector 0 first "
              f"(GF(2^{ECC_M}), t = {ECC_T})"),
        Field("reserved", "u8", PAGE_SPARE_SIZE - 2 - ECC_SECTORS * ECC_BYTES, doc="FFh"),
    ),
)

PAGE_FLAG_LAST = 1 << 0

#: The session-end page, written after the session's last data page at stop: the
#: session's final counters. A session cut by power loss has none.
SESSION_END = Layout(
    "session end",
    (
        Field("magic", "u32", doc="'ODOE' (0x454F444F)"),
        Field("format_version", "u16", doc=f"{FORMAT_VERSION}"),
        Field("header_size", "u16", doc="bytes of this layout"),
        Field("session_id", "u32", doc="as in the session header"),
        Field("data_pages", "u32", doc="data pages written in the session (the next "
              "page_seq)"),
        Field("samples", "u32", doc="sampling events of the session (kept and dropped)"),
        Field("records_written", "u32", doc="records written to data pages"),
        Field("overflow_count", "u32", doc="samples dropped because the record buffer "
              "was full"),
        Field("lost_records", "u32", doc="records dropped because the flash was full"),
        Field("end_flags", "u16", doc="EndFlag bits (FLASH_FULL, ...)"),
        Field("n_odometers", "u8", doc="odometers of the session"),
        Field("reserved0", "u8", doc="0"),
        Field("qep_error_counts", "u16", MAX_ODOMETERS, doc="illegal transitions per "
              "odometer during the session (saturating)"),
        Field("program_failures", "u16", doc="page programs that failed in the session "
              "(each block marked bad, the page written again)"),
        Field("erase_failures", "u16", doc="block erases that failed in the session"),
        Field("bad_blocks", "u16", doc="blocks marked bad in the whole flash at stop"),
        Field("reserved1", "u16", doc="0"),
    ),
)
SESSION_END_MAGIC = int.from_bytes(b"ODOE", "little")


class EndFlag(enum.IntFlag):
    """Bits of the session-end page's ``end_flags``."""

    FLASH_FULL = 1 << 0  # logging stopped because no good block was left
    IMU_SEEN = 1 << 1  # at least one valid IMU packet arrived during the session


#: The latest IMU sample as the gateware holds and records it (raw float32 bits).
IMU_SAMPLE = Layout(
    "IMU sample",
    (
        Field("roll", "f32", doc="MTi-30 roll, degrees"),
        Field("pitch", "f32", doc="MTi-30 pitch, degrees"),
        Field("yaw", "f32", doc="MTi-30 yaw, degrees"),
        Field("counter", "u16", doc="MTi PacketCounter"),
    ),
)


@dataclass(frozen=True)
class NandGeometry:
    """Geometry of the NAND the logger writes (default: MT29F4G08ABADA, 4 Gbit SLC).

    The gateware reads the real values from the chip's ONFI parameter page; the format
    of a page (main area, spare layout, ECC sectors) is fixed at :data:`PAGE_DATA_SIZE`
    + :data:`PAGE_SPARE_SIZE`, so the page size of the chip must match.
    """

    page_size: int = PAGE_DATA_SIZE
    spare_size: int = PAGE_SPARE_SIZE
    pages_per_block: int = PAGES_PER_BLOCK
    blocks: int = 4096

    def __post_init__(self) -> None:
        for name in ("page_size", "spare_size", "pages_per_block", "blocks"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, not {value!r}")

    @property
    def raw_page_size(self) -> int:
        """Bytes of a page with its spare area."""
        return self.page_size + self.spare_size

    @property
    def pages(self) -> int:
        return self.pages_per_block * self.blocks

    @property
    def raw_size(self) -> int:
        """Bytes of a raw dump of the whole chip (every page with its spare)."""
        return self.pages * self.raw_page_size


MT29F4G08ABADA = NandGeometry()


def records_per_page(record_size: int) -> int:
    """How many records of ``record_size`` bytes fit in one data page."""
    return (PAGE_DATA_SIZE - DATA_PAGE_HEADER.size - CRC_SIZE) // record_size


def _fixed_record_size() -> int:
    return record_layout(1).size - 4


def odometers_for_record_size(record_size: int) -> int | None:
    """The odometer count whose record is ``record_size`` bytes, or None if there is none
    (the size is not ``36 + 4 N`` for N in 1..16)."""
    extra = record_size - _fixed_record_size()
    if extra <= 0 or extra % 4:
        return None
    n = extra // 4
    return n if 1 <= n <= MAX_ODOMETERS else None


_n_odometers_from_record_size = odometers_for_record_size

U32_MAX = 2**32 - 1


def _finite(name: str, value: float, low: float | None = None, *, above: bool = False,
            high: float | None = None) -> float:
    """``value`` as a float, or ValueError naming ``name`` when it is not finite or out of
    range (``above``: strictly greater than ``low``)."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, not {v!r}")
    if low is not None and (v <= low if above else v < low):
        rel = ">" if above else ">="
        raise ValueError(f"{name} must be {rel} {low:g}, not {v:g}")
    if high is not None and v > high:
        raise ValueError(f"{name} must be <= {high:g}, not {v:g}")
    return v


def _integer(name: str, value: int, low: int, high: int, unit: str = "") -> int:
    v = int(value)
    if not low <= v <= high:
        raise ValueError(f"{name} must be in {low}..{high}{unit}, not {v}")
    return v


#: Ranges the header values must be in; a header page outside them is rejected with a
#: message naming the field (docs/format.md).
HEADER_RANGES = {
    "n_odometers": "1..16",
    "sampling_distance": "1..2^31-1 counts",
    "clock_hz": "1..2^32-1 Hz",
    "enable_mask": "bits of existing odometers only (0..2^N-1)",
    "counts_per_m": "finite, > 0",
    "angle_deg": "finite",
    "odometer_radius_m": "finite, > 0",
    "pipe_outer_diameter_m": "finite, >= 0",
    "record_size / records_per_page": "those of N odometers",
}


@dataclass(frozen=True)
class SessionHeader:
    """What the device was configured with when the session was armed.

    ``counts_per_m`` and ``angle_deg`` hold one value per odometer.
    """

    n_odometers: int
    sampling_distance: int
    counts_per_m: tuple[float, ...]
    angle_deg: tuple[float, ...]
    odometer_radius_m: float
    clock_hz: int = 50_000_000
    enable_mask: int | None = None
    pipe_outer_diameter_m: float = 0.0
    session_id: int = 0
    firmware_id: int = 0
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        n = self.n_odometers
        if not 1 <= n <= MAX_ODOMETERS:
            raise ValueError(f"n_odometers must be in 1..{MAX_ODOMETERS}, not {n}")
        if len(self.counts_per_m) != n or len(self.angle_deg) != n:
            raise ValueError("counts_per_m and angle_deg need one value per odometer")
        if not 1 <= self.sampling_distance < 2**31:
            raise ValueError(f"sampling_distance must be a positive count, not "
                             f"{self.sampling_distance}")
        set_ = object.__setattr__
        set_(self, "counts_per_m", tuple(_finite(f"counts_per_m[{i}]", c, 0.0, above=True)
                                         for i, c in enumerate(self.counts_per_m)))
        set_(self, "angle_deg", tuple(_finite(f"angle_deg[{i}]", a)
                                      for i, a in enumerate(self.angle_deg)))
        set_(self, "odometer_radius_m",
             _finite("odometer_radius_m", self.odometer_radius_m, 0.0, above=True))
        set_(self, "pipe_outer_diameter_m",
             _finite("pipe_outer_diameter_m", self.pipe_outer_diameter_m, 0.0))
        set_(self, "clock_hz", _integer("clock_hz", self.clock_hz, 1, U32_MAX, " Hz"))
        if self.enable_mask is None:
            set_(self, "enable_mask", (1 << n) - 1)
        elif not 0 <= self.enable_mask < 1 << n:
            raise ValueError(f"enable_mask 0x{self.enable_mask:X} has bits beyond the {n} "
                             f"odometers (0..0x{(1 << n) - 1:X})")
        set_(self, "session_id", _integer("session_id", self.session_id, 0, U32_MAX))
        set_(self, "firmware_id", _integer("firmware_id", self.firmware_id, 0, U32_MAX))
        set_(self, "format_version", _integer("format_version", self.format_version, 0, 0xFFFF))

    @property
    def record(self) -> Layout:
        return record_layout(self.n_odometers)

    @property
    def sampling_distance_m(self) -> float:
        """Sd in metres, using the mean calibration of the enabled odometers."""
        cpm = [c for i, c in enumerate(self.counts_per_m) if self.enable_mask >> i & 1]
        return self.sampling_distance / float(np.mean(cpm or self.counts_per_m))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def pack(self) -> np.ndarray:
        """The header's bytes (``SESSION_HEADER.size``) as one structured element."""
        out = np.zeros((), SESSION_HEADER.dtype)
        pad = MAX_ODOMETERS - self.n_odometers
        rs = self.record.size
        values = {
            "magic": SESSION_MAGIC, "format_version": self.format_version,
            "header_size": SESSION_HEADER.size, "session_id": self.session_id,
            "firmware_id": self.firmware_id, "clock_hz": self.clock_hz,
            "n_odometers": self.n_odometers, "enable_mask": self.enable_mask,
            "sampling_distance": self.sampling_distance,
            "odometer_radius_m": self.odometer_radius_m,
            "pipe_outer_diameter_m": self.pipe_outer_diameter_m,
            "counts_per_m": list(self.counts_per_m) + [0.0] * pad,
            "angle_deg": list(self.angle_deg) + [0.0] * pad,
            "record_size": rs, "records_per_page": records_per_page(rs),
        }
        for name, value in values.items():
            out[name] = value
        return out

    @classmethod
    def unpack(cls, raw: np.ndarray) -> SessionHeader:
        """The header of a ``SESSION_HEADER`` element as read from a page. Raises
        :class:`FormatError` naming the field when a value is out of its range
        (:data:`HEADER_RANGES`) or the sizes disagree with the odometer count."""
        n = int(raw["n_odometers"])
        if not 1 <= n <= MAX_ODOMETERS:
            raise FormatError(f"session header: n_odometers {n} is outside 1..{MAX_ODOMETERS}")
        if int(raw["sampling_distance"]) < 1:
            raise FormatError("session header: sampling distance is 0")
        if int(raw["header_size"]) != SESSION_HEADER.size:
            raise FormatError(f"session header: header_size {int(raw['header_size'])} is not "
                              f"{SESSION_HEADER.size}")
        rs = record_layout(n).size
        if int(raw["record_size"]) != rs:
            raise FormatError(f"session header: record_size {int(raw['record_size'])} does not "
                              f"match n_odometers {n} ({rs})")
        if int(raw["records_per_page"]) != records_per_page(rs):
            raise FormatError(f"session header: records_per_page {int(raw['records_per_page'])}"
                              f" does not match record_size {rs} ({records_per_page(rs)})")
        try:
            return cls(
                n_odometers=n,
                sampling_distance=int(raw["sampling_distance"]),
                counts_per_m=tuple(float(x) for x in raw["counts_per_m"][:n]),
                angle_deg=tuple(float(x) for x in raw["angle_deg"][:n]),
                odometer_radius_m=float(raw["odometer_radius_m"]),
                clock_hz=int(raw["clock_hz"]),
                enable_mask=int(raw["enable_mask"]),
                pipe_outer_diameter_m=float(raw["pipe_outer_diameter_m"]),
                session_id=int(raw["session_id"]),
                firmware_id=int(raw["firmware_id"]),
                format_version=int(raw["format_version"]),
            )
        except ValueError as e:
            raise FormatError(f"session header: {e}") from None


@dataclass(frozen=True)
class SessionEnd:
    """The session's final counters, as the session-end page holds them
    (:data:`SESSION_END`, written at stop after the last data page).

    ``qep_error_counts`` holds one value per odometer (saturating at 65535).
    """

    session_id: int
    n_odometers: int
    data_pages: int
    samples: int
    records_written: int
    overflow_count: int = 0
    lost_records: int = 0
    end_flags: int = 0
    qep_error_counts: tuple[int, ...] = ()
    program_failures: int = 0
    erase_failures: int = 0
    bad_blocks: int = 0
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        n = self.n_odometers
        if not 1 <= n <= MAX_ODOMETERS:
            raise ValueError(f"n_odometers must be in 1..{MAX_ODOMETERS}, not {n}")
        qep = tuple(self.qep_error_counts) or (0,) * n
        if len(qep) != n:
            raise ValueError(f"qep_error_counts needs one value per odometer ({n}), "
                             f"not {len(qep)}")
        object.__setattr__(self, "qep_error_counts", tuple(
            _integer(f"qep_error_counts[{i}]", q, 0, 0xFFFF) for i, q in enumerate(qep)))
        for name in ("session_id", "data_pages", "samples", "records_written",
                     "overflow_count", "lost_records"):
            object.__setattr__(self, name, _integer(name, getattr(self, name), 0, U32_MAX))
        for name in ("end_flags", "program_failures", "erase_failures", "bad_blocks",
                     "format_version"):
            object.__setattr__(self, name, _integer(name, getattr(self, name), 0, 0xFFFF))

    @property
    def flags(self) -> EndFlag:
        return EndFlag(self.end_flags & sum(EndFlag))

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["qep_error_counts"] = list(self.qep_error_counts)
        out["flags"] = [f.name for f in EndFlag if self.end_flags & f]
        return out

    def pack(self) -> np.ndarray:
        """The page's bytes (``SESSION_END.size``) as one structured element."""
        out = np.zeros((), SESSION_END.dtype)
        values = {
            "magic": SESSION_END_MAGIC, "format_version": self.format_version,
            "header_size": SESSION_END.size, "session_id": self.session_id,
            "data_pages": self.data_pages, "samples": self.samples,
            "records_written": self.records_written, "overflow_count": self.overflow_count,
            "lost_records": self.lost_records, "end_flags": self.end_flags,
            "n_odometers": self.n_odometers,
            "qep_error_counts": list(self.qep_error_counts)
            + [0] * (MAX_ODOMETERS - self.n_odometers),
            "program_failures": self.program_failures, "erase_failures": self.erase_failures,
            "bad_blocks": self.bad_blocks,
        }
        for name, value in values.items():
            out[name] = value
        return out

    @classmethod
    def unpack(cls, raw: np.ndarray) -> SessionEnd:
        """The counters of a ``SESSION_END`` element as read from a page. Raises
        :class:`FormatError` naming the field when a value is out of range."""
        n = int(raw["n_odometers"])
        if not 1 <= n <= MAX_ODOMETERS:
            raise FormatError(f"session end: n_odometers {n} is outside 1..{MAX_ODOMETERS}")
        if int(raw["header_size"]) != SESSION_END.size:
            raise FormatError(f"session end: header_size {int(raw['header_size'])} is not "
                              f"{SESSION_END.size}")
        try:
            return cls(
                session_id=int(raw["session_id"]), n_odometers=n,
                data_pages=int(raw["data_pages"]), samples=int(raw["samples"]),
                records_written=int(raw["records_written"]),
                overflow_count=int(raw["overflow_count"]),
                lost_records=int(raw["lost_records"]), end_flags=int(raw["end_flags"]),
                qep_error_counts=tuple(int(q) for q in raw["qep_error_counts"][:n]),
                program_failures=int(raw["program_failures"]),
                erase_failures=int(raw["erase_failures"]), bad_blocks=int(raw["bad_blocks"]),
                format_version=int(raw["format_version"]),
            )
        except ValueError as e:
            raise FormatError(f"session end: {e}") from None


# --------------------------------------------------------------------------- docs


def format_markdown() -> str:
    """docs/format.md, generated from the declarations above."""
    def table(layout: Layout) -> str:
        rows = ["| offset | field | type | count | meaning |", "| --- | --- | --- | --- | --- |"]
        for f in layout.fields:
            off = layout.offsets()[f.name]
            count = str(f.count) if f.name != "long" else "N"
            rows.append(f"| {off} | `{f.name}` | {f.kind} | {count} | {f.doc} |")
        return "\n".join(rows)

    r3 = record_layout(3)
    sector_bytes = ECC_SECTOR_SIZE
    lines = [
        "# Flash-image format",
        "",
        "Generated from `host/format.py` by `make docs`; do not edit by hand. "
        f"Format version {FORMAT_VERSION}.",
        "",
        "## Pages",
        "",
        f"A NAND page is a main area of {PAGE_DATA_SIZE} bytes and a spare area of "
        f"{PAGE_SPARE_SIZE} bytes (Micron MT29F4G08ABADA class, {PAGES_PER_BLOCK} pages "
        "per block). An image is a sequence of pages in row (page address) order, in one of "
        "two layouts:",
        "",
        f"- `raw`: pages of {PAGE_SIZE} bytes, main area then spare area: a raw NAND dump, "
        "as the gateware writes the flash and the NAND model dumps it. `odoscope simulate` "
        "writes this layout, byte for byte what the gateware would program.",
        f"- `data`: main areas only, {PAGE_DATA_SIZE}-byte pages (a reader that drops the "
        "spare area): no bad-block marker, no ECC, the CRC only.",
        "",
        "All fields are little-endian.",
        "",
        "- The last 4 bytes of every main area are the CRC-32 (IEEE 802.3, `zlib.crc32`) "
        f"of its first {PAGE_DATA_SIZE - CRC_SIZE} bytes.",
        "- A page of all FFh is erased (never written since its block was erased).",
        "- Pages with magic `ODOS` are session headers, `ODOD` data pages, `ODOE` "
        "session-end pages. Every page of a session carries its session id.",
        "- Records never span pages; unused record slots and unused bytes are FFh.",
        "",
        "## Sessions",
        "",
        "Arm writes a session header page, then data pages numbered by `page_seq` from 0; "
        "stop writes the last data page (`page_flags` bit 0) and a session-end page with "
        "the session's counters. A session cut by power loss has neither the flag nor the "
        "end page, and its last page may be torn (partly programmed). The session id is the "
        "row address of the session's header page; a new session is appended after the "
        "last written page, so a flash holds several sessions (docs/nand.md).",
        "",
        "## Session header page",
        "",
        table(SESSION_HEADER),
        "",
        f"Size {SESSION_HEADER.size} bytes; the rest of the main area up to the CRC is FFh.",
        "",
        "The reader rejects a header page whose values are outside these ranges, naming "
        "the field:",
        "",
        "| field | range |",
        "| --- | --- |",
        *[f"| `{k}` | {v} |" for k, v in HEADER_RANGES.items()],
        "",
        "## Data page",
        "",
        table(DATA_PAGE_HEADER),
        "",
        f"The header ({DATA_PAGE_HEADER.size} bytes) is followed by `record_count` records "
        "and FFh up to the CRC.",
        "",
        "## Record",
        "",
        table(r3),
        "",
        "The size is " + str(_fixed_record_size()) + " + 4 N bytes for N odometers: ",
        ", ".join(f"N={n}: {record_layout(n).size} B, {records_per_page(record_layout(n).size)}"
                  " per page" for n in (1, 3, 4, 8, 16)) + ".",
        "",
        "Status bits:",
        "",
        "| bit | name | meaning |",
        "| --- | --- | --- |",
    ]
    for flag in Status:
        lines.append(f"| {flag.value.bit_length() - 1} | `{flag.name}` | {STATUS_DOC[flag]} |")
    lines += [
        "",
        "## Session-end page",
        "",
        table(SESSION_END),
        "",
        f"Size {SESSION_END.size} bytes; the rest of the main area up to the CRC is FFh. "
        "`end_flags`: " + ", ".join(f"bit {f.value.bit_length() - 1} `{f.name}`"
                                    for f in EndFlag) + ".",
        "",
        "## Spare area and ECC",
        "",
        table(SPARE_LAYOUT),
        "",
        f"The main area is {ECC_SECTORS} sectors of {sector_bytes} bytes; sector k is main "
        f"bytes {sector_bytes} k to {sector_bytes} k + {sector_bytes - 1} and its "
        f"{ECC_BYTES} parity bytes are spare bytes {ECC_OFFSET} + {ECC_BYTES} k onwards. "
        f"The code is a binary BCH code over GF(2^{ECC_M}) with primitive polynomial "
        f"0x{ECC_PRIM_POLY:X}, correcting {ECC_T} bits per sector, in the Linux kernel's "
        "`encode_bch` convention (data bits 7 first; the parity of an all-zero sector is "
        "zero), see `host/bch.py`. The CRC is inside the main area, so the ECC covers it. "
        "The spare area itself is not protected: the bad-block marker is read as is.",
        "",
        "## Reading rules",
        "",
        "1. Layout: `--layout raw|data`, else the file size when it is a multiple of one "
        "page size only, else the first pages (the layout under which more of them are "
        "intact), else the first intact main area found anywhere (`raw` if its BCH parity "
        "follows it), else `raw`. `odoscope info` says which and why.",
        f"2. Erased: a page whose every sector (with its parity bytes in the raw layout) "
        f"is FFh but for at most {ECC_T} bits is erased; it is not ECC-corrected.",
        "3. Intact: a page with a known magic whose main area matches its CRC is taken as "
        "read. Otherwise, in the raw layout, each sector is corrected by the BCH code first "
        "and the CRC is checked on the corrected main area (a page whose magic is more than "
        f"{ECC_T} bits from every known magic cannot become intact and is not decoded). A "
        "page that still fails is reported with its page number and cause: unknown magic, "
        "uncorrectable ECC errors (how many sectors), or CRC mismatch. The corrected bits "
        "and uncorrectable sectors are counted (`full_ecc` also decodes the pages that "
        "already match their CRC, to count flips in their parity bytes).",
        "4. Checks: an intact page of an unsupported format version, a session header or "
        "end page with a value out of range (the field is named), a data page with an "
        "invalid record size or count, or whose records disagree with its header (the "
        "first `sample_index` is not `first_sample`, or the sample indexes do not increase) "
        "is reported and not used.",
        "5. Re-synchronisation: near every bad page the reader looks for a page magic off "
        "the page grid; if an intact page starts there (bytes were inserted or deleted), "
        "reading goes on from it, and the shift is reported.",
        f"6. Bad blocks (raw layout): a block whose page 0 or 1 has a byte other than FFh "
        f"at column {PAGE_DATA_SIZE} and holds no intact page is a bad block: counted, its "
        "pages not reported one by one. The intact pages of a block that the logger marked "
        "bad after a failed program are kept.",
        "7. Sessions: intact pages are grouped by session id. A session's data pages are "
        "ordered by `page_seq`; a page written twice is kept once when the copies are "
        "identical; copies that differ are reported and the one whose samples fit between "
        "its neighbours' is kept. Without an intact header the calibration is unknown and "
        "the records are decoded with the record size most of its data pages give.",
        "8. Each session's data pages are expected from 0 to the end page's `data_pages` "
        "- 1, else to the page_seq flagged last, else to the highest page_seq found; "
        "missing ones are reported with their page_seq (pages beyond the end are "
        "reported too). A session without an end page is reported as `no end page (power "
        "loss?)`; a bad page right after its last intact page is reported as torn. Erased "
        "pages between the first and last page of a session are reported, except in a "
        "block marked bad by the logger. Consecutive pages whose samples do not increase "
        "are reported.",
        "9. Choice: `odoscope info` lists every session; `analyze --session ID` and "
        "`read_image(path, session=ID)` decode one. By default: the only session; else "
        "the last complete one (with an intact end page) among those with records; else "
        "the one with the most data pages, preferring those with an intact header.",
        "10. Gaps in `sample_index` inside intact pages are dropped samples (the OVERFLOW "
        "flag marks the record after them).",
        "11. Problems are counted per cause with their runs of consecutive pages (`12345 "
        "erased pages inside a session in 17 runs`); the first 1000 are kept in full. The "
        "reader maps one chunk of pages at a time: its memory is one chunk, the problem "
        "counts and an index of a few dozen bytes per intact page, whatever the size of "
        "the image and the number of bad pages.",
        "",
    ]
    return "\n".join(lines)
