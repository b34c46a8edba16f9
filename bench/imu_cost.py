"""Benchmark: logic cost of the IMU receiver on iCE40, from a Yosys ``synth_ice40`` run.

Prints a markdown table (LUT4, flip-flops, ``SB_CARRY``, ``SB_RAM40_4K``) of
:class:`~odoscope.rtl.imu_receiver.ImuReceiver` at 50 MHz and 460800 baud, and of its
parts on their own: the Xbus parser, the configurator, the UART receiver and
transmitter. Same flow, table and command line as bench/gateware_cost.py (its
:func:`run_bench`: ``--only STEM ...``, ``--json``): the Verilog from Amaranth's
backend, YoWASP Yosys run by bench/yosys_run.py in build/bench/.
"""

from __future__ import annotations

from amaranth.back import verilog
from gateware_cost import Design, run_bench

from odoscope.rtl.imu_configurator import ImuConfigurator
from odoscope.rtl.imu_receiver import ImuReceiver
from odoscope.rtl.uart_rx import UartRx
from odoscope.rtl.uart_tx import UartTx
from odoscope.rtl.xbus_parser import XbusParser

COMMAND = ".venv/bin/python bench/imu_cost.py"
CLOCK_HZ = 50_000_000


def designs() -> list[Design]:
    def convert(make, top: str):
        return lambda: verilog.convert(make(), name=top, emit_src=False)

    return [
        Design("ImuReceiver(50 MHz, 460800 baud)", "imu_receiver", "imu_receiver",
               convert(lambda: ImuReceiver(CLOCK_HZ), "imu_receiver")),
        Design("XbusParser()", "imu_xbus_parser", "xbus_parser",
               convert(XbusParser, "xbus_parser")),
        Design("ImuConfigurator(50 MHz)", "imu_configurator", "imu_configurator",
               convert(lambda: ImuConfigurator(CLOCK_HZ), "imu_configurator")),
        Design("UartRx(16)", "imu_uart_rx", "uart_rx", convert(UartRx, "uart_rx")),
        Design("UartTx(16)", "imu_uart_tx", "uart_tx", convert(UartTx, "uart_tx")),
    ]


def main(argv: list[str] | None = None) -> int:
    return run_bench("imu_cost", COMMAND, __doc__.splitlines()[0], designs(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
