"""The recorder: sampling core, page writer and NAND controller, on one clock.

::

    enc_a/b, imu --> SamplingCore --records--> PageWriter --command--> NandController --> nand
                          |  status ---------->  ^   (FlashManager, PageBuffer with
    control (arm, stop, header, filter, timeout) +   BchEncoder, BadBlockTable)

One source of configuration: the ``control.header`` struct (the session header's
fields, :func:`~odoscope.rtl.layout.session_header_struct`) is written to the session
header page and its ``sampling_distance`` and ``enable_mask`` are the core's Sd and
enable mask. ``control.arm`` starts a session in both the core and the page writer, and
only when both can (``status.can_arm``: the flash is scanned and idle, no session is
being written, the core is neither armed nor busy, and ``sampling_distance`` fits the
core's short counters); an arm that cannot start is ignored. ``control.stop`` stops the
core; its end beat makes the writer finish the session (last data page, end page).

``status`` holds the core's status (``status.core``), the writer's
(``status.storage``), the controller's start-up result (``nand_ready``,
``nand_failed``), ``can_arm`` and ``imu_seen`` (an IMU packet arrived in the session:
``EndFlag.IMU_SEEN`` of the end page). ``access`` is erase-all and the page read-out
(:class:`~odoscope.rtl.storage_interface.FlashAccessSignature`).

:func:`recorder_verilog` gives the Verilog of a recorder (top ``odoscope_recorder``).
"""

from __future__ import annotations

from amaranth.back import verilog
from amaranth.hdl import Module, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out

from .core import SamplingCore
from .core_interface import MAX_ODOMETERS, CoreStatusSignature, check_int
from .layout import imu_struct, session_header_struct
from .nand_controller import NandController
from .nand_interface import NandPins
from .page_writer import PageWriter
from .storage_interface import FlashAccessSignature, StorageStatusSignature

__all__ = ["Recorder", "RecorderControlSignature", "RecorderStatusSignature",
           "recorder_verilog"]


class RecorderControlSignature(wiring.Signature):
    """The recorder's control port, from the controller's side (``Out`` is what it
    drives): ``arm``, ``stop`` (strobes), ``header`` (session header fields; must hold
    still from arm until ``status.storage.header_written``; the core latches its
    ``sampling_distance`` and ``enable_mask`` at arm), ``filter_cycles``, ``imu_timeout``
    (used as they are in every clock)."""

    def __init__(self, *, filter_width: int = 8, timeout_width: int = 24) -> None:
        self.filter_width = check_int("filter_width", filter_width, 1, 16)
        self.timeout_width = check_int("timeout_width", timeout_width, 1, 32)
        super().__init__({
            "arm": Out(1),
            "stop": Out(1),
            "header": Out(session_header_struct()),
            "filter_cycles": Out(filter_width),
            "imu_timeout": Out(timeout_width),
        })

    def __eq__(self, other) -> bool:
        return (type(other) is type(self) and other.filter_width == self.filter_width
                and other.timeout_width == self.timeout_width)

    def __hash__(self) -> int:
        return hash((type(self), self.filter_width, self.timeout_width))

    def __repr__(self) -> str:
        return (f"RecorderControlSignature(filter_width={self.filter_width}, "
                f"timeout_width={self.timeout_width})")


class RecorderStatusSignature(wiring.Signature):
    """The recorder's status, from its side: ``core``
    (:class:`~odoscope.rtl.core_interface.CoreStatusSignature`), ``storage``
    (:class:`~odoscope.rtl.storage_interface.StorageStatusSignature`), ``nand_ready``,
    ``nand_failed`` (the controller's start-up), ``can_arm``, ``imu_seen``."""

    def __init__(self, n_odometers: int, *, error_width: int = 16,
                 max_blocks: int = 4096) -> None:
        self.params = (n_odometers, error_width, max_blocks)
        super().__init__({
            "core": Out(CoreStatusSignature(n_odometers, error_width=error_width)),
            "storage": Out(StorageStatusSignature(max_blocks)),
            "nand_ready": Out(1),
            "nand_failed": Out(1),
            "can_arm": Out(1),
            "imu_seen": Out(1),
        })

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other.params == self.params

    def __hash__(self) -> int:
        return hash((type(self), self.params))

    def __repr__(self) -> str:
        n, e, b = self.params
        return f"RecorderStatusSignature({n}, error_width={e}, max_blocks={b})"


class Recorder(wiring.Component):
    """Parameters:

    - ``n_odometers`` (1..16), ``clock_hz`` (0.5 MHz .. 250 MHz: the controller's timings
      and the session header's clock);
    - ``max_timing_mode`` (0..5): the fastest ONFI timing mode the build supports;
    - geometry limits: ``max_blocks`` (bad-block table; blocks beyond are not used),
      ``max_pages_per_block`` (2..65536);
    - the core's ``short_width``, ``filter_width``, ``error_width``, ``buffer_bytes``,
      ``timeout_width``; the writer's ``scan_bytes``;
    - ``controller``: more keyword arguments of
      :class:`~odoscope.rtl.nand_controller.NandController` (timeouts, ``io_delay_ns``,
      ...).

    Ports: ``enc_a``, ``enc_b`` (N encoder pins each), ``imu``
    (``In(stream.Signature(imu_struct()))``), ``control``
    (``In(RecorderControlSignature)``), ``status`` (``Out(RecorderStatusSignature)``),
    ``nand`` (``Out(NandPins())``), ``access`` (``In(FlashAccessSignature)``).
    """

    def __init__(self, n_odometers: int = 3, *, clock_hz: int = 50_000_000,
                 max_timing_mode: int = 0, max_blocks: int = 4096,
                 max_pages_per_block: int = 256, short_width: int = 20,
                 filter_width: int = 8, error_width: int = 16, buffer_bytes: int = 1024,
                 timeout_width: int = 24, scan_bytes: int = 4,
                 controller: dict | None = None) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.clock_hz = check_int("clock_hz", clock_hz, 500_000, 250_000_000)
        self.max_timing_mode = check_int("max_timing_mode", max_timing_mode, 0, 5)
        self.max_blocks = check_int("max_blocks", max_blocks, 1, 1 << 20)
        self.max_pages_per_block = check_int("max_pages_per_block", max_pages_per_block,
                                             2, 1 << 16)
        self.core = SamplingCore(n_odometers, short_width=short_width,
                                 filter_width=filter_width, error_width=error_width,
                                 buffer_bytes=buffer_bytes, timeout_width=timeout_width)
        self.writer = PageWriter(n_odometers, clock_hz=clock_hz, error_width=error_width,
                                 max_blocks=max_blocks,
                                 max_pages_per_block=max_pages_per_block,
                                 scan_bytes=scan_bytes)
        options = dict(controller or {})
        for name in ("clock_hz", "max_timing_mode"):
            if name in options:
                raise ValueError(f"controller options must not set {name}: it is a "
                                 f"parameter of the recorder")
        options.setdefault("max_pages_per_block", max_pages_per_block)
        self.controller = NandController(clock_hz, max_timing_mode, **options)
        self.short_width = short_width
        n = n_odometers
        super().__init__({
            "enc_a": In(n),
            "enc_b": In(n),
            "imu": In(stream.Signature(imu_struct())),
            "control": In(RecorderControlSignature(filter_width=filter_width,
                                                   timeout_width=timeout_width)),
            "status": Out(RecorderStatusSignature(n, error_width=error_width,
                                                  max_blocks=max_blocks)),
            "nand": Out(NandPins()),
            "access": In(FlashAccessSignature()),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.core = core = self.core
        m.submodules.writer = writer = self.writer
        m.submodules.controller = ctrl = self.controller
        control, status = self.control, self.status
        header = control.header

        wiring.connect(m, core.records, writer.records)
        wiring.connect(m, writer.nand, ctrl.command)
        wiring.connect(m, writer.info, ctrl.info)
        wiring.connect(m, wiring.flipped(self.nand), ctrl.pins)
        wiring.connect(m, wiring.flipped(self.access), writer.access)
        wiring.connect(m, wiring.flipped(self.imu), core.imu)
        wiring.connect(m, core.status, writer.core, wiring.flipped(status.core))
        wiring.connect(m, writer.status, wiring.flipped(status.storage))

        sd_ok = header.sampling_distance < (1 << (self.short_width - 1))
        start = Signal()  # the arm that starts a session in the core and the writer
        m.d.comb += [
            core.enc_a.eq(self.enc_a),
            core.enc_b.eq(self.enc_b),
            status.can_arm.eq(writer.status.can_arm & ~core.status.armed
                              & ~core.status.busy & sd_ok),
            start.eq(control.arm & status.can_arm),
            core.control.arm.eq(start),
            core.control.stop.eq(control.stop),
            core.control.sd.eq(header.sampling_distance),
            core.control.enable_mask.eq(header.enable_mask),
            core.control.filter_cycles.eq(control.filter_cycles),
            core.control.imu_timeout.eq(control.imu_timeout),
            writer.arm.eq(start),
            writer.header.eq(header),
            writer.imu_seen.eq(status.imu_seen),
            status.nand_ready.eq(ctrl.info.ready),
            status.nand_failed.eq(ctrl.info.failed),
        ]
        # an IMU packet during the session (the core takes every packet)
        with m.If(start):
            m.d.sync += status.imu_seen.eq(0)
        with m.Elif(self.imu.valid & core.status.armed):
            m.d.sync += status.imu_seen.eq(1)
        return m


def recorder_verilog(n_odometers: int = 3, **kwargs) -> tuple[str, Recorder]:
    """Verilog text of a :class:`Recorder` (top module ``odoscope_recorder``) and the
    recorder it was made from."""
    rec = Recorder(n_odometers, **kwargs)
    return verilog.convert(rec, name="odoscope_recorder", emit_src=False), rec
