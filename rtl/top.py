"""The logger's board-independent top level (Verilog top ``odoscope_top``).

::

    odo_a/b ----------------> Recorder (core, page writer, NAND controller) <--> nand_*
    imu_rx/tx <-> ImuReceiver --samples--^   ^ control   | status, nand info
                       ^ control | status    |           v
    uart_rx --> UartRx --> CommandLink ------+---- flash access (erase, page read-out)
    uart_tx <-- UartTx <--/     |
                                +--> status_led (blink pattern of the logger's state)

One clock domain (``clk``, synchronous ``rst``). The pins have flat names (no ``__``):
``odo_a``/``odo_b`` (one bit per odometer), ``imu_rx``/``imu_tx`` (the MTi's UART),
``uart_rx``/``uart_tx`` (the host's command line, 8N1 at ``link_baud``), the NAND pins
``nand_*`` (the :class:`~odoscope.rtl.nand_interface.NandPins` signature, the IO bus split
into ``nand_io_o``, ``nand_io_oe`` and ``nand_io_i``: the tristate buffer is the board's),
and ``status_led`` (high: on). Every input pin is asynchronous; each is synchronised in
the block that takes it.

Options (checked here): ``n_odometers``, ``clock_hz``, ``timing_mode`` (the fastest ONFI
timing mode the build supports), ``link_baud``, ``imu_baud`` (the MTi's target baud from
power-up, one of :data:`odoscope.host.protocol.IMU_BAUDS`: the IMU_BAUD register's reset),
``firmware_id`` (IDENTITY and every session header), ``autostart`` (the logger arms
itself once after the flash scan with the configuration registers' reset values, no
command needed; the command link works as usual, STOP ends that session),
``led_slot_cycles`` (clocks per LED pattern slot, default ``clock_hz // 16``), and more
options for the parts: ``recorder`` (keyword arguments of
:class:`~odoscope.rtl.recorder.Recorder`), ``imu`` (of
:class:`~odoscope.rtl.imu_receiver.ImuReceiver`), ``link`` (of
:class:`~odoscope.rtl.command_link.CommandLink`).

Status LED: a 16-slot pattern, repeated (:data:`LED_PATTERNS`, bit k = slot k; one slot
is ``led_slot_cycles`` clocks, 1/16 s by default), chosen in this order:

1. ``logging``: a session is armed or finishing: on, off in the last two slots;
2. ``error``: the NAND start-up failed, the flash is full, or the IMU did not answer its
   configuration: 8 Hz flicker (every other slot);
3. ``busy``: the flash scan or an erase-all runs: 1 Hz, half on;
4. ``idle``: ready to arm: one slot on per period.

docs/top.md describes the pins, the options, the LED and how to run the logger from the
host.

Ref: docs/top.md (this top); docs/protocol.md (the command link); docs/nand.md,
     docs/imu.md, docs/link.md (the parts).
"""

from __future__ import annotations

from amaranth.back import verilog
from amaranth.hdl import Module, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from odoscope.host.protocol import IMU_BAUDS

from .command_link import CommandLink
from .core_interface import MAX_ODOMETERS, check_int
from .imu_receiver import ImuReceiver, check_imu_bauds
from .recorder import Recorder
from .uart_rx import UartRx, divisor_for
from .uart_tx import UartTx

__all__ = ["LED_PATTERNS", "LED_SLOTS", "Top", "top_verilog"]

#: Slots of one LED pattern period.
LED_SLOTS = 16
#: The LED pattern of each state: bit k is the LED in slot k (see the module docstring).
LED_PATTERNS = {
    "logging": 0x3FFF,
    "error": 0x5555,
    "busy": 0x00FF,
    "idle": 0x0001,
}
#: The pins: name -> (direction, width or None for ``n_odometers``).
PINS = {
    "odo_a": ("input", None), "odo_b": ("input", None),
    "imu_rx": ("input", 1), "imu_tx": ("output", 1),
    "uart_rx": ("input", 1), "uart_tx": ("output", 1),
    "nand_ce_n": ("output", 1), "nand_cle": ("output", 1), "nand_ale": ("output", 1),
    "nand_we_n": ("output", 1), "nand_re_n": ("output", 1), "nand_wp_n": ("output", 1),
    "nand_io_o": ("output", 8), "nand_io_oe": ("output", 1), "nand_io_i": ("input", 8),
    "nand_rb_n": ("input", 1),
    "status_led": ("output", 1),
}
#: NandPins members and their idle levels.
_NAND_OUT = {"ce_n": 1, "cle": 0, "ale": 0, "we_n": 1, "re_n": 1, "wp_n": 0, "io_o": 0,
             "io_oe": 0}
#: The recorder's parameters the command link must share (its signatures' widths), with
#: the recorder's defaults.
_SHARED = {"short_width": 20, "filter_width": 8, "timeout_width": 24, "error_width": 16,
           "max_blocks": 4096}
_OWN = {"recorder": ("n_odometers", "clock_hz", "max_timing_mode"),
        "imu": ("clock_hz", "baud", "bauds"),
        "link": ("n_odometers", "clock_hz", "firmware_id", "link_baud", "imu_baud",
                 "imu_bauds", *_SHARED)}


def _options(name: str, options: dict | None) -> dict:
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"{name} options must be a dict, not {options!r}")
    for key in _OWN[name]:
        if key in options:
            raise ValueError(f"{name} options must not set {key}: it is a parameter of "
                             f"the top")
    return dict(options)


class Top(wiring.Component):
    """The logger (module docstring). Parameters: ``n_odometers`` (1..16), ``clock_hz``
    (0.5 MHz .. 250 MHz), ``timing_mode`` (0..5), ``link_baud`` (a divisor of at least 4
    within 2 %: :func:`~odoscope.rtl.uart_rx.divisor_for`), ``imu_baud`` (one of
    IMU_BAUDS with a UART divisor at ``clock_hz``, as the factory baud 115200 must have:
    :func:`~odoscope.rtl.imu_receiver.check_imu_bauds`), ``firmware_id`` (u32),
    ``autostart`` (bool), ``led_slot_cycles`` (1..2**32-1, default ``clock_hz // 16``),
    ``recorder``, ``imu``, ``link`` (dicts of the parts' further keyword arguments; the
    top's own parameters are refused there).

    Ports: see :data:`PINS` (``odo_a``/``odo_b`` are ``n_odometers`` wide)."""

    def __init__(self, n_odometers: int = 3, *, clock_hz: int = 50_000_000,
                 timing_mode: int = 0, link_baud: int = 921600, imu_baud: int = 460800,
                 firmware_id: int = 0, autostart: bool = False,
                 led_slot_cycles: int | None = None, recorder: dict | None = None,
                 imu: dict | None = None, link: dict | None = None) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.clock_hz = check_int("clock_hz", clock_hz, 500_000, 250_000_000)
        self.timing_mode = check_int("timing_mode", timing_mode, 0, 5)
        self.link_baud = check_int("link_baud", link_baud, 1200, 50_000_000)
        if isinstance(imu_baud, bool) or imu_baud not in IMU_BAUDS:
            raise ValueError(f"imu_baud must be one of "
                             f"{', '.join(str(b) for b in IMU_BAUDS)}, not {imu_baud!r}")
        self.imu_baud = imu_baud
        self.firmware_id = check_int("firmware_id", firmware_id, 0, 2**32 - 1)
        if not isinstance(autostart, bool):
            raise ValueError(f"autostart must be True or False, not {autostart!r}")
        self.autostart = autostart
        self.led_slot_cycles = check_int(
            "led_slot_cycles", clock_hz // LED_SLOTS if led_slot_cycles is None
            else led_slot_cycles, 1, 2**32 - 1)
        self.link_divisor = divisor_for(clock_hz, link_baud)
        #: The IMU bauds of the build: those of IMU_BAUDS the clock reaches, the IMU_BAUD
        #: register's choices (docs/top.md, "Options").
        self.imu_bauds = check_imu_bauds(clock_hz, imu_baud)
        recorder_options = _options("recorder", recorder)
        imu_options = _options("imu", imu)
        self.recorder = Recorder(n_odometers, clock_hz=clock_hz, max_timing_mode=timing_mode,
                                 **recorder_options)
        self.imu = ImuReceiver(clock_hz, baud=imu_baud, bauds=self.imu_bauds, **imu_options)
        shared = {k: recorder_options.get(k, v) for k, v in _SHARED.items()}
        self.link = CommandLink(n_odometers, clock_hz=clock_hz, firmware_id=firmware_id,
                                link_baud=link_baud, imu_baud=imu_baud,
                                imu_bauds=self.imu_bauds, **shared,
                                **_options("link", link))
        self.divisor_width = max(self.link_divisor.bit_length(), 3)
        n = n_odometers
        members = {}
        for name, (direction, width) in PINS.items():
            flow = In if direction == "input" else Out
            init = 1 if name in ("imu_rx", "imu_tx", "uart_rx", "uart_tx") else 0
            if name.startswith("nand_") and name[5:] in _NAND_OUT:
                init = _NAND_OUT[name[5:]]
            members[name] = flow(n if width is None else width, init=init)
        super().__init__(members)

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.recorder = rec = self.recorder
        m.submodules.imu_receiver = imu = self.imu
        m.submodules.command_link = link = self.link
        m.submodules.line_rx = uart_rx = UartRx(self.divisor_width)
        m.submodules.line_tx = uart_tx = UartTx(self.divisor_width)

        # pins
        m.d.comb += [
            rec.enc_a.eq(self.odo_a), rec.enc_b.eq(self.odo_b),
            imu.rx.eq(self.imu_rx), self.imu_tx.eq(imu.tx),
            uart_rx.rx.eq(self.uart_rx), self.uart_tx.eq(uart_tx.tx),
            uart_rx.divisor.eq(self.link_divisor), uart_tx.divisor.eq(self.link_divisor),
            rec.nand.io_i.eq(self.nand_io_i), rec.nand.rb_n.eq(self.nand_rb_n),
        ]
        for name in _NAND_OUT:
            m.d.comb += getattr(self, f"nand_{name}").eq(getattr(rec.nand, name))

        wiring.connect(m, imu.samples, rec.imu)
        self._connect_link(m, link, rec, imu, uart_rx, uart_tx)
        self._led(m, rec, imu)
        return m

    def _connect_link(self, m: Module, link: CommandLink, rec: Recorder, imu: ImuReceiver,
                      uart_rx: UartRx, uart_tx: UartTx) -> None:
        wiring.connect(m, uart_rx.data, link.rx_bytes)
        wiring.connect(m, link.tx_bytes, uart_tx.data)
        m.d.comb += [link.link_framing_error.eq(uart_rx.framing_error),
                     link.link_overrun.eq(uart_rx.overrun)]
        wiring.connect(m, rec.status, link.recorder_status)
        wiring.connect(m, link.flash, rec.access)
        wiring.connect(m, rec.controller.info, link.nand_info)
        wiring.connect(m, imu.status, link.imu_status)
        wiring.connect(m, link.imu_control, imu.control)

        control, ctl = rec.control, link.recorder
        m.d.comb += [control.stop.eq(ctl.stop), control.header.eq(ctl.header),
                     control.filter_cycles.eq(ctl.filter_cycles),
                     control.imu_timeout.eq(ctl.imu_timeout)]
        auto = Signal()  # the autostart arm: once, when the first arm can be taken
        if self.autostart:
            done = Signal()
            with m.If(~done & rec.status.can_arm):
                m.d.sync += done.eq(1)
                m.d.comb += auto.eq(1)
        m.d.comb += control.arm.eq(ctl.arm | auto)

    def _led(self, m: Module, rec: Recorder, imu: ImuReceiver) -> None:
        st = rec.status
        prescale = Signal(range(self.led_slot_cycles))
        slot = Signal(range(LED_SLOTS))
        with m.If(prescale == self.led_slot_cycles - 1):
            m.d.sync += [prescale.eq(0), slot.eq(slot + 1)]
        with m.Else():
            m.d.sync += prescale.eq(prescale + 1)
        pattern = Signal(LED_SLOTS)
        logging = st.core.armed | st.core.busy | st.storage.session
        error = st.nand_failed | st.storage.failed | st.storage.flash_full | imu.status.no_answer
        busy = ~st.storage.ready | st.storage.scanning | st.storage.erasing
        with m.If(logging):
            m.d.comb += pattern.eq(LED_PATTERNS["logging"])
        with m.Elif(error):
            m.d.comb += pattern.eq(LED_PATTERNS["error"])
        with m.Elif(busy):
            m.d.comb += pattern.eq(LED_PATTERNS["busy"])
        with m.Else():
            m.d.comb += pattern.eq(LED_PATTERNS["idle"])
        m.d.sync += self.status_led.eq(pattern.bit_select(slot, 1))


def top_verilog(n_odometers: int = 3, **kwargs) -> tuple[str, Top]:
    """Verilog text of a :class:`Top` (top module ``odoscope_top``, flat pin names) and
    the top it was made from."""
    top = Top(n_odometers, **kwargs)
    return verilog.convert(top, name="odoscope_top", emit_src=False), top
