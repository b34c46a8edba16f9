"""host.onfi: timing modes, cycles, parameter page layout, CRC, build and parse."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from odoscope.host import onfi
from odoscope.host.format import NandGeometry

# A Micron MT29F8G08ABACAWP parameter page (4096 + 224 byte pages, a sibling of the
# MT29F4G08ABADA), as Linux nand_flash_detect_onfi dumped it from a real chip (posted to
# the linux-mtd list, 2018). Its CRC, bytes 254-255, is 3D8Eh.
MICRON_PARAMETER_PAGE = bytes.fromhex(" ".join((
    "4f 4e 46 49 02 00 18 00 3f 00 00 00 00 00 00 00",
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "4d 49 43 52 4f 4e 20 20 20 20 20 20 4d 54 32 39",
    "46 38 47 30 38 41 42 41 43 41 57 50 20 20 20 20",
    "2c 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "00 10 00 00 e0 00 00 04 00 00 38 00 40 00 00 00",
    "00 10 00 00 01 23 01 50 00 06 04 01 00 00 04 00",
    "08 01 0e 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "0a 3f 00 3f 00 58 02 10 27 19 00 64 00 00 00 00",
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "00 00 00 00 01 00 01 00 00 02 04 80 01 81 04 01",
    "02 01 0a 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00",
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 8e 3d",
)))


def test_micron_parameter_page_is_256_bytes() -> None:
    assert len(MICRON_PARAMETER_PAGE) == 256


def test_crc16_matches_a_real_micron_parameter_page() -> None:
    assert onfi.crc16_onfi(MICRON_PARAMETER_PAGE[:254]) == 0x3D8E


def test_crc16_matches_amaranth_crc_with_the_onfi_parameters() -> None:
    crc = pytest.importorskip("amaranth.lib.crc")
    algorithm = crc.Algorithm(crc_width=16, polynomial=0x8005, initial_crc=0x4F4E,
                              reflect_input=False, reflect_output=False, xor_output=0)
    for data in (b"", b"\x00", b"ONFI", bytes(range(256)), onfi.build_parameter_page()):
        assert onfi.crc16_onfi(data) == algorithm(data_width=8).compute(data)


def test_parse_reads_every_field_of_a_real_micron_parameter_page() -> None:
    p = onfi.parse_parameter_page(MICRON_PARAMETER_PAGE)
    assert (p.manufacturer, p.model, p.jedec_id) == ("MICRON", "MT29F8G08ABACAWP", 0x2C)
    assert (p.revision, p.features, p.optional_commands) == (0x0002, 0x0018, 0x003F)
    assert (p.page_size, p.spare_size, p.partial_page_size, p.partial_spare_size) == (
        4096, 224, 1024, 56)
    assert (p.pages_per_block, p.blocks_per_lun, p.luns) == (64, 4096, 1)
    assert (p.row_cycles, p.column_cycles, p.address_cycles) == (3, 2, 0x23)
    assert (p.bits_per_cell, p.max_bad_blocks, p.block_endurance) == (1, 80, 0x0406)
    assert (p.guaranteed_blocks, p.guaranteed_endurance, p.programs_per_page) == (1, 0, 4)
    assert (p.partial_program_attributes, p.ecc_bits, p.interleaved_bits,
            p.interleaved_attributes) == (0, 8, 1, 0x0E)
    assert (p.pin_capacitance, p.timing_modes, p.program_cache_timing_modes) == (
        10, 0x3F, 0x3F)
    assert (p.t_prog_us, p.t_bers_us, p.t_r_us, p.t_ccs_ns) == (600, 10000, 25, 100)
    assert (p.vendor_revision, p.crc) == (1, 0x3D8E)
    assert p.geometry == NandGeometry(4096, 224, 64, 4096)
    assert p.fastest_timing_mode == 5


def test_parameter_page_layout_has_the_onfi_offsets() -> None:
    offsets = onfi.PARAMETER_PAGE.offsets()
    expected = {
        "signature": 0, "revision": 4, "features": 6, "optional_commands": 8,
        "manufacturer": 32, "model": 44, "jedec_id": 64, "date_code": 65,
        "page_size": 80, "spare_size": 84, "partial_page_size": 86,
        "partial_spare_size": 90, "pages_per_block": 92, "blocks_per_lun": 96, "luns": 100,
        "address_cycles": 101, "bits_per_cell": 102, "max_bad_blocks": 103,
        "block_endurance": 105, "guaranteed_blocks": 107, "guaranteed_endurance": 108,
        "programs_per_page": 110, "partial_program_attributes": 111, "ecc_bits": 112,
        "interleaved_bits": 113, "interleaved_attributes": 114, "pin_capacitance": 128,
        "timing_modes": 129, "program_cache_timing_modes": 131, "t_prog_us": 133,
        "t_bers_us": 135, "t_r_us": 137, "t_ccs_ns": 139, "vendor_revision": 164,
        "crc": 254,
    }
    assert {name: offsets[name] for name in expected} == expected
    assert onfi.PARAMETER_PAGE.size == 256


def test_built_default_page_describes_the_mt29f4g08abada() -> None:
    raw = onfi.build_parameter_page()
    assert len(raw) == 256
    assert raw[:4] == b"ONFI"
    assert int.from_bytes(raw[254:], "little") == onfi.crc16_onfi(raw[:254])
    p = onfi.parse_parameter_page(raw)
    assert (p.manufacturer, p.model, p.jedec_id) == ("MICRON", "MT29F4G08ABADAWP", 0x2C)
    assert p.geometry == NandGeometry()
    assert (p.page_size, p.spare_size, p.pages_per_block, p.blocks_per_lun, p.luns) == (
        2048, 64, 64, 4096, 1)
    assert p.address_cycles == 0x23
    assert (p.timing_modes, p.programs_per_page, p.ecc_bits) == (0x3F, 4, 4)
    assert (p.partial_page_size, p.partial_spare_size) == (512, 16)
    assert (p.t_prog_us, p.t_bers_us, p.t_r_us) == (600, 3000, 25)
    assert raw[32:44] == b"MICRON      "


def test_build_follows_a_small_geometry_and_options() -> None:
    geometry = NandGeometry(page_size=2048, spare_size=64, pages_per_block=4, blocks=8)
    raw = onfi.build_parameter_page(geometry, timing_modes=0b11, programs_per_page=2)
    p = onfi.parse_parameter_page(raw)
    assert p.geometry == geometry
    assert (p.row_cycles, p.column_cycles) == (1, 2)
    assert (p.timing_modes, p.fastest_timing_mode, p.programs_per_page) == (0b11, 1, 2)


def test_address_cycles_cover_row_and_column() -> None:
    assert onfi.address_cycles(NandGeometry()) == (3, 2)
    assert onfi.address_cycles(NandGeometry(pages_per_block=64, blocks=4)) == (1, 2)
    assert onfi.address_cycles(NandGeometry(pages_per_block=64, blocks=8)) == (2, 2)
    assert onfi.address_cycles(NandGeometry(page_size=128, spare_size=16,
                                            pages_per_block=2, blocks=2)) == (1, 1)


def test_build_rejects_a_model_longer_than_its_field() -> None:
    with pytest.raises(ValueError, match=r"^model 'X{21}' is longer than 20 characters$"):
        onfi.build_parameter_page(model="X" * 21)


def test_parse_names_a_bad_signature() -> None:
    raw = b"ONFX" + onfi.build_parameter_page()[4:]
    with pytest.raises(onfi.OnfiError, match=r"^bad signature b'ONFX', expected b'ONFI'$"):
        onfi.parse_parameter_page(raw)


def test_parse_names_both_crcs_on_a_mismatch() -> None:
    raw = bytearray(onfi.build_parameter_page())
    good = int.from_bytes(raw[254:], "little")
    raw[80] ^= 1
    bad = onfi.crc16_onfi(bytes(raw[:254]))
    with pytest.raises(onfi.OnfiError) as e:
        onfi.parse_parameter_page(bytes(raw))
    assert str(e.value) == f"CRC mismatch: stored 0x{good:04X}, computed 0x{bad:04X}"


def test_parse_rejects_a_short_page() -> None:
    with pytest.raises(onfi.OnfiError, match=r"^parameter page of 255 bytes, needs 256$"):
        onfi.parse_parameter_page(bytes(255))


def test_parse_rejects_a_revision_without_onfi_version() -> None:
    raw = onfi.build_parameter_page(revision=0x0001)
    with pytest.raises(onfi.OnfiError, match=r"^revision 0x0001 names no ONFI version$"):
        onfi.parse_parameter_page(raw)


def test_parse_pages_takes_the_first_valid_copy() -> None:
    good = onfi.build_parameter_page()
    broken = bytearray(good)
    broken[100] ^= 0xFF
    page, index = onfi.parse_parameter_pages(good * 3)
    assert index == 0
    assert page == onfi.parse_parameter_page(good)
    page, index = onfi.parse_parameter_pages(bytes(broken) + good + good)
    assert index == 1
    page, index = onfi.parse_parameter_pages(bytes(broken) * 2 + good)
    assert index == 2


def test_parse_pages_names_every_copy_when_none_is_valid() -> None:
    good = onfi.build_parameter_page()
    broken = bytearray(good)
    broken[100] ^= 0xFF
    stored = int.from_bytes(good[254:], "little")
    computed = onfi.crc16_onfi(bytes(broken[:254]))
    with pytest.raises(onfi.OnfiError) as e:
        onfi.parse_parameter_pages(bytes(broken) + b"\xff" * 256)
    assert str(e.value) == (
        f"no valid parameter page in 2 copies: copy 0: CRC mismatch: stored "
        f"0x{stored:04X}, computed 0x{computed:04X}; copy 1: bad signature "
        f"b'\\xff\\xff\\xff\\xff', expected b'ONFI'")
    with pytest.raises(onfi.OnfiError, match=r"^no parameter page copy in 100 bytes "
                       r"\(a copy is 256\)$"):
        onfi.parse_parameter_pages(bytes(100))


def test_timing_modes_match_the_linux_onfi_sdr_table() -> None:
    # Spot checks against drivers/mtd/nand/raw/nand_timings.c (ps / 1000).
    m0, m1, m2, m3, m4, m5 = onfi.TIMING_MODES
    assert [m.mode for m in onfi.TIMING_MODES] == [0, 1, 2, 3, 4, 5]
    assert (m0.tWP, m0.tWH, m0.tWC, m0.tRP, m0.tREH, m0.tRC, m0.tREA) == (
        50, 30, 100, 50, 30, 100, 40)
    assert (m0.tADL, m0.tWHR, m0.tRHW, m0.tWB, m0.tCS, m0.tRR, m0.tRST) == (
        400, 120, 200, 200, 70, 40, 250_000_000)
    assert (m1.tALS, m1.tCEA, m1.tDS, m1.tRST) == (25, 45, 20, 500_000)
    assert (m2.tWP, m2.tRP, m2.tDH, m2.tWC) == (17, 17, 5, 35)
    assert (m3.tWP, m3.tWH, m3.tCS, m3.tCHZ) == (15, 10, 25, 50)
    assert (m4.tWP, m4.tRC, m4.tCS, m4.tCHZ) == (12, 25, 20, 30)
    assert (m5.tWP, m5.tWH, m5.tWC, m5.tREA, m5.tDS, m5.tCS, m5.tREH) == (
        10, 7, 20, 16, 7, 15, 7)
    assert [(m.tRHOH, m.tRLOH, m.tCOH) for m in onfi.TIMING_MODES] == [
        (0, 0, 0), (15, 0, 15), (15, 0, 15), (15, 0, 15), (15, 5, 15), (15, 5, 15)]
    for m in onfi.TIMING_MODES:
        assert m.tCEH == 20
        assert m.tADL == 400 and m.tWW == 100 and m.tFEAT == 1000
        assert set(m.as_dict()) == {f.name for f in dataclasses.fields(m)} - {"mode"}


def test_timing_modes_get_faster_or_stay_equal() -> None:
    for slower, faster in zip(onfi.TIMING_MODES, onfi.TIMING_MODES[1:], strict=False):
        for name in ("tWP", "tWC", "tRP", "tRC", "tREA", "tDS", "tCLS", "tALS"):
            assert getattr(faster, name) <= getattr(slower, name), (name, faster.mode)


def test_cycles_rounds_up_and_is_at_least_one() -> None:
    assert onfi.cycles(20, 50_000_000) == 1
    assert onfi.cycles(20.5, 50_000_000) == 2
    assert onfi.cycles(0, 50_000_000) == 1
    assert onfi.cycles(100, 48_000_000) == 5
    assert onfi.cycles(30, 100_000_000) == 3
    assert onfi.TIMING_MODES[0].cycles("tWP", 100_000_000) == 5


def test_cycles_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"^clock_hz must be positive, not 0$"):
        onfi.cycles(10, 0)
    with pytest.raises(ValueError, match=r"^a time must not be negative, not -1 ns$"):
        onfi.cycles(-1, 1)


def test_fastest_timing_mode_reads_the_mask() -> None:
    assert onfi.fastest_timing_mode(0b111111) == 5
    assert onfi.fastest_timing_mode(0b000111) == 2
    assert onfi.fastest_timing_mode(0) == 0
    assert onfi.fastest_timing_mode(0b1000001) == 0


def test_array_timing_defaults_and_scaling() -> None:
    a = onfi.ArrayTiming()
    assert (a.t_prog_ns, a.t_bers_ns, a.t_r_ns) == (200_000, 700_000, 25_000)
    s = a.scaled(0.01)
    assert (s.t_prog_ns, s.t_bers_ns, s.t_r_ns) == pytest.approx((2_000, 7_000, 250))


def test_opcodes_status_bits_and_read_id() -> None:
    assert (onfi.CMD_RESET, onfi.CMD_READ_ID, onfi.CMD_READ_PARAMETER_PAGE,
            onfi.CMD_READ_STATUS) == (0xFF, 0x90, 0xEC, 0x70)
    assert (onfi.CMD_ERASE_1, onfi.CMD_ERASE_2, onfi.CMD_PROGRAM_1, onfi.CMD_PROGRAM_2,
            onfi.CMD_READ_1, onfi.CMD_READ_2) == (0x60, 0xD0, 0x80, 0x10, 0x00, 0x30)
    assert (onfi.CMD_SET_FEATURES, onfi.CMD_GET_FEATURES, onfi.FEATURE_TIMING_MODE) == (
        0xEF, 0xEE, 0x01)
    assert (onfi.STATUS_FAIL, onfi.STATUS_ARDY, onfi.STATUS_RDY, onfi.STATUS_WP_N) == (
        0x01, 0x20, 0x40, 0x80)
    assert onfi.READ_ID_00 == b"\x2c\xdc\x90\x95\x56"
    assert onfi.READ_ID_20 == b"ONFI"


def test_host_onfi_imports_without_amaranth() -> None:
    code = ("import sys; sys.modules['amaranth'] = None; import odoscope.host.onfi; "
            "assert 'amaranth' not in sys.modules or sys.modules['amaranth'] is None")
    subprocess.run([sys.executable, "-c", code], check=True)
