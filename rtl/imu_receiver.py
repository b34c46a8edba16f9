"""The IMU receiver: UART, Xbus parser and configurator for an Xsens MTi-30.

Blocks (docs/imu.md): :class:`~odoscope.rtl.uart_rx.UartRx` and
:class:`~odoscope.rtl.uart_tx.UartTx` at the baud the configurator chooses (the target,
the baud of the last configuration or the factory baud, 115200, while it searches for
the IMU; the configured baud after), from divisors computed at elaboration for every
baud of the build's ``bauds``: those of :data:`odoscope.host.protocol.IMU_BAUDS` with a
UART divisor at ``clock_hz`` (:func:`reachable_imu_bauds`; the factory baud and the
``baud`` parameter must be among them);
:class:`~odoscope.rtl.xbus_parser.XbusParser`; an idle-gap detector (no character for
``gap_bits`` bit times: the parser's ``gap``, which ends a cut message as truncated);
:class:`~odoscope.rtl.imu_configurator.ImuConfigurator`.

Ports:

- ``rx`` (from the IMU's TX, asynchronous), ``tx`` (to the IMU's RX, idle high);
- ``control``: ``In(ImuControlSignature())``: ``baud`` (the target baud, one of
  ``bauds``; 0 or another value, an unreachable baud of IMU_BAUDS too, selects the
  ``baud`` parameter), taken when a
  configuration sequence starts, and ``configure`` (strobe: run the configuration
  sequence again, at the target then in use);
- ``samples``: ``Out(stream.Signature(imu_struct()))``: one beat (``valid`` for one
  clock; the sampling core always takes it) per valid MTData2 that carries EulerAngles:
  roll, pitch, yaw (raw float32 bits) and ``counter``, the PacketCounter (0 if the
  message had none). The payload holds between beats and only a complete valid message
  changes it;
- ``status``: ``Out(ImuStatusSignature())``: ``configured``, ``no_answer``, ``baud``
  (the baud the IMU is configured at, 0 when not configured), ``sample`` (high with
  each ``samples`` beat), the saturating counters (``samples`` counts the beats) and
  the last SampleTimeFine and StatusWord.
"""

from __future__ import annotations

from amaranth.hdl import Const, Module, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out

from odoscope.host import xbus
from odoscope.host.protocol import IMU_BAUDS

from .core_interface import check_int
from .imu_configurator import ImuConfigurator
from .imu_interface import STATUS_COUNTERS, ImuControlSignature, ImuStatusSignature
from .layout import imu_struct
from .uart_rx import UartRx, divisor_for
from .uart_tx import UartTx
from .xbus_parser import XbusParser

__all__ = ["ImuReceiver", "check_imu_bauds", "reachable_imu_bauds"]


def reachable_imu_bauds(clock_hz: int) -> tuple[int, ...]:
    """The bauds of IMU_BAUDS (in its order) that have a UART divisor at ``clock_hz``
    (:func:`~odoscope.rtl.uart_rx.divisor_for`: at least 4, within 2 %): at 50 MHz all
    four, at 921.6 kHz 115200 and 230400. ValueError for a bad ``clock_hz``."""
    check_int("clock_hz", clock_hz, 1, 10**10)
    bauds = []
    for baud in IMU_BAUDS:
        try:
            divisor_for(clock_hz, baud)
        except ValueError:
            continue
        bauds.append(baud)
    return tuple(bauds)


def check_imu_bauds(clock_hz: int, baud: int, bauds=None) -> tuple[int, ...]:
    """The IMU bauds of a build at ``clock_hz`` whose target from power-up is ``baud``:
    ``bauds`` (default :func:`reachable_imu_bauds`), sorted. ValueError when the factory
    baud 115200 (the configurator searches at it) or ``baud`` is not among them
    (``"the factory IMU baud 115200 has no UART divisor at 500000 Hz (at least 4, within
    2 %)"``, ``"IMU baud 460800 has no UART divisor at 921600 Hz (at least 4, within 2 %);
    reachable: 115200, 230400"``), when ``bauds`` holds a baud not in IMU_BAUDS or one
    without a divisor, or when ``baud`` is not in IMU_BAUDS."""
    check_int("clock_hz", clock_hz, 1, 10**10)
    if isinstance(baud, bool) or baud not in IMU_BAUDS:
        raise ValueError(f"baud must be one of {', '.join(str(b) for b in IMU_BAUDS)}, "
                         f"not {baud!r}")
    reachable = reachable_imu_bauds(clock_hz)
    rule = "(at least 4, within 2 %)"
    if xbus.FACTORY_BAUD not in reachable:
        raise ValueError(f"the factory IMU baud {xbus.FACTORY_BAUD} has no UART divisor at "
                         f"{clock_hz} Hz {rule}")
    if bauds is None:
        bauds = reachable
    try:
        given = tuple(bauds)
    except TypeError:
        given = ()
    if (not given or len(set(given)) != len(given)
            or any(isinstance(b, bool) or b not in IMU_BAUDS for b in given)):
        raise ValueError(f"bauds must be distinct bauds of "
                         f"{', '.join(str(b) for b in IMU_BAUDS)}, not {bauds!r}")
    for b in (*given, xbus.FACTORY_BAUD, baud):
        if b not in reachable:
            raise ValueError(f"IMU baud {b} has no UART divisor at {clock_hz} Hz {rule}; "
                             f"reachable: {', '.join(str(r) for r in reachable)}")
        if b not in given:
            raise ValueError(f"bauds must hold the factory baud {xbus.FACTORY_BAUD} and "
                             f"the baud {baud}, not {bauds!r}")
    return tuple(sorted(given))


class ImuReceiver(wiring.Component):
    """The IMU capture path (module docstring).

    Parameters: ``clock_hz``; ``baud`` (the target when ``control.baud`` is not one of
    ``bauds``, default 460800); ``bauds`` (the bauds ``control.baud`` can select, each
    with a divisor at ``clock_hz``, holding the factory baud and ``baud``; None: all of
    IMU_BAUDS that have one, :func:`reachable_imu_bauds`; checked by
    :func:`check_imu_bauds`); ``configure_at_start``
    (run the configuration sequence after reset); ``rate_hz`` (MTData2 rate asked for,
    default 400); ``max_len`` (parser limit); ``gap_bits`` (idle bit times that end a
    message, 2..255, default 20); ``retries``, ``ack_timeout_us``, ``boot_timeout_us``
    (configurator); ``divisor_width`` (3..32, default 16).
    """

    def __init__(self, clock_hz: int, *, baud: int = 460800, bauds=None,
                 configure_at_start: bool = True,
                 rate_hz: int = 400, max_len: int = xbus.DEFAULT_MAX_LEN, gap_bits: int = 20,
                 retries: int = 3, ack_timeout_us: int = 100_000,
                 boot_timeout_us: int = 1_000_000, divisor_width: int = 16) -> None:
        self.clock_hz = check_int("clock_hz", clock_hz, 1, 10**10)
        #: The IMU bauds of this build: those control.baud can select (sorted).
        self.bauds = check_imu_bauds(clock_hz, baud, bauds)
        self.baud = baud
        self.gap_bits = check_int("gap_bits", gap_bits, 2, 255)
        self.divisor_width = check_int("divisor_width", divisor_width, 3, 32)
        self.configurator = ImuConfigurator(
            clock_hz, rate_hz=rate_hz, retries=retries,
            ack_timeout_us=ack_timeout_us, boot_timeout_us=boot_timeout_us,
            start_at_reset=configure_at_start)
        self.parser = XbusParser(max_len=max_len)
        #: The divisor of each baud of ``bauds``.
        self.divisors = {b: divisor_for(clock_hz, b) for b in self.bauds}
        for b, value in self.divisors.items():
            if value >= 2**divisor_width:
                raise ValueError(f"the {b} baud divisor {value} does not fit in "
                                 f"divisor_width={divisor_width} bits")
        super().__init__({
            "rx": In(1, init=1),
            "tx": Out(1, init=1),
            "control": In(ImuControlSignature()),
            "samples": Out(stream.Signature(imu_struct())),
            "status": Out(ImuStatusSignature()),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.uart_rx = uart_rx = UartRx(self.divisor_width)
        m.submodules.uart_tx = uart_tx = UartTx(self.divisor_width)
        m.submodules.parser = parser = self.parser
        m.submodules.configurator = cfg = self.configurator

        # the target's index in IMU_BAUDS (only the build's bauds can be selected); the
        # divisor of the configurator's line baud
        m.d.comb += cfg.target.eq(IMU_BAUDS.index(self.baud))
        with m.Switch(self.control.baud):
            for k, baud in enumerate(IMU_BAUDS):
                if baud in self.bauds:
                    with m.Case(baud):
                        m.d.comb += cfg.target.eq(k)
        # The line is the target, the last configuration's baud (a former target) or the
        # factory baud: always one of the build's bauds. The index of an unreachable baud
        # is never selected; it gets the factory divisor, so the UARTs never run at a
        # divisor the clock cannot make.
        divisor = Signal(self.divisor_width)
        with m.Switch(cfg.line):
            for k, baud in enumerate(IMU_BAUDS):
                with m.Case(k):
                    m.d.comb += divisor.eq(self.divisors.get(
                        baud, self.divisors[xbus.FACTORY_BAUD]))
        m.d.comb += [
            uart_rx.divisor.eq(divisor), uart_tx.divisor.eq(divisor),
            uart_rx.rx.eq(self.rx), self.tx.eq(uart_tx.tx),
            cfg.mid.eq(parser.mid), cfg.mid_valid.eq(parser.mid_valid),
            cfg.start.eq(self.control.configure),
        ]
        wiring.connect(m, uart_rx.data, parser.bytes)
        wiring.connect(m, cfg.tx, uart_tx.data)

        # Idle gap: gap_bits bit times without a character; one strobe per idle period.
        prescale = Signal(self.divisor_width)
        idle_bits = Signal(range(self.gap_bits + 1))
        fired = Signal()
        gap = Signal()
        m.d.sync += gap.eq(0)
        with m.If(uart_rx.busy | uart_rx.data.valid):
            m.d.sync += [prescale.eq(0), idle_bits.eq(0), fired.eq(0)]
        with m.Elif(~fired):
            m.d.sync += prescale.eq(prescale + 1)
            with m.If(prescale >= divisor - 1):
                m.d.sync += [prescale.eq(0), idle_bits.eq(idle_bits + 1)]
                with m.If(idle_bits == self.gap_bits - 1):
                    m.d.sync += [fired.eq(1), gap.eq(1)]
        m.d.comb += parser.gap.eq(gap)

        # Samples: latched only from a complete valid MTData2 with Euler angles.
        imu = parser.imu
        sample = parser.imu_valid & imu.has_euler  # a beat in the next clock
        m.d.sync += self.samples.valid.eq(0)
        m.d.comb += self.status.sample.eq(self.samples.valid)
        with m.If(sample):
            m.d.sync += [self.samples.payload.roll.eq(imu.roll_bits),
                         self.samples.payload.pitch.eq(imu.pitch_bits),
                         self.samples.payload.yaw.eq(imu.yaw_bits),
                         self.samples.payload.counter.eq(imu.packet_counter),
                         self.samples.valid.eq(1)]
        with m.If(parser.imu_valid & imu.has_sample_time_fine):
            m.d.sync += self.status.last_sample_time_fine.eq(imu.sample_time_fine)
        with m.If(parser.imu_valid & imu.has_status_word):
            m.d.sync += self.status.last_status_word.eq(imu.status_word)

        # Status.
        m.d.comb += [self.status.configured.eq(cfg.configured),
                     self.status.no_answer.eq(cfg.no_answer)]
        with m.If(cfg.configured):
            with m.Switch(cfg.baud):
                for k, baud in enumerate(IMU_BAUDS):
                    with m.Case(k):
                        m.d.comb += self.status.baud.eq(baud)
        events = {"messages": parser.message, "samples": sample,
                  "bad_checksum": parser.bad_checksum,
                  "framing_errors": uart_rx.framing_error, "overruns": uart_rx.overrun,
                  "unknown": parser.unknown, "truncated": parser.truncated,
                  "oversized": parser.oversized}
        for name, width in STATUS_COUNTERS.items():
            counter = getattr(self.status, name)
            with m.If(events[name] & (counter != Const(2**width - 1, width))):
                m.d.sync += counter.eq(counter + 1)
        return m
