"""sim.nand: the NAND chip model, driven at its pins by the reference driver."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from odoscope.host import onfi
from odoscope.host.format import NandGeometry
from odoscope.host.onfi import TIMING_MODES, ArrayTiming
from odoscope.sim.nand import (
    WP_BLOCKED_BUSY_NS,
    NandChip,
    NandError,
    NandPinDriver,
    NandProtocolError,
    NandTimingError,
)

#: 8 blocks of 4 pages of 2048 + 64 bytes: 2 column and 1 row address cycles.
G = NandGeometry(pages_per_block=4, blocks=8)
#: Busy times / 100: tPROG 2 us, tBERS 7 us, tR 250 ns, tRST 50 ns, tFEAT 10 ns.
FAST = ArrayTiming().scaled(0.01)
M0 = TIMING_MODES[0]
READY = onfi.STATUS_RDY | onfi.STATUS_ARDY
PAGE = G.raw_page_size


def make(**kwargs) -> tuple[NandChip, NandPinDriver]:
    """A small chip after RESET, and the driver in mode 0."""
    release_ce = kwargs.pop("release_ce", False)
    chip = NandChip(G, array=FAST, **kwargs)
    driver = NandPinDriver(chip, release_ce=release_ce)
    driver.reset()
    return chip, driver


def pattern(seed: int, n: int = PAGE) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, np.uint8).tobytes()


# --------------------------------------------------------------------------- commands


def test_reset_makes_the_chip_ready_in_mode_0() -> None:
    chip, d = make()
    assert chip.reset_seen and not chip.busy and chip.timing_mode == 0
    assert d.read_status() == READY | onfi.STATUS_WP_N
    assert chip.stats.resets == 1
    assert chip.stats.max_busy_ns["RESET"] == pytest.approx(FAST.t_rst_ns)


def test_read_id_00_gives_the_micron_bytes_and_20_gives_onfi() -> None:
    _, d = make()
    assert d.read_id(onfi.READ_ID_ADDR_JEDEC) == bytes([0x2C, 0xDC, 0x90, 0x95, 0x56])
    assert d.read_id(onfi.READ_ID_ADDR_ONFI) == b"ONFI"


def test_read_parameter_page_gives_three_valid_copies_of_the_geometry() -> None:
    chip, d = make(programs_per_page=2, timing_modes=0b111)
    raw = d.read_parameter_page()
    assert raw == chip.parameter_bytes
    assert raw[:256] == raw[256:512] == raw[512:]
    page, copy = onfi.parse_parameter_pages(raw)
    assert copy == 0
    assert page.geometry == G
    assert (page.programs_per_page, page.timing_modes, page.row_cycles,
            page.column_cycles) == (2, 0b111, 1, 2)
    assert chip.stats.parameter_page_reads == 1


def test_corrupt_first_parameter_copy_makes_the_reader_take_copy_1() -> None:
    _, d = make(corrupt_first_param_copy=True)
    raw = d.read_parameter_page()
    with pytest.raises(onfi.OnfiError, match=r"^CRC mismatch: stored 0x[0-9A-F]{4}, "
                       r"computed 0x[0-9A-F]{4}$"):
        onfi.parse_parameter_page(raw)
    page, copy = onfi.parse_parameter_pages(raw)
    assert copy == 1 and page.geometry == G


def test_read_status_reports_busy_while_programming_then_ready() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_PROGRAM_1)
    for _ in range(3):
        d.latch("address", 0)
    d.latch("data", 0x00)
    edge = d.latch("command", onfi.CMD_PROGRAM_2)
    d.wait(M0.tWB)
    assert d.rb_n == 0
    assert d.read_status() == onfi.STATUS_WP_N
    d.wait_ready(edge)
    assert d.t == pytest.approx(edge + M0.tWB + FAST.t_prog_ns)
    assert d.read_status() == READY | onfi.STATUS_WP_N


def test_set_features_changes_the_timing_mode_and_get_features_reads_it() -> None:
    chip, d = make()
    d.set_timing_mode(5)
    assert chip.timing_mode == 5 and d.timing is TIMING_MODES[5]
    assert d.get_features(onfi.FEATURE_TIMING_MODE) == bytes([5, 0, 0, 0])
    d.reset()
    assert chip.timing_mode == 0 and d.timing is M0
    assert d.get_features(onfi.FEATURE_TIMING_MODE) == bytes(4)


@pytest.mark.parametrize("mode", range(6))
def test_program_and_read_round_trip_in_every_timing_mode(mode: int) -> None:
    chip, d = make()
    d.set_timing_mode(mode)
    data = pattern(mode)
    assert d.erase(1) == READY | onfi.STATUS_WP_N
    assert d.program(5, data) == READY | onfi.STATUS_WP_N
    assert chip.read_page(5) == data
    assert d.read(5) == data
    assert d.read(5, 10, column=2040) == data[2040:2050]


def test_a_timing_mode_the_parameter_page_does_not_list_is_refused() -> None:
    _, d = make(timing_modes=0b11)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: SET FEATURES timing mode 5 "
                       r"is not supported \(timing modes 0x03\)$"):
        d.set_timing_mode(5)


def test_erase_sets_the_block_to_ffh_and_program_only_clears_bits() -> None:
    chip, d = make()
    a, b = pattern(1), pattern(2)
    d.program(8, a)
    d.program(8, b)
    expected = (np.frombuffer(a, np.uint8) & np.frombuffer(b, np.uint8)).tobytes()
    assert chip.read_page(8) == expected
    assert d.read(8) == expected
    assert d.erase(2) == READY | onfi.STATUS_WP_N
    assert chip.read_page(8) == b"\xff" * PAGE
    assert 2 not in chip.blocks


def test_partial_page_programs_write_at_their_column() -> None:
    chip, d = make()
    d.program(3, b"\x12\x34", column=100)
    d.program(3, b"\x00", column=G.page_size + 5)
    page = chip.read_page(3)
    assert page[100:102] == b"\x12\x34" and page[G.page_size + 5] == 0
    assert page.count(b"\xff"[0]) == PAGE - 3


def test_program_beyond_the_nop_limit_raises() -> None:
    _, d = make(programs_per_page=4)
    for i in range(4):
        d.program(4, b"\xff", column=i)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: page 4 programmed 5 times "
                       r"since its erase, the partial-page program limit is 4$"):
        d.program(4, b"\xff")


def test_erase_restarts_the_nop_count() -> None:
    chip, d = make(programs_per_page=1)
    d.program(4, b"\x00")
    d.erase(1)
    d.program(4, b"\x01")
    assert chip.read_page(4)[0] == 1


def test_read_status_then_00h_resumes_the_data_output() -> None:
    _, d = make()
    data = pattern(7)
    d.program(2, data)
    d.latch("command", onfi.CMD_READ_1)
    d.send_address(0, 2)
    edge = d.latch("command", onfi.CMD_READ_2)
    d.wait(M0.tWB)
    d.latch("command", onfi.CMD_READ_STATUS)
    assert d.read_bytes(1)[0] & onfi.STATUS_RDY == 0
    d.wait_ready(edge)
    assert d.read_bytes(1)[0] & onfi.STATUS_RDY
    d.latch("command", onfi.CMD_READ_1)
    assert d.read_bytes(4) == data[:4]


def test_write_protect_blocks_program_and_erase() -> None:
    chip, d = make()
    d.program(0, b"\x00")
    d.set_wp(0)
    d.wait(M0.tWW)
    assert d.program(1, b"\x00") == READY | onfi.STATUS_FAIL
    assert d.erase(0) == READY | onfi.STATUS_FAIL
    assert chip.read_page(0)[0] == 0 and chip.read_page(1) == b"\xff" * PAGE
    assert chip.stats.wp_rejections == 2
    assert chip.stats.max_busy_ns["BLOCK ERASE"] == pytest.approx(WP_BLOCKED_BUSY_NS)
    d.set_wp(1)
    d.wait(M0.tWW)
    assert d.erase(0) == READY | onfi.STATUS_WP_N


# --------------------------------------------------------------------------- timing checks

VIOLATIONS = {
    "tWP": (dict(tWP=40), lambda d: d.read_status(),
            "tWP violated at 440.0 ns: WE# low for 40.0 ns, needs 50 ns (mode 0)"),
    "tWH": (dict(tWH=20, tWC=0), lambda d: d.read_id(),
            "tWH violated at 470.0 ns: WE# high for 20.0 ns, needs 30 ns (mode 0)"),
    "tWC": (dict(tWC=80), lambda d: d.read_id(),
            "tWC violated at 480.0 ns: WE# cycle of 80.0 ns, needs 100 ns (mode 0)"),
    "tCLS": (dict(tCLS=30), lambda d: d.read_id(),
             "tCLS violated at 550.0 ns: CLE changed 30.0 ns before WE# rising, needs 50 ns "
             "(mode 0)"),
    "tCLH": (dict(tCLH=10), lambda d: d.read_status(),
             "tCLH violated at 460.0 ns: CLE changed 10.0 ns after WE# rising, needs 20 ns "
             "(mode 0)"),
    "tALS": (dict(tALS=30), lambda d: d.read_id(),
             "tALS violated at 550.0 ns: ALE changed 30.0 ns before WE# rising, needs 50 ns "
             "(mode 0)"),
    "tALH": (dict(tALH=10), lambda d: d.read_id(),
             "tALH violated at 560.0 ns: ALE changed 10.0 ns after WE# rising, needs 20 ns "
             "(mode 0)"),
    "tDS": (dict(tDS=30), lambda d: d.read_status(),
            "tDS violated at 450.0 ns: IO changed 30.0 ns before WE# rising, needs 40 ns "
            "(mode 0)"),
    "tDH": (dict(tDH=10), lambda d: d.read_status(),
            "tDH violated at 460.0 ns: IO changed 10.0 ns after WE# rising, needs 20 ns "
            "(mode 0)"),
    "tADL": (dict(tADL=300), lambda d: d.program(0, b"\x00"),
             "tADL violated at 1050.0 ns: first data 300.0 ns after the last address cycle, "
             "needs 400 ns (mode 0)"),
    "tWHR": (dict(tWHR=100), lambda d: d.read_status(),
             "tWHR violated at 550.0 ns: RE# low 100.0 ns after WE# rising, needs 120 ns "
             "(mode 0)"),
    "tRR": (dict(tRR=20), lambda d: d.read(0, 1),
            "tRR violated at 1320.0 ns: RE# low 20.0 ns after ready, needs 40 ns (mode 0)"),
    "tRC": (dict(tRC=80), lambda d: d.read_id(),
            "tRC violated at 750.0 ns: RE# cycle of 80.0 ns, needs 100 ns (mode 0)"),
    "tRP": (dict(tRP=30, tREA=30), lambda d: d.read_status(),
            "tRP violated at 600.0 ns: RE# low for 30.0 ns, needs 50 ns (mode 0)"),
    "tREH": (dict(tREH=20, tRC=0), lambda d: d.read_id(),
             "tREH violated at 740.0 ns: RE# high for 20.0 ns, needs 30 ns (mode 0)"),
    "tAR": (dict(tAR=10, tWHR=0), lambda d: d.read_id(),
            "tAR violated at 580.0 ns: RE# low 10.0 ns after ALE low, needs 25 ns (mode 0)"),
    "tCLR": (dict(tCLR=10, tWHR=0), lambda d: d.read_status(),
             "tCLR violated at 480.0 ns: RE# low 10.0 ns after CLE low, needs 20 ns (mode 0)"),
    "tRHW": (dict(tRHW=195), lambda d: (d.read_status(), d.read_status()),
             "tRHW violated at 815.0 ns: WE# low 195.0 ns after RE# high, needs 200 ns "
             "(mode 0)"),
    "tWB": (dict(tWB=100), lambda d: d.erase(1),
            "tWB violated at 750.0 ns: WE# low 100.0 ns after the WE# edge that started "
            "BLOCK ERASE, needs 200 ns (mode 0)"),
}


@pytest.mark.parametrize("name", sorted(VIOLATIONS))
def test_a_short_timing_raises_naming_the_parameter(name: str) -> None:
    short, operation, message = VIOLATIONS[name]
    _, d = make()
    d.timing = dataclasses.replace(M0, **short)
    with pytest.raises(NandTimingError) as e:
        operation(d)
    assert str(e.value) == message


def test_short_tcs_raises() -> None:
    chip = NandChip(G, array=FAST)
    d = NandPinDriver(chip, dataclasses.replace(M0, tCS=50))
    d.wait(200)
    with pytest.raises(NandTimingError) as e:
        d.reset()
    assert str(e.value) == ("tCS violated at 250.0 ns: CE# low 50.0 ns before WE# rising, "
                            "needs 70 ns (mode 0)")


def test_short_tch_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_READ_STATUS)
    d.wait(10)
    with pytest.raises(NandTimingError) as e:
        d.set_pins(ce_n=1)
    assert str(e.value) == ("tCH violated at 460.0 ns: CE# high 10.0 ns after WE# rising, "
                            "needs 20 ns (mode 0)")


def test_short_tww_raises() -> None:
    _, d = make()
    d.set_wp(0)
    d.timing = dataclasses.replace(M0, tWW=50)
    with pytest.raises(NandTimingError) as e:
        d.read_status()
    assert str(e.value) == ("tWW violated at 450.0 ns: WE# low 50.0 ns after WP# changed, "
                            "needs 100 ns (mode 0)")


def test_the_chip_checks_the_timings_of_its_current_mode() -> None:
    _, d = make()
    d.set_timing_mode(5)
    d.timing = dataclasses.replace(TIMING_MODES[5], tWP=8)
    with pytest.raises(NandTimingError, match=r"^tWP violated at [0-9.]+ ns: WE# low for "
                       r"8\.0 ns, needs 10 ns \(mode 5\)$"):
        d.read_status()


def test_the_driver_with_release_ce_respects_tch_and_tcs() -> None:
    _, d = make(release_ce=True)
    d.program(1, b"\x5a")
    assert d.read(1, 1) == b"\x5a" and d.pins.ce_n == 1


def test_data_is_valid_only_trea_after_re_falls_and_not_after_re_rises() -> None:
    chip, d = make()
    d.latch("command", onfi.CMD_READ_STATUS)
    d.wait(M0.tWHR)
    d.set_pins(cle=0, io=None)
    d.wait(M0.tCLR)
    assert d.set_pins(re_n=0) is None
    t_fall = d.t
    assert chip.next_event_ns(t_fall) == pytest.approx(t_fall + M0.tREA)
    d.wait(M0.tREA - 0.5)
    assert d.out is None
    d.wait(0.5)
    assert d.out == READY | onfi.STATUS_WP_N
    d.wait(M0.tRP - M0.tREA)
    assert d.set_pins(re_n=1) is None  # mode 0: no output hold after RE# high


def test_data_held_trhoh_after_re_rises_in_mode_5() -> None:
    _, d = make()
    d.set_timing_mode(5)
    m5 = TIMING_MODES[5]
    d.latch("command", onfi.CMD_READ_STATUS)
    d.wait(m5.tWHR)
    d.set_pins(cle=0, io=None)
    d.wait(m5.tCLR)
    d.set_pins(re_n=0)
    d.wait(m5.tRP)
    assert d.set_pins(re_n=1) is None  # tRP 10 < tREA 16: not valid yet
    d.wait(m5.tREA - m5.tRP)
    assert d.out == READY | onfi.STATUS_WP_N
    d.wait(m5.tRHOH - (m5.tREA - m5.tRP) - 0.5)
    assert d.out == READY | onfi.STATUS_WP_N
    d.wait(0.5)
    assert d.out is None


def test_a_driver_sampling_before_trea_reads_no_data() -> None:
    _, d = make()
    d.set_timing_mode(5)
    d.timing = dataclasses.replace(TIMING_MODES[5], tREA=12)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: the driver sampled no valid "
                       r"data in read cycle 0$"):
        d.read_status()


def test_data_is_valid_only_tcea_after_ce_falls() -> None:
    _, d = make(release_ce=True)
    d.latch("command", onfi.CMD_READ_STATUS)
    d.wait(M0.tWHR)
    d.set_pins(cle=0, io=None)
    d.wait(M0.tCLR)
    d.set_pins(ce_n=1)
    d.wait(M0.tCEH)
    d.set_pins(ce_n=0)
    t_ce = d.t
    d.wait(M0.tREH)
    d.set_pins(re_n=0)
    d.wait(M0.tREA)
    assert d.out is None  # tCEA 100 > tREA 40 after CE# low
    d.wait(t_ce + M0.tCEA - d.t)
    assert d.out == READY | onfi.STATUS_WP_N


def test_step_every_clock_gives_the_same_result_as_step_on_changes() -> None:
    class Ticking:
        """Calls the chip every 5 ns between the driver's pin changes."""

        def __init__(self, chip: NandChip) -> None:
            self.chip, self.t, self.pins = chip, 0.0, None
            self.__dict__.update(geometry=chip.geometry, row_cycles=chip.row_cycles,
                                 column_cycles=chip.column_cycles)

        @property
        def timing_mode(self) -> int:
            return self.chip.timing_mode

        def next_event_ns(self, t: float) -> float | None:
            return self.chip.next_event_ns(t)

        def step(self, t, *pins):
            if self.pins is not None:
                tick = (self.t // 5 + 1) * 5
                while tick < t:
                    self.chip.step(tick, *self.pins)
                    tick += 5
            self.t, self.pins = t, pins
            return self.chip.step(t, *pins)

    chip = NandChip(G, array=FAST)
    d = NandPinDriver(Ticking(chip))  # type: ignore[arg-type]
    d.reset()
    data = pattern(3)
    assert d.program(6, data) == READY | onfi.STATUS_WP_N
    assert d.read(6) == data


# --------------------------------------------------------------------------- protocol errors


def test_a_command_before_the_first_reset_raises() -> None:
    d = NandPinDriver(NandChip(G, array=FAST))
    d.wait(200)
    with pytest.raises(NandProtocolError, match=r"^at 270\.0 ns: command 90h before the first "
                       r"RESET after power-on$"):
        d.read_id()


def test_a_command_while_busy_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_ERASE_1)
    d.latch("address", 1)
    edge = d.latch("command", onfi.CMD_ERASE_2)
    d.wait(M0.tWB)
    with pytest.raises(NandProtocolError) as e:
        d.latch("command", onfi.CMD_READ_ID)
    end = edge + M0.tWB + FAST.t_bers_ns
    assert str(e.value) == (f"at {d.t:.1f} ns: command 90h while busy (BLOCK ERASE until "
                            f"{end:.1f} ns)")


def test_reading_while_busy_without_read_status_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_READ_1)
    d.send_address(0, 0)
    d.latch("command", onfi.CMD_READ_2)
    d.wait(M0.tWB)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: RE# low while busy "
                       r"\(PAGE READ until [0-9.]+ ns\)$"):
        d.read_cycle()


def test_data_before_the_address_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_PROGRAM_1)
    d.latch("address", 0)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: data cycle before the "
                       r"address is complete \(1 of 3 address cycles\)$"):
        d.latch("data", 0)


def test_too_many_address_cycles_raise() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_ERASE_1)
    d.latch("address", 0)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: too many address cycles for "
                       r"BLOCK ERASE: 2 \(1 row\)$"):
        d.latch("address", 0)


def test_a_confirm_without_its_command_raises() -> None:
    _, d = make()
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: command 10h without 80h "
                       r"\(PAGE PROGRAM\)$"):
        d.latch("command", onfi.CMD_PROGRAM_2)


def test_an_early_confirm_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_READ_1)
    d.latch("address", 0)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: PAGE READ confirmed \(30h\) "
                       r"after 1 address cycles, needs 3$"):
        d.latch("command", onfi.CMD_READ_2)


def test_a_command_interrupting_a_sequence_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_PROGRAM_1)
    d.send_address(0, 1)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: command 90h interrupts PAGE "
                       r"PROGRAM \(80h\) after 3 address cycles$"):
        d.latch("command", onfi.CMD_READ_ID)


def test_an_unsupported_command_raises() -> None:
    _, d = make()
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: unsupported command 85h$"):
        d.latch("command", 0x85)


def test_an_address_beyond_the_chip_raises() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_ERASE_1)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: row address 0x20 is beyond "
                       r"the chip \(8 blocks of 4 pages\)$"):
        d.latch("address", 0x20)


def test_a_column_beyond_the_page_raises() -> None:
    _, d = make()
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: column 2112 is beyond the "
                       r"page \(2112 bytes\)$"):
        d.program(0, b"\x00", column=PAGE)


def test_reading_beyond_the_page_raises() -> None:
    _, d = make()
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: data output beyond the page "
                       r"\(column 2112 of 2112\)$"):
        d.read(0, 3, column=PAGE - 2)


def test_re_with_nothing_to_output_raises() -> None:
    _, d = make()
    d.wait(M0.tRR)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: RE# low with nothing to "
                       r"output$"):
        d.read_cycle()


def test_read_id_with_another_address_raises() -> None:
    _, d = make()
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: READ ID address 10h "
                       r"\(00h or 20h\)$"):
        d.read_id(0x10, 1)


def test_bus_contention_is_named() -> None:
    _, d = make()
    d.latch("command", onfi.CMD_READ_STATUS)
    d.read_cycle()
    with pytest.raises(NandProtocolError) as e:
        d.set_pins(io=0x55)
    assert str(e.value) == (f"bus contention at {d.t:.1f} ns: the controller drives IO (0x55) "
                            "while the chip drives it (within tRHZ/tCHZ of the end of its "
                            "output)")
    _, d = make()
    d.latch("command", onfi.CMD_READ_STATUS)
    d.wait(M0.tWHR)
    d.set_pins(cle=0)
    d.wait(M0.tCLR)
    with pytest.raises(NandProtocolError, match=r"^bus contention at [0-9.]+ ns: the controller "
                       r"drives IO \(0x70\) while the chip drives it \(RE# low\)$"):
        d.set_pins(re_n=0)


def test_cle_and_ale_both_high_raise() -> None:
    _, d = make()
    d.set_pins(ale=1)
    d.wait(100)
    d.set_pins(we_n=0)
    d.wait(100)
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: CLE and ALE both high at a "
                       r"WE# rising edge$"):
        d.set_pins(we_n=1)


def test_time_going_back_raises() -> None:
    chip = NandChip(G)
    chip.step(10.0, 1, 0, 0, 1, 1, 1, None)
    with pytest.raises(ValueError, match=r"^time went back from 10\.0 ns to 5\.0 ns$"):
        chip.step(5.0, 1, 0, 0, 1, 1, 1, None)


def test_errors_share_a_base_class() -> None:
    assert issubclass(NandTimingError, NandError) and issubclass(NandProtocolError, NandError)


# --------------------------------------------------------------------------- faults


def test_factory_bad_blocks_carry_00h_at_column_2048_of_page_0_or_1() -> None:
    chip, d = make(bad_blocks={2: 0, 5: 1})
    assert chip.read_page(2 * 4)[G.page_size] == 0
    assert chip.read_page(5 * 4 + 1)[G.page_size] == 0
    assert d.read(2 * 4, 1, column=G.page_size) == b"\x00"
    assert d.read(5 * 4 + 1, 1, column=G.page_size) == b"\x00"
    for block in (0, 1, 3, 4, 6, 7):
        assert chip.read_page(block * 4) == b"\xff" * PAGE
    assert chip.read_page(2 * 4 + 2) != b"\xff" * PAGE  # random contents


def test_factory_bad_blocks_chosen_at_random_are_deterministic_for_a_seed() -> None:
    a = NandChip(G, bad_blocks=[1, 3, 6], seed=4)
    b = NandChip(G, bad_blocks=[1, 3, 6], seed=4)
    assert a.bad_blocks == b.bad_blocks and set(a.bad_blocks) == {1, 3, 6}
    assert set(a.bad_blocks.values()) <= {0, 1}
    assert a.raw() == b.raw()
    for block, page in a.bad_blocks.items():
        assert a.read_page(block * 4 + page)[G.page_size] == 0


def test_program_or_erase_of_a_factory_bad_block_raises() -> None:
    _, d = make(bad_blocks={3: 0})
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: BLOCK ERASE of factory bad "
                       r"block 3$"):
        d.erase(3)
    _, d = make(bad_blocks={3: 0})
    with pytest.raises(NandProtocolError, match=r"^at [0-9.]+ ns: PAGE PROGRAM of factory bad "
                       r"block 3$"):
        d.program(13, b"\x00")
    _, d = make(bad_blocks={3: 0}, allow_bad_block_access=True)
    assert d.erase(3) == READY | onfi.STATUS_WP_N


def test_an_injected_program_failure_reports_fail_and_tears_the_page() -> None:
    chip, d = make(fail_program={6})
    data = bytes(PAGE)
    assert d.program(6, data) == READY | onfi.STATUS_WP_N | onfi.STATUS_FAIL
    page = np.frombuffer(chip.read_page(6), np.uint8)
    assert 0 < np.unpackbits(page).sum() < 8 * PAGE  # some bits programmed, not all
    assert d.program(7, data) == READY | onfi.STATUS_WP_N
    assert chip.stats.program_failures == 1


def test_a_failing_block_fails_every_program_in_it() -> None:
    _, d = make(fail_program_blocks={1})
    assert d.program(4, b"\x00") & onfi.STATUS_FAIL
    assert d.program(7, b"\x00") & onfi.STATUS_FAIL
    assert not d.program(8, b"\x00") & onfi.STATUS_FAIL


def test_an_injected_erase_failure_reports_fail_and_erases_part_of_the_block() -> None:
    chip, d = make(fail_erase={2})
    for page in range(8, 12):
        d.program(page, bytes(PAGE))
    assert d.erase(2) == READY | onfi.STATUS_WP_N | onfi.STATUS_FAIL
    ones = sum(np.unpackbits(np.frombuffer(chip.read_page(p), np.uint8)).sum()
               for p in range(8, 12))
    assert 0 < ones < 4 * 8 * PAGE
    assert chip.stats.erase_failures == 1


def test_read_flips_change_the_output_only() -> None:
    chip, d = make(flip_on_read={4: [0, 8 * 100 + 7]})
    d.program(4, bytes(PAGE))
    out = d.read(4)
    assert out[0] == 0x01 and out[100] == 0x80 and out.count(0) == PAGE - 2
    assert chip.read_page(4) == bytes(PAGE)


def test_read_flips_may_be_a_callable() -> None:
    _, d = make(flip_on_read=lambda page: [8 * page])
    d.program(3, bytes(PAGE))
    assert d.read(3, 4) == b"\x00\x00\x00\x01"  # bit 24: bit 0 of byte 3


def test_flip_bits_is_persistent() -> None:
    chip, d = make()
    chip.flip_bits(9, [3, 8 * G.page_size])
    assert d.read(9, 1) == b"\xf7"
    assert d.read(9, 1, column=G.page_size) == b"\xfe"
    with pytest.raises(ValueError, match=r"^bit 16896 is beyond the page \(2112 bytes\)$"):
        chip.flip_bits(9, [8 * PAGE])


def _start_program(d: NandPinDriver, page: int, data: bytes) -> float:
    d.latch("command", onfi.CMD_PROGRAM_1)
    d.send_address(0, d.row_address(page))
    for b in data:
        d.latch("data", b)
    return d.latch("command", onfi.CMD_PROGRAM_2)


def test_power_cut_during_program_leaves_a_torn_page() -> None:
    pages = []
    for _ in range(2):
        chip, d = make(seed=9)
        edge = _start_program(d, 5, bytes(PAGE))
        chip.power_cut(edge + M0.tWB + FAST.t_prog_ns / 2)
        assert chip.step(d.t + 1e6, 0, 0, 0, 1, 1, 1, None) == (None, 0)
        page = chip.read_page(5)
        zeros = 8 * PAGE - int(np.unpackbits(np.frombuffer(page, np.uint8)).sum())
        assert 0.3 * 8 * PAGE < zeros < 0.7 * 8 * PAGE
        assert chip.stats.torn_pages == 1
        pages.append(page)
    assert pages[0] == pages[1]  # deterministic for the seed


def test_power_cut_after_the_program_keeps_the_page() -> None:
    chip, d = make()
    edge = _start_program(d, 5, bytes(PAGE))
    chip.power_cut(edge + M0.tWB + FAST.t_prog_ns)
    assert chip.read_page(5) == bytes(PAGE) and chip.stats.torn_pages == 0


def test_power_cut_during_erase_leaves_a_partly_erased_block() -> None:
    chip, d = make()
    for page in range(4, 8):
        d.program(page, bytes(PAGE))
    d.latch("command", onfi.CMD_ERASE_1)
    d.latch("address", 4)
    edge = d.latch("command", onfi.CMD_ERASE_2)
    chip.power_cut(edge + M0.tWB + FAST.t_bers_ns / 4)
    ones = sum(np.unpackbits(np.frombuffer(chip.read_page(p), np.uint8)).sum()
               for p in range(4, 8))
    assert 0 < ones < 0.5 * 4 * 8 * PAGE
    assert chip.stats.torn_blocks == 1


def test_power_on_after_a_cut_needs_reset_and_keeps_the_array() -> None:
    chip, d = make()
    d.program(2, b"\x42")
    chip.power_cut(d.t)
    chip.power_on()
    d2 = NandPinDriver(chip, t0=d.t + 1000)
    d2.wait(200)
    with pytest.raises(NandProtocolError, match=r"before the first RESET after power-on$"):
        d2.read_status()
    chip.power_on()
    d3 = NandPinDriver(chip, t0=d2.t + 1000)
    d3.reset()
    assert d3.read(2, 1) == b"\x42"


# --------------------------------------------------------------------------- raw dump


def test_raw_dump_is_every_page_with_its_spare_in_address_order(tmp_path) -> None:
    chip, d = make(bad_blocks={7: 1})
    d.program(1, b"\x01" * PAGE)
    d.program(12, b"\x0c" * G.page_size + b"\xcc" * G.spare_size)
    raw = chip.raw()
    assert len(raw) == G.raw_size == 8 * 4 * 2112
    assert raw[PAGE:2 * PAGE] == b"\x01" * PAGE
    assert raw[12 * PAGE:13 * PAGE] == b"\x0c" * 2048 + b"\xcc" * 64
    assert raw[(7 * 4 + 1) * PAGE + 2048] == 0
    assert raw[:PAGE] == b"\xff" * PAGE
    chip.dump(tmp_path / "nand.bin")
    assert (tmp_path / "nand.bin").read_bytes() == raw


def test_load_starts_from_an_image(tmp_path) -> None:
    chip, d = make()
    d.program(9, pattern(5))
    chip.dump(tmp_path / "a.bin")
    other = NandChip(G, array=FAST)
    other.load(tmp_path / "a.bin")
    assert other.raw() == chip.raw() and set(other.blocks) == {2}
    other.load(chip.raw())
    assert other.read_page(9) == pattern(5)
    assert other.nop == {9: 1}
    with pytest.raises(ValueError, match=r"^image of 100 bytes, the chip holds 67584 \(32 pages "
                       r"of 2112 bytes\)$"):
        other.load(bytes(100))


def test_a_full_size_chip_allocates_only_written_blocks() -> None:
    chip = NandChip(array=FAST)
    assert (chip.row_cycles, chip.column_cycles) == (3, 2)
    d = NandPinDriver(chip)
    d.reset()
    d.program(4095 * 64 + 63, b"\x00")
    assert list(chip.blocks) == [4095]
    assert d.read(4095 * 64 + 63, 2) == b"\x00\xff"


# --------------------------------------------------------------------------- counters


def test_counters_count_operations_and_busy_times() -> None:
    chip, d = make(busy_jitter=0.1, seed=3)
    d.erase(0)
    d.program(0, b"\x00")
    d.program(1, b"\x00")
    d.read(0, 1)
    s = chip.stats
    assert (s.erases, s.programs, s.reads, s.bytes_in) == (1, 2, 1, 2)
    assert 0.9 * FAST.t_prog_ns <= s.max_busy_ns["PAGE PROGRAM"] <= 1.1 * FAST.t_prog_ns
    assert 0.9 * FAST.t_bers_ns <= s.max_busy_ns["BLOCK ERASE"] <= 1.1 * FAST.t_bers_ns
    assert s.status_reads == 3


def test_the_model_is_deterministic_for_a_seed() -> None:
    def run(seed: int) -> bytes:
        chip, d = make(seed=seed, fail_program={2}, bad_blocks=[5], busy_jitter=0.2)
        d.program(2, bytes(PAGE))
        d.program(3, pattern(1))
        return chip.raw() + repr(chip.stats).encode()

    assert run(1) == run(1)
    assert run(1) != run(2)


# --------------------------------------------------------------------------- cocotb adapter
# The cocotb tests below run inside the simulator (this module is also the cocotb test
# module); the pytest test builds a top whose ports are only the NAND pins.

NAND_TOP = """module nand_top(input nand__ce_n, input nand__cle, input nand__ale,
  input nand__we_n, input nand__re_n, input nand__wp_n, input [7:0] nand__io_o,
  input nand__io_oe, input [7:0] nand__io_i, input nand__rb_n);
endmodule
"""


class _CocotbPins:
    """A slow, simple controller in cocotb: every change 100 ns after the previous one."""

    def __init__(self, dut) -> None:
        self.dut = dut
        for name, value in (("ce_n", 1), ("cle", 0), ("ale", 0), ("we_n", 1), ("re_n", 1),
                            ("wp_n", 1), ("io_o", 0), ("io_oe", 0)):
            getattr(dut, f"nand__{name}").value = value

    async def set(self, **pins: int) -> None:
        from cocotb.triggers import Timer

        for name, value in pins.items():
            getattr(self.dut, f"nand__{name}").value = value
        await Timer(100, "ns")

    async def latch(self, cle: int, ale: int, value: int) -> None:
        await self.set(cle=cle, ale=ale, io_o=value, io_oe=1, we_n=0)
        await self.set(we_n=1)

    async def read(self) -> int:
        await self.set(cle=0, ale=0, io_oe=0)
        await self.set(re_n=0)  # sampled 100 ns later: after tREA
        value = int(self.dut.nand__io_i.value)
        await self.set(re_n=1)
        await self.set()  # tRHW 200 ns before the next WE# low
        return value

    async def wait_ready(self) -> None:
        from cocotb.triggers import Timer

        await Timer(300, "ns")
        while not int(self.dut.nand__rb_n.value):
            await Timer(100, "ns")


try:
    import cocotb as _cocotb
except ImportError:  # pragma: no cover - cocotb is part of the sim extra
    _cocotb = None

if _cocotb is not None:

    async def _setup(dut, **kwargs):
        from cocotb.triggers import Timer

        from odoscope.sim.nand_bus import NandModel

        pins = _CocotbPins(dut)
        await Timer(1, "us")  # the previous test's pins settle
        model = NandModel(dut, "nand", NandChip(G, array=FAST), **kwargs)
        await pins.set(ce_n=0)
        return pins, model

    @_cocotb.test()
    async def nand_bus_reset_read_id_and_status(dut) -> None:
        pins, model = await _setup(dut)
        await pins.latch(1, 0, onfi.CMD_RESET)
        await pins.wait_ready()
        await pins.latch(1, 0, onfi.CMD_READ_ID)
        await pins.latch(0, 1, 0x00)
        assert bytes([await pins.read() for _ in range(5)]) == onfi.READ_ID_00
        await pins.latch(1, 0, onfi.CMD_READ_STATUS)
        assert await pins.read() == READY | onfi.STATUS_WP_N
        await pins.set(re_n=0)
        await pins.set(re_n=1)
        await pins.set()
        from cocotb.simtime import get_sim_time
        from cocotb.triggers import Timer

        dut.nand__re_n.value = 0
        await Timer(10, "ns")
        t_fall = get_sim_time("ns") - 10
        # the model wakes by itself at tREA, with no pin change, to drive the status
        assert model.chip.next_event_ns(t_fall + 10) == pytest.approx(t_fall + M0.tREA)
        steps = model.steps
        await Timer(90, "ns")
        assert model.steps == steps + 1
        assert int(dut.nand__io_i.value) == READY | onfi.STATUS_WP_N
        assert model.error is None

    @_cocotb.test(expect_error=NandTimingError)
    async def nand_bus_a_violation_ends_the_test(dut) -> None:
        from cocotb.triggers import Timer

        pins, _ = await _setup(dut)
        await pins.set(cle=1, io_o=onfi.CMD_RESET, io_oe=1, we_n=0)
        await pins.set(we_n=1)
        dut.nand__we_n.value = 0  # 100 ns after the RESET edge: within tWB
        await Timer(10, "ns")
        dut.nand__we_n.value = 1
        await Timer(100, "ns")

    @_cocotb.test()
    async def nand_bus_records_the_chips_message(dut) -> None:
        from cocotb.simtime import get_sim_time
        from cocotb.triggers import Timer

        pins, model = await _setup(dut, fail_test=False)
        await pins.latch(1, 0, onfi.CMD_RESET)
        await pins.wait_ready()
        await pins.latch(1, 0, onfi.CMD_READ_STATUS)
        await pins.set(cle=0, io_oe=0)
        await pins.set(re_n=0)
        dut.nand__io_oe.value = 1
        await Timer(1, "ns")
        t = get_sim_time("ns") - 1
        assert str(model.error) == (f"bus contention at {t:.1f} ns: the controller drives IO "
                                    "(0x70) while the chip drives it (RE# low)")


def test_nand_bus_drives_a_verilog_top_in_icarus() -> None:
    from pathlib import Path

    from odoscope.sim import hdl

    if "icarus" not in hdl.available_simulators():
        pytest.skip("Icarus is not installed")
    runner, build_dir = hdl.build("icarus", NAND_TOP, "nand_top", "nand-bus")
    results = hdl.run(runner, build_dir, "nand_top", "test_sim_nand",
                      Path(__file__).resolve().parent, {})
    text = results.read_text()
    assert text.count("<testcase") == 3 and "<failure" not in text


def test_the_first_step_after_power_on_takes_the_pins_as_they_are() -> None:
    chip = NandChip(G, array=FAST)
    # CE# low and WP# high from the start: no CE# edge (tCS) and no WP# change (tWW)
    assert chip.step(0.0, 0, 0, 0, 1, 1, 1, None) == (None, 1)
    chip.step(10.0, 0, 1, 0, 0, 1, 1, onfi.CMD_RESET)
    assert chip.step(60.0, 0, 1, 0, 1, 1, 1, onfi.CMD_RESET) == (None, 1)
    assert chip.step(60.0 + M0.tWB, 0, 1, 0, 1, 1, 1, onfi.CMD_RESET) == (None, 0)
    assert chip.stats.commands == 1 and chip.reset_seen
