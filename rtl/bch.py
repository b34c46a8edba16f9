"""BCH encoder of the NAND page sectors: a byte-parallel LFSR, one byte per clock.

The code is the host's (:mod:`odoscope.host.bch`): by default GF(2^13), t = 8, 512-byte
sectors, 104 parity bits, in the Linux kernel's ``encode_bch`` convention (data bytes
in order, bit 7 first; parity bytes as the kernel stores them). The generator
polynomial comes from :func:`odoscope.host.bch.generator_polynomial`, and the 8-bit
parallel step is derived from it here, at elaboration time, by running the bit-serial
LFSR eight times on symbolic inputs (:func:`byte_step`): there is no second copy of the
code's definition.

The LFSR register holds the remainder r(x) of the bytes so far (times x^ecc_bits) modulo
g(x). A byte D enters as ``r <- (r x^8 + D x^ecc_bits) mod g``; each next register bit
is an XOR of register and data bits. For ecc_bits >= 8 that is
``(r << 8) ^ M (top byte of r ^ D)`` with a fixed ecc_bits x 8 matrix M.

Size of the page code's encoder on iCE40 (Yosys ``synth_ice40``): 376 LUT4, 114
flip-flops (the 104-bit LFSR and the byte count), 8 SB_CARRY; writing the step as
``(r << 8) ^ M x`` with the shared ``x`` saves a fifth of the LUTs against one XOR of
register and data bits per output.

Protocol (one clock domain, all strobes sampled at the rising edge):

- ``start``: a sector begins: the LFSR and the byte count are cleared; with ``valid`` in
  the same clock, ``data`` is the sector's first byte.
- ``valid``: ``data`` is the sector's next byte. After ``data_bytes`` bytes ``done``
  rises in the next clock and ``parity`` holds the sector's parity (byte 0 in bits
  0..7, byte k in bits 8k..8k+7, the order of the host's ``encode``). The next valid
  byte begins a new sector by itself, so sectors can follow back to back without
  ``start`` and without a gap; ``parity`` of a sector is then there for one clock.
- ``shift`` while ``done`` (and neither ``valid`` nor ``start``): ``parity`` moves down
  one byte, so after k shifts ``parity_byte`` (= ``parity`` bits 0..7) is parity byte k
  and the bytes can be written out one per clock; zeros move in. ``done`` stays high
  until the next byte or ``start``; ``shift`` before the sector is complete is ignored.

``start`` with ``valid`` takes the byte as the first of a new sector; ``start`` alone
clears. ``shift`` is ignored in a clock with ``valid`` or ``start``.

Ref: Linux kernel lib/bch.c (encode_bch, its byte-wise table-driven LFSR).
Ref: MT29F4G08ABADA datasheet: at least 4-bit ECC per 528 bytes required; t = 8 per
     512 bytes exceeds it.
"""

from __future__ import annotations

from amaranth.hdl import Cat, Const, Module, Mux, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from odoscope.host.bch import BchCode
from odoscope.host.format import ECC_M, ECC_SECTOR_SIZE, ECC_T

__all__ = ["BchEncoder", "byte_step"]


def byte_step(generator: int) -> list[tuple[int, int]]:
    """The 8-bit parallel LFSR step of the systematic encoder with generator ``g``
    (bit i = coefficient of x^i, degree e): for each next register bit i (coefficient of
    x^i of the remainder), ``(state_mask, data_mask)``, such that
    ``next_i = parity(state & state_mask) ^ parity(data & data_mask)``, where the data
    byte's bit 7 enters first. Derived by running the bit-serial LFSR
    (``fb = bit ^ r_(e-1); r = (r << 1) ^ (fb ? g - x^e : 0)``) eight times on symbolic
    inputs: each register bit is a vector over the e state bits and 8 data bits."""
    e = generator.bit_length() - 1
    if e < 1:
        raise ValueError("the generator polynomial must have degree at least 1")
    taps = generator ^ (1 << e)
    reg = [1 << i for i in range(e)]  # symbolic: bit i of state is variable i
    for j in range(7, -1, -1):  # data bit 7 first; data bit j is variable e + j
        fb = reg[e - 1] ^ (1 << (e + j))
        reg = [0, *reg[:-1]]
        for i in range(e):
            if taps >> i & 1:
                reg[i] ^= fb
    state_mask = (1 << e) - 1
    return [(v & state_mask, v >> e) for v in reg]


class BchEncoder(wiring.Component):
    """Byte-parallel BCH encoder of one sector at a time.

    Parameters: ``m`` (field GF(2^m)), ``t`` (correctable bits), ``data_bytes`` (bytes
    per sector), ``prim_poly`` (None: the kernel's default for m); the defaults are the
    page code (:data:`odoscope.host.format.ECC_M`, ``ECC_T``, ``ECC_SECTOR_SIZE``).
    Refused with ValueError, with the messages of :class:`odoscope.host.bch.BchCode`:
    m outside 5..15, t < 1 or m t >= 2^m - 1, data_bytes < 1, a prim_poly that is not
    primitive of degree m, a sector that with its parity exceeds 2^m - 1 bits.

    Ports: ``start``, ``data`` (8), ``valid``, ``shift`` in; ``parity``
    (8 ``code.ecc_bytes``), ``parity_byte`` (8), ``done`` out (see the module docstring).
    Attribute ``code``: the :class:`~odoscope.host.bch.BchCode` it implements.
    """

    def __init__(self, m: int = ECC_M, t: int = ECC_T, data_bytes: int = ECC_SECTOR_SIZE,
                 prim_poly: int | None = None) -> None:
        self.code = BchCode(m, t, data_bytes, prim_poly)
        super().__init__({
            "start": In(1),
            "data": In(8),
            "valid": In(1),
            "shift": In(1),
            "parity": Out(8 * self.code.ecc_bytes),
            "parity_byte": Out(8),
            "done": Out(1),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        code = self.code
        e = code.ecc_bits
        lfsr = Signal(e)  # bit i: coefficient of x^i of the remainder
        count = Signal(range(code.data_bytes + 1))

        # a new sector (start, or the byte after a complete one) steps from a clear LFSR
        fresh = Signal()
        base = Signal(e)
        m.d.comb += [
            fresh.eq(self.start | self.done),
            base.eq(lfsr & ~fresh.replicate(e)),
            self.done.eq(count == code.data_bytes),
        ]
        step = byte_step(code.generator)
        nxt = Signal(e)
        if e >= 8:
            # (r << 8) ^ M (top byte of r ^ D): the top byte and the data share the matrix
            x = Signal(8)
            m.d.comb += x.eq(base[e - 8:] ^ self.data)
            for i, (smask, dmask) in enumerate(step):
                low = smask & ((1 << (e - 8)) - 1)
                top = smask >> (e - 8)
                assert top == dmask and low == ((1 << (i - 8)) if i >= 8 else 0), i
                terms = [x[j] for j in range(8) if dmask >> j & 1]
                if i >= 8:
                    terms.append(base[i - 8])
                m.d.comb += nxt[i].eq(Cat(*terms).xor() if terms else 0)
        else:
            for i, (smask, dmask) in enumerate(step):
                terms = ([base[k] for k in range(e) if smask >> k & 1]
                         + [self.data[j] for j in range(8) if dmask >> j & 1])
                m.d.comb += nxt[i].eq(Cat(*terms).xor() if terms else 0)

        with m.If(self.valid):
            m.d.sync += [lfsr.eq(nxt), count.eq(Mux(fresh, 1, count + 1))]
        with m.Elif(self.start):
            m.d.sync += [lfsr.eq(0), count.eq(0)]
        with m.Elif(self.shift & self.done):
            m.d.sync += lfsr.eq(lfsr << 8)

        # parity bytes: r left-aligned in 8 ecc_bytes bits, most significant byte first
        pad = 8 * code.ecc_bytes - e
        padded = Cat(Const(0, pad), lfsr) if pad else lfsr
        nbytes = code.ecc_bytes
        m.d.comb += [
            self.parity.eq(Cat(*(padded[8 * (nbytes - 1 - k):8 * (nbytes - k)]
                                 for k in range(nbytes)))),
            self.parity_byte.eq(self.parity[:8]),
        ]
        return m
