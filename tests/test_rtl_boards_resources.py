"""The logger's board resources: every pin on a real header pin of the board, no pin
used twice (nor by the board's own clock, UART, LED and button), the odometer limits,
and the errors."""

from __future__ import annotations

import pytest

from odoscope.rtl.boards.resources import BOARDS, NAND_CONTROL, board, logger_resources

BOARD_OWN = {"icebreaker": ("clk12", "led", "button"), "ulx3s": ("clk25", "led", "button")}


def fpga_pins(b, n):
    """(resource path, FPGA pin) of every logger pin and of the board's own ones used."""
    platform = b.platform_instance()
    platform.add_resources(logger_resources(b, n))
    out = []

    def walk(res, path, number):
        for io in res.ios:
            if hasattr(io, "ios"):
                walk(io, (*path, io.name), number)
            else:
                for pin in io.map_names(platform._conn_pins, res):
                    out.append(((*path, number), pin))

    for (name, number), res in platform.resources.items():
        if name in {"odometer", "nand", "imu_uart", "host_uart"} or (
                name in BOARD_OWN[b.name] and number == 0):
            walk(res, (name,), number)
    return out


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_every_pin_once_on_the_board(name):
    b = board(name)
    pins = fpga_pins(b, b.max_odometers)
    used = [pin for _, pin in pins]
    assert len(used) == len(set(used)), sorted(p for p in used if used.count(p) > 1)
    expected = 2 * b.max_odometers + 8 + len(NAND_CONTROL) + 2 + 2 + 1 + 1 + 1
    assert len(used) == expected


def test_icebreaker_uses_pmod_signal_pins_only():
    b = board("icebreaker")
    specs = [*b.nand_io_pins, *b.nand_control_pins, *b.imu_pins,
             *(p for pair in b.odometer_pins for p in pair)]
    for spec in specs:
        assert spec.split(":")[1] in {"1", "2", "3", "4", "7", "8", "9", "10"}, spec


def test_ulx3s_odometers_on_pairs_nand_on_its_own_pairs():
    b = board("ulx3s")
    for i, (a, bb) in enumerate(b.odometer_pins):
        assert a == f"gpio_0:{9 + i}+" and bb == f"gpio_0:{9 + i}-"
    assert b.nand_io_pins[0] == "gpio_0:0+" and b.nand_io_pins[7] == "gpio_0:3-"


def test_host_uart_is_the_boards_usb_uart():
    for b in BOARDS.values():
        platform = b.platform_instance()
        platform.add_resources(logger_resources(b, 1))
        own = platform.lookup("uart", 0)
        host = platform.lookup("host_uart", 0)
        assert [(s.name, s.ios[0].names) for s in host.ios] == [
            (s.name, s.ios[0].names) for s in own.ios if s.name in ("rx", "tx")]


def test_odometer_limits(refused):
    refused(lambda: logger_resources(board("icebreaker"), 4),
            "icebreaker carries 1 to 3 odometers, not 4")
    refused(lambda: logger_resources(board("ulx3s"), 0),
            "ulx3s carries 1 to 16 odometers, not 0")
    refused(lambda: logger_resources(board("ulx3s"), True),
            "ulx3s carries 1 to 16 odometers, not True")


def test_unknown_board(refused):
    refused(lambda: board("arty"), "unknown board 'arty': choose one of icebreaker, ulx3s")


def test_inputs_pulled_up_outputs_not():
    for b in BOARDS.values():
        res = {(r.name, r.number): r for r in logger_resources(b, 1)}
        for sub in res[("odometer", 0)].ios:
            assert dict(sub.attrs.items()).items() >= b.pullup_attrs.items()
        nand = {s.name: dict(s.attrs.items()) for s in res[("nand", 0)].ios}
        assert nand["rb_n"].items() >= b.pullup_attrs.items()
        for name in ("ce_n", "we_n", "io"):
            assert not nand[name].keys() & b.pullup_attrs.keys()
