"""Verilog export of the gateware: ``make verilog`` writes build/verilog/.

Tops: ``odoscope_core`` (the sampling core: encoders and IMU in, record stream out),
``odoscope_recorder`` (sampling core, page writer and NAND controller: encoders and IMU
in, NAND pins out; docs/nand.md) and ``odoscope_top`` (the whole logger with its board
pins: encoders, IMU and command-line UARTs, NAND, status LED; docs/top.md), each for 3
odometers and as ``<top>_8`` for 8. For
each top: ``<name>.v`` (Amaranth's built-in Yosys, no system Yosys needed) and
``<name>.ports.json`` (every port: name, direction, width, and for a struct-shaped port
such as ``records__payload`` or ``imu__payload`` its fields: name, bit offset, width), so
a board integrator or a testbench can see the interface without reading the Verilog.

Generation options (docs/top.md, "Generating the Verilog"): ``--clock-hz``,
``--timing-mode``, ``--link-baud``, ``--imu-baud``, ``--autostart``, ``--firmware-id``
(:data:`OPTIONS`), each applied to the tops that take it (``odoscope_top``: all;
``odoscope_recorder``: clock and timing mode; ``odoscope_core``: none) and checked by
that top's own constructor; ``--name`` sets the output stem of a single file. The ports
JSON of a file built with options records them under ``"options"``; without options the
output is exactly the defaults' (no ``"options"`` key). A bad option is a one-line
``error: ...`` on stderr and exit status 2, and nothing is written.

Ref: docs/top.md (the top's options and the generation command); docs/nand.md (the
     recorder).
"""

from __future__ import annotations

import argparse
import gc
import json
import re
import sys
import warnings
from pathlib import Path

from amaranth.back import verilog
from amaranth.hdl import Shape, UnusedElaboratable
from amaranth.lib import data, wiring

from .core import SamplingCore
from .recorder import recorder_verilog
from .top import top_verilog

__all__ = ["OPTIONS", "TOPS", "core_verilog", "export_options", "main", "ports_of",
           "write_top"]


def core_verilog(n_odometers: int = 3, **kwargs) -> tuple[str, SamplingCore]:
    """Verilog text of a :class:`SamplingCore`, top module ``odoscope_core``."""
    core = SamplingCore(n_odometers, **kwargs)
    return verilog.convert(core, name="odoscope_core", emit_src=False), core


def ports_of(component: wiring.Component) -> list[dict]:
    """The ports of ``component`` as they appear in its Verilog (``a__b`` for nested
    members), with direction and width, and the fields of struct-shaped ports; plus
    ``clk`` and ``rst``."""
    ports = [{"name": "clk", "direction": "input", "width": 1},
             {"name": "rst", "direction": "input", "width": 1}]
    for path, member, _value in component.signature.flatten(component):
        name = "__".join(str(p) for p in path)
        if isinstance(path[-1], int):  # array element: flattened into its parent
            continue
        flow = member.flow
        width = Shape.cast(member.shape).width
        port = {"name": name, "direction": "input" if flow == wiring.In else "output",
                "width": width}
        if isinstance(member.shape, data.StructLayout):
            port["fields"] = [{"name": field_name, "offset": field.offset, "width": field.width}
                              for field_name, field in member.shape]
        ports.append(port)
    return ports


#: The tops ``make verilog`` writes: name -> function giving (Verilog, component).
TOPS = {"odoscope_core": core_verilog, "odoscope_recorder": recorder_verilog,
        "odoscope_top": top_verilog}

#: The generation options: option name (as in the ports JSON; ``--clock-hz`` on the
#: command line) -> {top: the keyword argument of that top's constructor}. A top not
#: listed for an option does not take it.
OPTIONS: dict[str, dict[str, str]] = {
    "clock_hz": {"odoscope_recorder": "clock_hz", "odoscope_top": "clock_hz"},
    "timing_mode": {"odoscope_recorder": "max_timing_mode", "odoscope_top": "timing_mode"},
    "link_baud": {"odoscope_top": "link_baud"},
    "imu_baud": {"odoscope_top": "imu_baud"},
    "autostart": {"odoscope_top": "autostart"},
    "firmware_id": {"odoscope_top": "firmware_id"},
}

_STEM = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


def _flag(option: str) -> str:
    return "--" + option.replace("_", "-")


def export_options(top: str, options: dict) -> dict:
    """The keyword arguments of ``top``'s constructor for the generation ``options``
    (names of :data:`OPTIONS` -> values). ValueError ``"--<option> does not apply to
    <top> (it takes <flags>)"`` for an option the top does not take, or for an unknown
    option or top. The values are not checked here: the top's constructor checks them."""
    if top not in TOPS:
        raise ValueError(f"unknown top {top!r}: one of {', '.join(sorted(TOPS))}")
    kwargs = {}
    for option, value in options.items():
        if option not in OPTIONS:
            raise ValueError(f"unknown option {option!r}: one of {', '.join(OPTIONS)}")
        if top not in OPTIONS[option]:
            takes = [_flag(o) for o in OPTIONS if top in OPTIONS[o]]
            raise ValueError(f"{_flag(option)} does not apply to {top} (it takes "
                             f"{', '.join(takes) if takes else 'no generation options'})")
        kwargs[OPTIONS[option][top]] = value
    return kwargs


def _build(top: str, n_odometers: int, options: dict) -> tuple[str, dict]:
    """The Verilog text and the ports JSON text of ``top``; ValueError from the checks."""
    text, component = TOPS[top](n_odometers, **export_options(top, options))
    doc = {"top": top, "n_odometers": n_odometers}
    if options:
        doc["options"] = dict(options)
    doc["ports"] = ports_of(component)
    return text, json.dumps(doc, indent=2) + "\n"


def _stem(top: str, n_odometers: int, name: str | None) -> str:
    if name is not None:
        return name
    return top if n_odometers == 3 else f"{top}_{n_odometers}"


def write_top(out_dir: Path, n_odometers: int, top: str = "odoscope_core",
              options: dict | None = None, name: str | None = None) -> Path:
    """Write ``<stem>.v`` and ``<stem>.ports.json`` of ``top`` for ``n_odometers`` with
    the generation ``options`` (:data:`OPTIONS` names -> values; see
    :func:`export_options`); the stem is ``name``, by default ``<top>`` for 3 odometers
    and ``<top>_<N>`` otherwise. The Verilog module is named ``top`` whatever the stem.
    Returns the Verilog path. ValueError (nothing written) for a bad option or count."""
    options = dict(options or {})
    text, ports = _build(top, n_odometers, options)
    return _write(out_dir, _stem(top, n_odometers, name), text, ports)


def _write(out_dir: Path, stem: str, text: str, ports: str) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{stem}.v"
    path.write_text(text)
    (out_dir / f"{stem}.ports.json").write_text(ports)
    return path


def _integer(text: str) -> int:
    """An integer in Python's notation: decimal, ``0x`` hex (also ``0o``, ``0b``, ``_``)."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


class _UsageError(Exception):
    """A bad command line: ``main`` prints it as ``error: <message>`` and returns 2."""


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are raised (:class:`_UsageError`), not printed with usage."""

    def error(self, message: str):
        raise _UsageError(message)


def main(argv: list[str] | None = None) -> int:
    """The command line (``python -m odoscope.rtl.export --help``). Returns 0 when every
    file was written; 2, with a one-line ``error: ...`` on stderr and nothing written, for
    a bad command line: a malformed or out-of-range option, an option the top does not
    take, a bad ``--name``."""
    try:
        return _run(argv)
    except _UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _run(argv: list[str] | None) -> int:
    p = _Parser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("build/verilog"))
    p.add_argument("--odometers", type=int, nargs="+", default=[3, 8])
    p.add_argument("--top", choices=sorted(TOPS), nargs="+", default=sorted(TOPS))
    p.add_argument("--name", help="output stem (one --top and one --odometers count only); "
                   "default <top> for 3 odometers, <top>_<N> otherwise")
    g = p.add_argument_group("generation options (applied to the tops that take them)")
    g.add_argument("--clock-hz", type=_integer, help="clock on clk (default 50000000)")
    g.add_argument("--timing-mode", type=_integer,
                   help="fastest ONFI timing mode built for, 0..5 (default 0)")
    g.add_argument("--link-baud", type=_integer, help="command line baud (default 921600)")
    g.add_argument("--imu-baud", type=_integer,
                   help="IMU baud from power-up: 115200, 230400, 460800, 921600 "
                   "(default 460800)")
    g.add_argument("--autostart", action="store_true", default=None,
                   help="log from reset with the default configuration, no command needed")
    g.add_argument("--firmware-id", type=_integer,
                   help="u32 in IDENTITY and session headers, decimal or 0x hex (default 0)")
    args = p.parse_args(argv)
    options = {o: getattr(args, o) for o in OPTIONS if getattr(args, o) is not None}
    jobs = [(top, n) for top in args.top for n in args.odometers]
    if args.name is not None:
        if len(jobs) != 1:
            p.error("--name names one file: give one --top and one --odometers count")
        if not _STEM.fullmatch(args.name):
            p.error(f"--name must be a file name stem (letters, digits, _ . -), "
                    f"not {args.name!r}")
    for top, _n in jobs:  # every top takes every option given, before any build
        try:
            export_options(top, options)
        except ValueError as e:
            p.error(str(e))
    # A constructor that refuses an option leaves a half-built component: collected here
    # without Amaranth's "never elaborated" warning, which would only confuse the user.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnusedElaboratable)
        try:
            built = [(_stem(top, n, args.name), *_build(top, n, options)) for top, n in jobs]
            refused = None
        except ValueError as e:
            refused = str(e)
        if refused is not None:
            gc.collect()
    if refused is not None:
        p.error(refused)
    for stem, text, ports in built:
        print(f"wrote {_write(args.out, stem, text, ports)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
