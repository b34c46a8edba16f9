"""cocotb bus model: a byte-stream sink (payload/valid/ready) with back-pressure.

:class:`ByteStreamSink` accepts bytes from a ``payload``/``valid``/``ready`` port and
keeps them; ``pause`` is an optional iterator of booleans (True: hold ready low in that
clock), as in cocotbext-axi. After each rising edge it writes ``ready`` for the next
clock, then reads ``valid`` and ``payload`` in the ReadOnly phase: those are the values
the next edge acts on, so a byte is kept exactly when the design sees the handshake.
"""

from __future__ import annotations

from collections.abc import Iterator

from cocotb.triggers import ReadOnly, RisingEdge

__all__ = ["ByteStreamSink"]


class ByteStreamSink:
    def __init__(self, clk, payload, valid, ready, pause: Iterator[bool] | None = None) -> None:
        self.clk, self.payload, self.valid, self.ready = clk, payload, valid, ready
        self.pause = pause
        self.data = bytearray()
        self.running = True

    async def run(self) -> None:
        """Accept bytes until :meth:`stop`."""
        while self.running:
            await RisingEdge(self.clk)
            ready = 0 if (self.pause is not None and next(self.pause)) else 1
            self.ready.value = ready
            await ReadOnly()
            if ready and self.valid.value:
                self.data.append(int(self.payload.value))

    def stop(self) -> None:
        self.running = False
