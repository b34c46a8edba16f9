"""Gateware views of the flash-image layouts declared in :mod:`odoscope.host.format`.

The record and page layouts are declared once, in host/; this module only translates
them into ``amaranth.lib.data`` layouts. A :class:`~amaranth.lib.data.StructLayout`
places its first member at bit 0, so the byte k of a packed value (bits 8k..8k+7)
is byte k of the little-endian record the host decodes.
"""

from __future__ import annotations

from amaranth.hdl import signed, unsigned
from amaranth.lib import data

from odoscope.host import format as fmt

__all__ = ["RECORD_BEAT", "imu_struct", "record_struct", "session_header_struct", "struct_from"]


def _shape(f: fmt.Field):
    base = signed(f.bits) if f.signed else unsigned(f.bits)
    if f.count > 1 or f.vector:
        return data.ArrayLayout(base, f.count)
    return base


def struct_from(layout: fmt.Layout) -> data.StructLayout:
    """The ``StructLayout`` of a host layout: same fields, same order, same widths."""
    struct = data.StructLayout({f.name: _shape(f) for f in layout.fields})
    assert struct.size == 8 * layout.size
    return struct


def record_struct(n_odometers: int) -> data.StructLayout:
    """The record of ``n_odometers`` odometers (``fmt.record_layout``) as a StructLayout."""
    return struct_from(fmt.record_layout(n_odometers))


def session_header_struct() -> data.StructLayout:
    """The session header page's fields (``fmt.SESSION_HEADER``) as a StructLayout."""
    return struct_from(fmt.SESSION_HEADER)


def imu_struct() -> data.StructLayout:
    """The latest IMU sample (``fmt.IMU_SAMPLE``) as a StructLayout."""
    return struct_from(fmt.IMU_SAMPLE)


#: One beat of the record byte stream from the sampling core to the page writer:
#: ``data`` is a record byte (least significant first) and ``last`` marks the last byte
#: of a record; a beat with ``end`` set carries no record byte and marks the end of the
#: session (sent after stop, once every record of the session has gone out).
RECORD_BEAT = data.StructLayout({"data": unsigned(8), "last": unsigned(1), "end": unsigned(1)})
