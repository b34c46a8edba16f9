"""ONFI 1.0 facts, declared once: timing modes, opcodes, status bits, parameter page.

The gateware (:mod:`odoscope.rtl`), the NAND model (:mod:`odoscope.sim.nand`) and the
host all take their ONFI constants from here. Pure Python (numpy through
:mod:`odoscope.host.format`, no amaranth), so the host package imports without it.

- :class:`OnfiTiming` and :data:`TIMING_MODES`: the asynchronous (SDR) interface timings
  of ONFI timing modes 0..5 in ns, and :func:`cycles` to turn one into clock cycles.
- :class:`ArrayTiming`: the busy times of the target chip (tPROG, tBERS, tR, ...).
- :data:`PARAMETER_PAGE`: the byte map of the 256-byte ONFI parameter page as a
  :class:`~odoscope.host.format.Layout`; :func:`build_parameter_page`,
  :func:`parse_parameter_page`, :func:`parse_parameter_pages` and :func:`crc16_onfi`.
- Opcodes (``CMD_*``), the feature address :data:`FEATURE_TIMING_MODE`, the status
  register bits (``STATUS_*``) and the READ ID answers :data:`READ_ID_00` and
  :data:`READ_ID_20` of the MT29F4G08ABADA.

Ref: ONFI 1.0 (Open NAND Flash Interface Specification, revision 1.0, 2006): command
     set, status register, timing parameters, parameter page and its CRC-16.
Ref: Micron MT29F4G08ABADA datasheet (4Gb x8 SLC, ONFI 1.0): READ ID bytes, parameter
     page values, array timings (tPROG 200 us typ., tBERS 700 us typ., tR 25 us max).
Ref: Linux drivers/mtd/nand/raw/nand_timings.c, ``onfi_sdr_timings`` (the mode table,
     there in ps) and nand_onfi.c ``onfi_crc16``.
"""

# The timing parameters keep the spec's names (tADL, tWP, ...).
# ruff: noqa: N815

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .format import MT29F4G08ABADA, Field, Layout, NandGeometry

__all__ = [
    "CMD_ERASE_1",
    "CMD_ERASE_2",
    "CMD_GET_FEATURES",
    "CMD_PROGRAM_1",
    "CMD_PROGRAM_2",
    "CMD_READ_1",
    "CMD_READ_2",
    "CMD_READ_ID",
    "CMD_READ_PARAMETER_PAGE",
    "CMD_READ_STATUS",
    "CMD_RESET",
    "CMD_SET_FEATURES",
    "FEATURE_TIMING_MODE",
    "MT29F4G08ABADA_ARRAY",
    "PARAMETER_PAGE",
    "PARAMETER_PAGE_COPIES",
    "PARAMETER_PAGE_SIZE",
    "READ_ID_00",
    "READ_ID_20",
    "READ_ID_ADDR_JEDEC",
    "READ_ID_ADDR_ONFI",
    "STATUS_ARDY",
    "STATUS_FAIL",
    "STATUS_FAILC",
    "STATUS_RDY",
    "STATUS_WP_N",
    "TIMING_MODES",
    "ArrayTiming",
    "OnfiError",
    "OnfiTiming",
    "ParameterPage",
    "address_cycles",
    "build_parameter_page",
    "crc16_onfi",
    "cycles",
    "fastest_timing_mode",
    "parse_parameter_page",
    "parse_parameter_pages",
]


class OnfiError(Exception):
    """ONFI data that does not follow the specification (a parameter page with a bad
    signature or CRC...). The message names the problem and the values involved."""


# --------------------------------------------------------------------------- commands

# Ref: ONFI 1.0, command set table (mandatory and optional commands).
CMD_RESET = 0xFF
CMD_READ_ID = 0x90
CMD_READ_PARAMETER_PAGE = 0xEC
CMD_READ_STATUS = 0x70
CMD_ERASE_1 = 0x60
CMD_ERASE_2 = 0xD0
CMD_PROGRAM_1 = 0x80
CMD_PROGRAM_2 = 0x10
CMD_READ_1 = 0x00
CMD_READ_2 = 0x30
CMD_SET_FEATURES = 0xEF
CMD_GET_FEATURES = 0xEE

#: SET/GET FEATURES address of the timing mode (P1 bits 3:0 the mode, P2..P4 0).
# Ref: ONFI 1.0, feature address 01h (Timing mode).
FEATURE_TIMING_MODE = 0x01

#: READ ID address cycle: 00h gives the manufacturer/device bytes, 20h "ONFI".
READ_ID_ADDR_JEDEC = 0x00
READ_ID_ADDR_ONFI = 0x20

#: READ ID 00h of the MT29F4G08ABADA: Micron (2Ch), 4Gb x8 3.3 V (DCh), 1 die, SLC
#: (90h), 2 KiB page, 64 B spare, 128 KiB block, x8 (95h), 2 planes of 2 Gb (56h).
# Ref: Micron MT29F4G08ABADA datasheet, READ ID parameters for address 00h.
READ_ID_00 = bytes([0x2C, 0xDC, 0x90, 0x95, 0x56])
#: READ ID 20h of any ONFI device.
# Ref: ONFI 1.0, READ ID with address 20h returns the ONFI signature.
READ_ID_20 = b"ONFI"

# Ref: ONFI 1.0, status register definition.
#: Status bit 0: the last PROGRAM or ERASE failed.
STATUS_FAIL = 1 << 0
#: Status bit 1: the operation before the last failed (cache operations).
STATUS_FAILC = 1 << 1
#: Status bit 5: the array is ready (no operation in progress, cache ones included).
STATUS_ARDY = 1 << 5
#: Status bit 6: the LUN is ready for another command (R/B# high).
STATUS_RDY = 1 << 6
#: Status bit 7: 1 when not write protected (WP# high).
STATUS_WP_N = 1 << 7


# --------------------------------------------------------------------------- timings


@dataclass(frozen=True)
class OnfiTiming:
    """The asynchronous (SDR) interface timings of one ONFI timing mode, in ns.

    ``tREA``, ``tCEA``, ``tWB``, ``tCHZ`` and ``tRHZ`` are maxima (the chip responds
    within them: a controller must wait at least that long before it relies on the
    response); ``tRST`` (busy time of RESET) and ``tFEAT`` (busy time of SET FEATURES)
    are maxima too. Every other parameter is a minimum the controller must respect.

    - tADL: ALE to data start (last address WE# rising to first data WE# rising)
    - tALH / tALS: ALE hold / setup to WE# rising
    - tAR: ALE low to RE# low
    - tCEA: CE# low to output valid (max)
    - tCH / tCS: CE# hold after / setup before the WE# rising edge
    - tCHZ: CE# high to output high-Z (max)
    - tCLH / tCLS: CLE hold / setup to WE# rising
    - tCLR: CLE low to RE# low
    - tDH / tDS: data hold after / setup before WE# rising
    - tIR: output high-Z to RE# low
    - tRC: RE# cycle time; tRP / tREH: RE# low / high time
    - tREA: RE# low to output valid (max)
    - tRHW: RE# high to WE# low; tRHZ: RE# high to output high-Z (max)
    - tRR: ready (R/B# rising) to RE# low
    - tWB: WE# rising to R/B# low (max)
    - tWC: WE# cycle time; tWP / tWH: WE# low / high time
    - tWHR: WE# rising to RE# low (command to status or data read)
    - tWW: WP# transition to WE# low
    - tRST: RESET busy time (max); tFEAT: SET/GET FEATURES busy time (max)
    - tRHOH / tRLOH / tCOH: output hold after RE# high / after RE# low (EDO) / after
      CE# high: minima the chip guarantees (data stays valid at least that long)
    - tCEH: CE# high hold time (min)
    """

    mode: int
    tADL: float
    tALH: float
    tALS: float
    tAR: float
    tCEA: float
    tCH: float
    tCHZ: float
    tCLH: float
    tCLR: float
    tCLS: float
    tCS: float
    tDH: float
    tDS: float
    tIR: float
    tRC: float
    tREA: float
    tREH: float
    tRHW: float
    tRHZ: float
    tRP: float
    tRR: float
    tWB: float
    tWC: float
    tWH: float
    tWHR: float
    tWP: float
    tWW: float
    tRST: float
    tFEAT: float
    tRHOH: float = 0
    tRLOH: float = 0
    tCOH: float = 0
    tCEH: float = 20

    #: The parameters that are maxima; all others are minima.
    MAXIMA = frozenset({"tREA", "tCEA", "tWB", "tCHZ", "tRHZ", "tRST", "tFEAT"})

    def cycles(self, name: str, clock_hz: int) -> int:
        """Parameter ``name`` in clock cycles of ``clock_hz`` (see :func:`cycles`)."""
        return cycles(getattr(self, name), clock_hz)

    def as_dict(self) -> dict[str, float]:
        """Every timing parameter by name (without ``mode``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "mode"}


def _mode(mode: int, tADL, tALH, tALS, tAR, tCEA, tCH, tCHZ, tCLH, tCLR, tCLS, tCS, tDH,
          tDS, tIR, tRC, tREA, tREH, tRHW, tRHZ, tRP, tRR, tWB, tWC, tWH, tWHR, tWP, tWW,
          tRST, tFEAT, tRHOH, tRLOH, tCOH, tCEH) -> OnfiTiming:
    return OnfiTiming(mode, tADL, tALH, tALS, tAR, tCEA, tCH, tCHZ, tCLH, tCLR, tCLS, tCS,
                      tDH, tDS, tIR, tRC, tREA, tREH, tRHW, tRHZ, tRP, tRR, tWB, tWC, tWH,
                      tWHR, tWP, tWW, tRST, tFEAT, tRHOH, tRLOH, tCOH, tCEH)


# Ref: ONFI 1.0, asynchronous timing parameters per timing mode; the values are those
#      of Linux drivers/mtd/nand/raw/nand_timings.c onfi_sdr_timings (ps there, ns
#      here), tRST of mode 0 included (250 ms there).
#: ONFI timing modes 0..5; ``TIMING_MODES[m].mode == m``. Mode 0 after power-on and RESET.
TIMING_MODES: tuple[OnfiTiming, ...] = (
    #     tADL tALH tALS tAR tCEA tCH tCHZ tCLH tCLR tCLS tCS tDH tDS tIR tRC tREA tREH
    #     tRHW tRHZ tRP tRR tWB tWC tWH tWHR tWP tWW tRST tFEAT tRHOH tRLOH tCOH tCEH
    _mode(0, 400, 20, 50, 25, 100, 20, 100, 20, 20, 50, 70, 20, 40, 10, 100, 40, 30,
          200, 200, 50, 40, 200, 100, 30, 120, 50, 100, 250_000_000, 1000, 0, 0, 0, 20),
    _mode(1, 400, 10, 25, 10, 45, 10, 50, 10, 10, 25, 35, 10, 20, 0, 50, 30, 15,
          100, 100, 25, 20, 100, 45, 15, 80, 25, 100, 500_000, 1000, 15, 0, 15, 20),
    _mode(2, 400, 10, 15, 10, 30, 10, 50, 10, 10, 15, 25, 5, 15, 0, 35, 25, 15,
          100, 100, 17, 20, 100, 35, 15, 80, 17, 100, 500_000, 1000, 15, 0, 15, 20),
    _mode(3, 400, 5, 10, 10, 25, 5, 50, 5, 10, 10, 25, 5, 10, 0, 30, 20, 10,
          100, 100, 15, 20, 100, 30, 10, 80, 15, 100, 500_000, 1000, 15, 0, 15, 20),
    _mode(4, 400, 5, 10, 10, 25, 5, 30, 5, 10, 10, 20, 5, 10, 0, 25, 20, 10,
          100, 100, 12, 20, 100, 25, 10, 80, 12, 100, 500_000, 1000, 15, 5, 15, 20),
    _mode(5, 400, 5, 10, 10, 25, 5, 30, 5, 10, 10, 15, 5, 7, 0, 20, 16, 7,
          100, 100, 10, 20, 100, 20, 7, 80, 10, 100, 500_000, 1000, 15, 5, 15, 20),
)


def cycles(ns: float, clock_hz: int) -> int:
    """``ns`` in cycles of a ``clock_hz`` clock, rounded up, at least 1.

    A wait of ``cycles(t, f)`` clocks lasts at least ``t`` ns. The product is rounded
    to 1e-9 cycles before the ceiling, so 20 ns at 50 MHz is exactly 1 cycle, not 2.
    """
    if clock_hz <= 0:
        raise ValueError(f"clock_hz must be positive, not {clock_hz}")
    if ns < 0:
        raise ValueError(f"a time must not be negative, not {ns} ns")
    return max(1, math.ceil(round(ns * clock_hz / 1e9, 9)))


def fastest_timing_mode(mask: int) -> int:
    """The highest timing mode whose bit is set in a parameter page's ``timing_modes``
    mask (bit m = mode m supported). Mode 0 is mandatory, so a mask without any of bits
    0..5 still gives 0."""
    mask &= (1 << len(TIMING_MODES)) - 1
    return max(mask.bit_length() - 1, 0)


@dataclass(frozen=True)
class ArrayTiming:
    """Busy times of the chip's array operations, in ns (R/B# low for this long).

    Defaults: the typical MT29F4G08ABADA values (tPROG 200 us, tBERS 700 us, tR 25 us);
    tRST is the datasheet's reset time while idle or reading (5 us) and tFEAT the ONFI
    maximum (1 us). :meth:`scaled` shortens them all for fast tests.
    """

    t_prog_ns: float = 200_000
    t_bers_ns: float = 700_000
    t_r_ns: float = 25_000
    t_rst_ns: float = 5_000
    t_feat_ns: float = 1_000

    def scaled(self, factor: float) -> ArrayTiming:
        """Every busy time multiplied by ``factor``."""
        return ArrayTiming(*(getattr(self, f.name) * factor
                             for f in dataclasses.fields(self)))


#: The MT29F4G08ABADA's typical busy times.
MT29F4G08ABADA_ARRAY = ArrayTiming()


# --------------------------------------------------------------------------- parameter page

PARAMETER_PAGE_SIZE = 256
#: Redundant copies of the parameter page a chip returns (the minimum ONFI 1.0 asks for).
PARAMETER_PAGE_COPIES = 3

# Ref: ONFI 1.0, parameter page data structure (bytes 0-255).
#: The ONFI 1.0 parameter page. Multi-byte fields are little-endian, as in the spec.
PARAMETER_PAGE = Layout(
    "ONFI parameter page",
    (
        Field("signature", "u8", 4, doc="'O', 'N', 'F', 'I'"),
        Field("revision", "u16", doc="ONFI versions supported: bit 1 = 1.0"),
        Field("features", "u16", doc="bit 0 16-bit bus, 1 multiple LUN operations, "
              "2 non-sequential page programming, 3 interleaved operations, "
              "4 odd-to-even page copyback"),
        Field("optional_commands", "u16", doc="bit 0 program page cache, 1 read cache, "
              "2 get/set features, 3 read status enhanced, 4 copyback, 5 read unique id"),
        Field("reserved0", "u8", 22, doc="0"),
        Field("manufacturer", "u8", 12, doc="device manufacturer, ASCII, space padded"),
        Field("model", "u8", 20, doc="device model, ASCII, space padded"),
        Field("jedec_id", "u8", doc="JEDEC manufacturer id"),
        Field("date_code", "u16", doc="0: not implemented"),
        Field("reserved1", "u8", 13, doc="0"),
        Field("page_size", "u32", doc="data bytes per page"),
        Field("spare_size", "u16", doc="spare bytes per page"),
        Field("partial_page_size", "u32", doc="data bytes per partial page"),
        Field("partial_spare_size", "u16", doc="spare bytes per partial page"),
        Field("pages_per_block", "u32", doc="pages per block"),
        Field("blocks_per_lun", "u32", doc="blocks per logical unit"),
        Field("luns", "u8", doc="logical units"),
        Field("address_cycles", "u8", doc="bits 3:0 row address cycles, bits 7:4 column "
              "address cycles"),
        Field("bits_per_cell", "u8", doc="1: SLC"),
        Field("max_bad_blocks", "u16", doc="bad blocks maximum per LUN"),
        Field("block_endurance", "u16", doc="byte 0 value x 10^byte 1 program/erase cycles"),
        Field("guaranteed_blocks", "u8", doc="guaranteed valid blocks at the beginning"),
        Field("guaranteed_endurance", "u16", doc="block endurance of the guaranteed blocks"),
        Field("programs_per_page", "u8", doc="partial programs allowed per page between "
              "erases (NOP)"),
        Field("partial_program_attributes", "u8", doc="0: no constraints"),
        Field("ecc_bits", "u8", doc="bits of ECC correctability required (per 512 B)"),
        Field("interleaved_bits", "u8", doc="interleaved (plane) address bits"),
        Field("interleaved_attributes", "u8", doc="interleaved operation attributes"),
        Field("reserved2", "u8", 13, doc="0"),
        Field("pin_capacitance", "u8", doc="I/O pin capacitance, pF"),
        Field("timing_modes", "u16", doc="bit m set: asynchronous timing mode m supported"),
        Field("program_cache_timing_modes", "u16", doc="bit m set: program cache timing "
              "mode m supported"),
        Field("t_prog_us", "u16", doc="tPROG maximum page program time, us"),
        Field("t_bers_us", "u16", doc="tBERS maximum block erase time, us"),
        Field("t_r_us", "u16", doc="tR maximum page read time, us"),
        Field("t_ccs_ns", "u16", doc="tCCS minimum change column setup time, ns"),
        Field("reserved3", "u8", 23, doc="0"),
        Field("vendor_revision", "u16", doc="vendor specific revision number"),
        Field("vendor", "u8", 88, doc="vendor specific"),
        Field("crc", "u16", doc="CRC-16 of bytes 0-253 (crc16_onfi)"),
    ),
)
assert PARAMETER_PAGE.size == PARAMETER_PAGE_SIZE
assert PARAMETER_PAGE.offsets()["crc"] == 254


def crc16_onfi(data: bytes, crc: int = 0x4F4E) -> int:
    """CRC-16 of the ONFI parameter page: polynomial 8005h, initial value 4F4Eh, bits
    MSB first, no reflection, no final XOR. A parameter page's CRC is that of its
    bytes 0-253.

    Ref: ONFI 1.0 sec. 5.4.1.36 (Byte 254-255: Integrity CRC); Linux nand_onfi.c
         ``onfi_crc16``.
    """
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        crc &= 0xFFFF
    return crc


def _bits(n: int) -> int:
    """Address bits to name ``n`` different values."""
    return max((n - 1).bit_length(), 0)


def address_cycles(geometry: NandGeometry) -> tuple[int, int]:
    """``(row_cycles, column_cycles)`` a chip of ``geometry`` needs: enough 8-bit cycles
    for a column of the raw page (main + spare) and for a row of the page bits
    (``pages_per_block`` rounded up to a power of two) and block bits. At least one each.
    MT29F4G08ABADA: (3, 2)."""
    column = max(1, -(-_bits(geometry.raw_page_size) // 8))
    row = max(1, -(-(_bits(geometry.pages_per_block) + _bits(geometry.blocks)) // 8))
    return row, column


@dataclass(frozen=True)
class ParameterPage:
    """A parsed ONFI parameter page (field meanings in :data:`PARAMETER_PAGE`)."""

    revision: int
    features: int
    optional_commands: int
    manufacturer: str
    model: str
    jedec_id: int
    date_code: int
    page_size: int
    spare_size: int
    partial_page_size: int
    partial_spare_size: int
    pages_per_block: int
    blocks_per_lun: int
    luns: int
    row_cycles: int
    column_cycles: int
    bits_per_cell: int
    max_bad_blocks: int
    block_endurance: int
    guaranteed_blocks: int
    guaranteed_endurance: int
    programs_per_page: int
    partial_program_attributes: int
    ecc_bits: int
    interleaved_bits: int
    interleaved_attributes: int
    pin_capacitance: int
    timing_modes: int
    program_cache_timing_modes: int
    t_prog_us: int
    t_bers_us: int
    t_r_us: int
    t_ccs_ns: int
    vendor_revision: int
    crc: int

    @property
    def geometry(self) -> NandGeometry:
        """The chip's geometry (all LUNs' blocks together)."""
        return NandGeometry(self.page_size, self.spare_size, self.pages_per_block,
                            self.blocks_per_lun * self.luns)

    @property
    def fastest_timing_mode(self) -> int:
        """The highest asynchronous timing mode the chip supports."""
        return fastest_timing_mode(self.timing_modes)

    @property
    def address_cycles(self) -> int:
        """The raw address-cycles byte (column cycles << 4 | row cycles)."""
        return self.column_cycles << 4 | self.row_cycles


def _ascii(text: str, size: int, what: str) -> bytes:
    raw = text.encode("ascii")
    if len(raw) > size:
        raise ValueError(f"{what} {text!r} is longer than {size} characters")
    return raw.ljust(size, b" ")


# Ref: Micron MT29F4G08ABADA datasheet, parameter page data structure table: ONFI 1.0,
#      features 18h, optional commands 3Fh, "MICRON", JEDEC id 2Ch, 2048+64 bytes,
#      512+16 partial pages, 64 pages, 4096 blocks, 1 LUN, address cycles 23h, SLC,
#      80 bad blocks max, 4 partial programs, 4-bit ECC, timing modes 0-5 (tRC 20 ns
#      at 3.3 V is mode 5). The same fields of a parameter page read from an
#      MT29F8G08ABACAWP (tests/test_host_onfi.py) agree wherever the parts do.
def build_parameter_page(
    geometry: NandGeometry = MT29F4G08ABADA,
    *,
    timing_modes: int = 0b111111,
    programs_per_page: int = 4,
    manufacturer: str = "MICRON",
    model: str = "MT29F4G08ABADAWP",
    jedec_id: int = 0x2C,
    revision: int = 0x0002,
    features: int = 0x0018,
    optional_commands: int = 0x003F,
    luns: int = 1,
    row_cycles: int | None = None,
    column_cycles: int | None = None,
    max_bad_blocks: int = 80,
    block_endurance: int = 0x0501,
    ecc_bits: int = 4,
    interleaved_bits: int = 1,
    interleaved_attributes: int = 0x0E,
    pin_capacitance: int = 10,
    program_cache_timing_modes: int | None = None,
    t_prog_us: int = 600,
    t_bers_us: int = 3000,
    t_r_us: int = 25,
    t_ccs_ns: int = 100,
    vendor_revision: int = 1,
) -> bytes:
    """A 256-byte ONFI 1.0 parameter page with a valid CRC.

    The defaults describe the MT29F4G08ABADA (with ``geometry`` the default
    :data:`~odoscope.host.format.MT29F4G08ABADA`); ``geometry.blocks`` is split evenly
    over ``luns``. ``row_cycles``/``column_cycles`` default to :func:`address_cycles`
    (3 and 2 for the MT29F4G08ABADA: 23h). The partial page is a quarter of the page
    (512 + 16 bytes on the MT29F4G08ABADA). ``program_cache_timing_modes`` defaults to
    ``timing_modes``. tPROG, tBERS and tR are the datasheet maxima (600 us, 3 ms, 25 us).
    """
    if geometry.blocks % luns:
        raise ValueError(f"{geometry.blocks} blocks do not split evenly over {luns} LUNs")
    default_rows, default_columns = address_cycles(geometry)
    row_cycles = default_rows if row_cycles is None else row_cycles
    column_cycles = default_columns if column_cycles is None else column_cycles
    if not (1 <= row_cycles <= 15 and 1 <= column_cycles <= 15):
        raise ValueError(f"address cycles must be 1..15, not {row_cycles} row and "
                         f"{column_cycles} column")
    page = np.zeros((), PARAMETER_PAGE.dtype)
    values = {
        "signature": np.frombuffer(b"ONFI", np.uint8),
        "revision": revision,
        "features": features,
        "optional_commands": optional_commands,
        "manufacturer": np.frombuffer(_ascii(manufacturer, 12, "manufacturer"), np.uint8),
        "model": np.frombuffer(_ascii(model, 20, "model"), np.uint8),
        "jedec_id": jedec_id,
        "page_size": geometry.page_size,
        "spare_size": geometry.spare_size,
        "partial_page_size": geometry.page_size // 4,
        "partial_spare_size": geometry.spare_size // 4,
        "pages_per_block": geometry.pages_per_block,
        "blocks_per_lun": geometry.blocks // luns,
        "luns": luns,
        "address_cycles": column_cycles << 4 | row_cycles,
        "bits_per_cell": 1,
        "max_bad_blocks": max_bad_blocks,
        "block_endurance": block_endurance,
        "guaranteed_blocks": 1,
        "guaranteed_endurance": 0,
        "programs_per_page": programs_per_page,
        "ecc_bits": ecc_bits,
        "interleaved_bits": interleaved_bits,
        "interleaved_attributes": interleaved_attributes,
        "pin_capacitance": pin_capacitance,
        "timing_modes": timing_modes,
        "program_cache_timing_modes": (timing_modes if program_cache_timing_modes is None
                                       else program_cache_timing_modes),
        "t_prog_us": t_prog_us,
        "t_bers_us": t_bers_us,
        "t_r_us": t_r_us,
        "t_ccs_ns": t_ccs_ns,
        "vendor_revision": vendor_revision,
    }
    for name, value in values.items():
        page[name] = value
    raw = bytearray(page.tobytes())
    crc = crc16_onfi(bytes(raw[:254]))
    raw[254:256] = crc.to_bytes(2, "little")
    return bytes(raw)


def parse_parameter_page(raw: bytes) -> ParameterPage:
    """Parse the first 256 bytes of ``raw`` as an ONFI parameter page.

    Raises :class:`OnfiError` when ``raw`` is shorter than 256 bytes, the signature is
    not ``ONFI`` (``bad signature b'ONFX', expected b'ONFI'``), the CRC does not match
    (``CRC mismatch: stored 0x1234, computed 0x5678``) or the revision names no ONFI
    version (``revision 0x0000 names no ONFI version``).
    """
    raw = bytes(raw)
    if len(raw) < PARAMETER_PAGE_SIZE:
        raise OnfiError(f"parameter page of {len(raw)} bytes, needs {PARAMETER_PAGE_SIZE}")
    raw = raw[:PARAMETER_PAGE_SIZE]
    if raw[:4] != b"ONFI":
        raise OnfiError(f"bad signature {raw[:4]!r}, expected b'ONFI'")
    p = np.frombuffer(raw, PARAMETER_PAGE.dtype)[0]
    stored, computed = int(p["crc"]), crc16_onfi(raw[:254])
    if stored != computed:
        raise OnfiError(f"CRC mismatch: stored 0x{stored:04X}, computed 0x{computed:04X}")
    if int(p["revision"]) & 0xFFFE == 0:
        raise OnfiError(f"revision 0x{int(p['revision']):04X} names no ONFI version")

    def text(name: str) -> str:
        return bytes(p[name]).decode("ascii", "replace").rstrip(" \x00")

    ints = {f.name: int(p[f.name]) for f in dataclasses.fields(ParameterPage)
            if f.name in PARAMETER_PAGE.offsets() and f.name not in ("manufacturer", "model")}
    cycles_byte = int(p["address_cycles"])
    return ParameterPage(manufacturer=text("manufacturer"), model=text("model"),
                         row_cycles=cycles_byte & 0xF, column_cycles=cycles_byte >> 4,
                         **ints)


def parse_parameter_pages(raw: bytes) -> tuple[ParameterPage, int]:
    """The first valid parameter page among the copies at bytes 0, 256, 512, ... of
    ``raw`` (as READ PARAMETER PAGE returns them), with its copy index.

    Raises :class:`OnfiError` naming every copy's problem when none is valid, e.g.
    ``no valid parameter page in 2 copies: copy 0: CRC mismatch: ...; copy 1: ...``.
    """
    raw = bytes(raw)
    problems = []
    n = len(raw) // PARAMETER_PAGE_SIZE
    for i in range(n):
        try:
            return parse_parameter_page(raw[i * PARAMETER_PAGE_SIZE:]), i
        except OnfiError as e:
            problems.append(f"copy {i}: {e}")
    if not problems:
        raise OnfiError(f"no parameter page copy in {len(raw)} bytes "
                        f"(a copy is {PARAMETER_PAGE_SIZE})")
    raise OnfiError(f"no valid parameter page in {n} copies: " + "; ".join(problems))
