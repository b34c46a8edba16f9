"""The logger's pins on each supported board: the one place they are declared.

Each board is an ``amaranth-boards`` platform plus the logger's resources on its
expansion headers (:func:`logger_resources`): ``odometer`` *i* (``a``, ``b``: the
encoder's quadrature pair, pulled up), ``nand`` 0 (``io`` 8 bits, ``ce_n``, ``cle``,
``ale``, ``we_n``, ``re_n``, ``wp_n``, ``rb_n``; the ``_n`` pins are carried as the levels
the logger drives, not inverted here; ``rb_n`` is open drain on the chip and pulled up),
``imu_uart`` 0 (``rx``, ``tx``: the MTi-30's UART, 3.3 V), and ``host_uart`` 0: the
``rx`` and ``tx`` of the board's own USB UART (``uart`` 0 of the platform), the host's
command line. The status LED is the board's ``led`` 0, the reset button its ``button``
0.

constraints/ holds the pin maps these resources give (``python -m
odoscope.rtl.boards.constraints`` writes them; a test fails when they disagree).

Ref: docs/boards.md (pin tables, wiring); iCEBreaker V1.0e schematic (PMOD pinout);
     ULX3S v3.1.7 schematic (J1/J2 GPIO header, GP/GN pairs).
"""

from __future__ import annotations

from dataclasses import dataclass

from amaranth.build import Attrs, Pins, Resource, Subsignal
from amaranth_boards.icebreaker import ICEBreakerPlatform
from amaranth_boards.ulx3s import ULX3S_85F_Platform

__all__ = ["BOARDS", "Board", "board", "logger_resources"]

#: The NAND control pins in the order they take header pins.
NAND_CONTROL = ("ce_n", "cle", "ale", "we_n", "re_n", "wp_n", "rb_n")


@dataclass(frozen=True)
class Board:
    """A supported board: its ``name`` (``make bitstream BOARD=<name>``), the
    ``amaranth-boards`` platform class, the FPGA ``family`` (``"ice40"`` or ``"ecp5"``),
    the oscillator resource ``clock`` and its frequency ``clock_in_hz``, the logger's
    target clock ``clock_hz`` (the PLL comes as close as it can), its
    ``default_odometers`` and the most its headers carry (``max_odometers``), the
    connector the logger's pins are on, the IO attributes of every logger pin
    (``io_attrs``) and of the pulled-up inputs (``pullup_attrs``), and what the
    bitstream file is called (``bitstream``, a suffix)."""

    name: str
    platform: type
    family: str
    clock: str
    clock_in_hz: int
    clock_hz: int
    default_odometers: int
    max_odometers: int
    io_attrs: dict
    pullup_attrs: dict
    bitstream: str
    odometer_pins: tuple[tuple[str, str], ...]  # (a, b) header pins per odometer
    nand_io_pins: tuple[str, ...]  # io[0..7]
    nand_control_pins: tuple[str, ...]  # NAND_CONTROL order
    imu_pins: tuple[str, str]  # (rx, tx): rx is the FPGA's input (the MTi's TX)

    def platform_instance(self):
        """A fresh platform object (amaranth platforms hold per-build state)."""
        return self.platform()


def _pmod(connector: int, pins: str) -> tuple[str, ...]:
    return tuple(f"pmod_{connector}:{p}" for p in pins.split())


# iCEBreaker: PMOD1A (pmod 0) the NAND data bus, PMOD1B (pmod 1) the NAND control pins,
# PMOD2 (pmod 2; the break-off LED/button board removed) the encoders and the IMU.
_ICEBREAKER = Board(
    name="icebreaker", platform=ICEBreakerPlatform, family="ice40", clock="clk12",
    clock_in_hz=12_000_000, clock_hz=24_000_000, default_odometers=3, max_odometers=3,
    io_attrs={"IO_STANDARD": "SB_LVCMOS"}, pullup_attrs={"PULLUP": 1}, bitstream=".bin",
    odometer_pins=tuple(zip(_pmod(2, "1 3 7"), _pmod(2, "2 4 8"), strict=True)),
    nand_io_pins=_pmod(0, "1 2 3 4 7 8 9 10"),
    nand_control_pins=_pmod(1, "1 2 3 4 7 8 9"),
    imu_pins=_pmod(2, "9 10"),
)

# ULX3S: the J1/J2 header's GP/GN pairs (amaranth-boards connector "gpio" 0, pins "k+"
# and "k-"): pairs 0..3 the NAND data bus, 4..7 the NAND control pins, 8 the IMU, 9..24
# one odometer each (a on GPk, b on GNk).
_ULX3S = Board(
    name="ulx3s", platform=ULX3S_85F_Platform, family="ecp5", clock="clk25",
    clock_in_hz=25_000_000, clock_hz=40_000_000, default_odometers=8, max_odometers=16,
    io_attrs={"IO_TYPE": "LVCMOS33"}, pullup_attrs={"PULLMODE": "UP"}, bitstream=".bit",
    odometer_pins=tuple((f"gpio_0:{k}+", f"gpio_0:{k}-") for k in range(9, 25)),
    nand_io_pins=tuple(f"gpio_0:{k}{s}" for k in range(4) for s in "+-"),
    nand_control_pins=tuple(f"gpio_0:{k}{s}" for k in range(4, 8) for s in "+-")[:7],
    imu_pins=("gpio_0:8+", "gpio_0:8-"),
)

#: The supported boards by name.
BOARDS: dict[str, Board] = {b.name: b for b in (_ICEBREAKER, _ULX3S)}


def board(name: str) -> Board:
    """The board called ``name``; ValueError naming the supported boards otherwise."""
    if name not in BOARDS:
        raise ValueError(f"unknown board {name!r}: choose one of {', '.join(BOARDS)}")
    return BOARDS[name]


def _conn(spec: str) -> tuple[str, int]:
    """``"pmod_2:1"`` -> ``("pmod", 2)``: the connector of a header pin."""
    name, number = spec.split(":")[0].rsplit("_", 1)
    return name, int(number)


def _pin(spec: str, direction: str) -> Pins:
    return Pins(spec.split(":")[1], dir=direction, conn=_conn(spec))


def logger_resources(b: Board, n_odometers: int) -> list[Resource]:
    """The logger's resources on board ``b`` with ``n_odometers`` encoders (1 ..
    ``b.max_odometers``; ValueError otherwise)."""
    if isinstance(n_odometers, bool) or not isinstance(n_odometers, int) or not (
            1 <= n_odometers <= b.max_odometers):
        raise ValueError(f"{b.name} carries 1 to {b.max_odometers} odometers, "
                         f"not {n_odometers!r}")
    io, pullup = Attrs(**b.io_attrs), Attrs(**b.io_attrs, **b.pullup_attrs)
    resources = [
        Resource("odometer", i, Subsignal("a", _pin(a, "i"), pullup),
                 Subsignal("b", _pin(bb, "i"), pullup))
        for i, (a, bb) in enumerate(b.odometer_pins[:n_odometers])
    ]
    if len({_conn(p) for p in b.nand_io_pins}) != 1:
        raise ValueError(f"{b.name}: the NAND data bus must be on one connector")
    nand_io = Pins(" ".join(p.split(":")[1] for p in b.nand_io_pins), dir="io",
                   conn=_conn(b.nand_io_pins[0]))
    control = [
        Subsignal(name, _pin(pin, "i" if name == "rb_n" else "o"),
                  pullup if name == "rb_n" else io)
        for name, pin in zip(NAND_CONTROL, b.nand_control_pins, strict=True)
    ]
    resources.append(Resource("nand", 0, Subsignal("io", nand_io, io), *control))
    rx, tx = b.imu_pins
    resources.append(Resource("imu_uart", 0, Subsignal("rx", _pin(rx, "i"), pullup),
                              Subsignal("tx", _pin(tx, "o"), io)))
    # The board's USB UART, its rx and tx only (the ULX3S one also has rts and dtr).
    uart = next(r for r in b.platform.resources if (r.name, r.number) == ("uart", 0))
    resources.append(Resource("host_uart", 0,
                              *(s for s in uart.ios if s.name in ("rx", "tx")),
                              Attrs(**dict(uart.attrs.items()))))
    return resources
