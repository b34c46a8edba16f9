"""cocotb bus models of Amaranth streams (``amaranth.lib.stream``: payload, valid, ready).

In the style of cocotbext-axi's AXI-Stream models:

- the bus is found by its signal prefix, as Amaranth names a stream member in Verilog:
  ``StreamSink(dut, "records", dut.clk)`` drives and reads ``records__payload``,
  ``records__valid``, ``records__ready`` (:class:`StreamBus`; a bus without ``ready``
  is always ready);
- payloads are ints or, with ``layout`` (an ``amaranth.lib.data.StructLayout`` such as
  ``odoscope.rtl.layout.RECORD_BEAT``, or anything that iterates as (name, field with
  ``offset`` and ``width``)), dicts of their fields;
- :class:`StreamSource` has ``send``/``send_nowait``/``wait``, :class:`StreamSink` has
  ``recv``/``recv_nowait``/``wait``; both have ``set_pause_generator`` for flow control
  (one value per clock, True holds ``valid`` (source) or ``ready`` (sink) low);
- each model starts its own coroutine on construction (``cocotb.start_soon``) and wakes
  only while there is traffic: a source sleeps until something is sent, a sink until
  ``valid`` rises; only a pause generator runs every clock, while it lasts.

Timing. A beat is transferred at the rising edge that ends a clock cycle in which valid
and ready are both high. The models look at valid and ready in the ReadOnly phase of
that cycle, so what they count is what the design sees. A sink hands a beat to
``recv`` at the transferring edge (the caller may drive signals right away); a value a
model drives after the edge that starts cycle k belongs to cycle k. The first value of
a pause generator applies to the cycle in which it is set (set it after a rising edge),
the next to the next cycle, and so on; when it is exhausted there is no more pause.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping

import cocotb
from cocotb.queue import Queue
from cocotb.triggers import Event, ReadOnly, RisingEdge

__all__ = ["StreamBus", "StreamSink", "StreamSource"]


def high(handle) -> bool:
    """A 1-bit handle's value is a resolved 1 (X and Z read as 0)."""
    value = handle.value
    return value.is_resolvable and int(value) == 1


class StreamBus:
    """The signals of one stream port: ``payload``, ``valid`` and ``ready`` (None: always
    ready)."""

    def __init__(self, payload, valid, ready=None) -> None:
        self.payload, self.valid, self.ready = payload, valid, ready

    @classmethod
    def from_prefix(cls, dut, prefix: str) -> StreamBus:
        """``<prefix>__payload``, ``<prefix>__valid`` and, if there is one, ``<prefix>__ready``
        of ``dut``."""
        try:
            payload = getattr(dut, f"{prefix}__payload")
            valid = getattr(dut, f"{prefix}__valid")
        except AttributeError as e:
            raise AttributeError(f"{dut._name} has no stream {prefix!r} "
                                 f"({prefix}__payload, {prefix}__valid)") from e
        return cls(payload, valid, getattr(dut, f"{prefix}__ready", None))


class _Codec:
    """Payload values to ints and back, by the fields of a struct layout (or raw ints)."""

    def __init__(self, layout, width: int) -> None:
        self.width = width
        self.fields = None if layout is None else [(name, f.offset, f.width)
                                                   for name, f in layout]
        if self.fields is not None:
            end = max((o + w for _, o, w in self.fields), default=0)
            if end > width:
                raise ValueError(f"the layout is {end} bits wide, the payload {width}")

    def encode(self, beat) -> int:
        if isinstance(beat, Mapping):
            if self.fields is None:
                raise TypeError("a dict payload needs a layout")
            unknown = set(beat) - {name for name, _, _ in self.fields}
            if unknown:
                raise KeyError(f"no payload field {sorted(unknown)}")
            value = 0
            for name, offset, width in self.fields:
                value |= (int(beat.get(name, 0)) & ((1 << width) - 1)) << offset
            return value
        value = int(beat)
        if not 0 <= value < 1 << self.width:
            raise ValueError(f"payload {value} does not fit in {self.width} bits")
        return value

    def decode(self, value: int):
        if self.fields is None:
            return value
        return {name: (value >> offset) & ((1 << width) - 1)
                for name, offset, width in self.fields}


class _StreamModel:
    def __init__(self, dut, prefix: str, clock, reset=None, *, layout=None) -> None:
        self.bus = StreamBus.from_prefix(dut, prefix)
        self.clock = clock
        self.reset = reset
        self.codec = _Codec(layout, len(self.bus.payload))
        self._pause = False
        self._pause_task = None

    def _in_reset(self) -> bool:
        return self.reset is not None and high(self.reset)

    def set_pause_generator(self, generator: Iterable[bool] | None = None) -> None:
        """Pause per clock from ``generator`` (see the module docstring); None: no pause."""
        if self._pause_task is not None:
            self._pause_task.cancel()
            self._pause_task = None
        self._pause = False
        if generator is not None:
            values = iter(generator)
            self._pause = bool(next(values, False))
            self._pause_task = cocotb.start_soon(self._run_pause(values))
        self._drive_flow()

    def clear_pause_generator(self) -> None:
        self.set_pause_generator(None)

    async def _run_pause(self, values) -> None:
        edge = RisingEdge(self.clock)
        for value in values:
            await edge
            self._pause = bool(value)
            self._drive_flow()
        await edge
        self._pause = False
        self._drive_flow()

    def _drive_flow(self) -> None:
        raise NotImplementedError


class StreamSource(_StreamModel):
    """Drives a stream into the design: ``payload`` and ``valid``, and waits for ``ready``."""

    def __init__(self, dut, prefix: str, clock, reset=None, *, layout=None) -> None:
        super().__init__(dut, prefix, clock, reset, layout=layout)
        self._queue: deque = deque()
        self._wake = Event()
        self._idle = Event()
        self._idle.set()
        self.sent = 0
        self.bus.valid.value = 0
        self._task = cocotb.start_soon(self._run())

    def send_nowait(self, beat) -> None:
        """Queue ``beat``; it goes on the bus in this clock cycle if the source is idle."""
        self._queue.append(self.codec.encode(beat))
        self._idle.clear()
        self._wake.set()

    async def send(self, beat) -> None:
        self.send_nowait(beat)

    def count(self) -> int:
        """Beats queued and not yet transferred."""
        return len(self._queue)

    def idle(self) -> bool:
        return not self._queue

    async def wait(self) -> None:
        """Until every queued beat has been transferred."""
        await self._idle.wait()

    def _drive_flow(self) -> None:
        self.bus.valid.value = int(bool(self._queue) and not self._pause
                                   and not self._in_reset())

    async def _run(self) -> None:
        edge = RisingEdge(self.clock)
        while True:
            if not self._queue:
                self.bus.valid.value = 0
                self._idle.set()
                self._wake.clear()
                await self._wake.wait()
            self.bus.payload.value = self._queue[0]
            self._drive_flow()
            await ReadOnly()
            taken = high(self.bus.valid) and (self.bus.ready is None or high(self.bus.ready))
            await edge
            if taken:
                self._queue.popleft()
                self.sent += 1


class StreamSink(_StreamModel):
    """Takes a stream out of the design: drives ``ready`` (1 unless paused) and keeps
    every beat transferred, in order, for :meth:`recv`."""

    def __init__(self, dut, prefix: str, clock, reset=None, *, layout=None) -> None:
        super().__init__(dut, prefix, clock, reset, layout=layout)
        if self.bus.ready is None:
            raise AttributeError(f"the stream {prefix!r} has no {prefix}__ready to drive")
        self._queue: Queue = Queue()
        self._got = Event()
        self.received = 0
        self._drive_flow()
        self._task = cocotb.start_soon(self._run())

    async def recv(self):
        """The next beat (waits for it)."""
        beat = await self._queue.get()
        if self._queue.empty():
            self._got.clear()
        return beat

    def recv_nowait(self):
        """The next beat; raises ``cocotb.queue.QueueEmpty`` if there is none."""
        beat = self._queue.get_nowait()
        if self._queue.empty():
            self._got.clear()
        return beat

    def count(self) -> int:
        """Beats received and not yet taken by :meth:`recv`."""
        return self._queue.qsize()

    def empty(self) -> bool:
        return self._queue.empty()

    async def wait(self) -> None:
        """Until at least one beat is waiting."""
        if self._queue.empty():
            await self._got.wait()

    def _drive_flow(self) -> None:
        self.bus.ready.value = int(not self._pause)

    async def _run(self) -> None:
        edge = RisingEdge(self.clock)
        while True:
            await ReadOnly()
            if not high(self.bus.valid):
                await RisingEdge(self.bus.valid)  # no traffic: sleep until there is
                continue
            beat = None
            if high(self.bus.ready) and not self._in_reset():
                beat = self.codec.decode(int(self.bus.payload.value))
            await edge
            if beat is not None:
                self.received += 1
                self._queue.put_nowait(beat)
                self._got.set()
