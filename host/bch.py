"""BCH error-correcting code of the NAND pages, vectorised over many sectors.

The main area of a page (2048 bytes) is :data:`ECC_SECTORS` sectors of
:data:`ECC_SECTOR_SIZE` bytes. Each sector is protected by a binary BCH code over
GF(2^13) with the primitive polynomial :data:`ECC_PRIM_POLY` (x^13 + x^4 + x^3 + x + 1)
that corrects :data:`ECC_T` = 8 bit errors per sector with 104 parity bits, stored as
:data:`ECC_BYTES` = 13 parity bytes at spare-area offset ``ECC_OFFSET + 13 k`` for
sector k.

Bit order (the Linux kernel's ``encode_bch`` convention, what ``bchlib.BCH(t=8, m=13)``
computes): the data bytes are taken in order, bit 7 first; that bit stream, followed by
the parity bits, is the codeword polynomial with the first bit as the highest-degree
coefficient. The code is systematic: the parity is the remainder of
``d(x) x^104`` modulo the generator polynomial g(x), most significant coefficient first,
left-aligned in the parity bytes (for codes whose parity is not a whole number of bytes
the low bits of the last byte are zero). There is no inversion: all-zero data has
all-zero parity, and an erased sector (data and parity all FFh) is not a codeword.

g(x) is the least common multiple of the minimal polynomials of alpha^1, alpha^3, ...,
alpha^(2t-1) (:func:`generator_polynomial`); the gateware encoder
(:mod:`odoscope.rtl.bch`) derives its parallel LFSR from the same function.

Encoding is a table lookup per byte position: the remainder is linear in the data, so
the parity of a sector is the XOR over its byte positions p of a precomputed
``T[p, data[p]]`` (one 256-entry table per position, 2 MiB in all), done for all sectors
at once with numpy. Decoding computes the same remainder of the received word
(``encode(data) XOR parity``, zero for a codeword); only sectors with a non-zero
remainder go on to the syndromes (vectorised), Berlekamp-Massey and a Chien search,
which run per sector since errors are rare.

Ref: Linux kernel lib/bch.c (I. Djelic), encode_bch / decode_bch and its default
     primitive polynomials for m = 5..15.
Ref: Micron MT29F4G08ABADA datasheet: ECC of at least 4 bits per 528 bytes is required;
     8 bits per 512 bytes (+ 13 parity bytes) exceeds that.
Ref: S. Lin, D. J. Costello, Error Control Coding, 2nd ed., ch. 6 (binary BCH codes,
     Berlekamp-Massey, Chien search).
"""

from __future__ import annotations

import functools
import operator

import numpy as np

from .format import (
    ECC_BYTES,
    ECC_M,
    ECC_PRIM_POLY,
    ECC_SECTOR_SIZE,
    ECC_SECTORS,
    ECC_T,
)

__all__ = [
    "DEFAULT_PRIM_POLY",
    "BchCode",
    "decode",
    "decode_pages",
    "default_code",
    "encode",
    "encode_pages",
    "generator_polynomial",
]

#: The Linux kernel's default primitive polynomial of GF(2^m) for each m (lib/bch.c,
#: ``prim_poly_tab``), used when :class:`BchCode` is not given one.
DEFAULT_PRIM_POLY = {
    5: 0x25, 6: 0x43, 7: 0x83, 8: 0x11D, 9: 0x211, 10: 0x409, 11: 0x805, 12: 0x1053,
    13: 0x201B, 14: 0x402B, 15: 0x8003,
}

_CHUNK = 128  # sectors per table-lookup pass; keeps the gathered block in cache


def _gf_tables(m: int, prim_poly: int) -> tuple[np.ndarray, np.ndarray]:
    """``exp`` (length 2 (2^m - 1), alpha^i) and ``log`` (length 2^m) of GF(2^m)."""
    n = (1 << m) - 1
    exp = np.zeros(2 * n, dtype=np.int64)
    x = 1
    for i in range(n):
        exp[i] = x
        x <<= 1
        if x >> m:
            x ^= prim_poly
    exp[n:] = exp[:n]
    log = np.full(n + 1, -1, dtype=np.int64)
    log[exp[:n]] = np.arange(n)
    return exp, log


def _is_primitive(m: int, prim_poly: int) -> bool:
    if prim_poly >> m != 1:
        return False
    _, log = _gf_tables(m, prim_poly)
    return bool(np.all(log[1:] >= 0))  # alpha^0 .. alpha^(n-1) are all the non-zero elements


def _check(name: str, a: np.ndarray, width: int) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype != np.uint8 or a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must be a uint8 array of shape (n, {width}), not "
                         f"{a.dtype} {a.shape}")
    return a


def _clmul(a: int, b: int) -> int:
    """Product of two GF(2) polynomials (bit i: coefficient of x^i)."""
    r = 0
    while b:
        if b & 1:
            r ^= a
        a <<= 1
        b >>= 1
    return r


def generator_polynomial(m: int, t: int, prim_poly: int) -> int:
    """The generator polynomial g(x) of the binary BCH code of length 2^m - 1 correcting
    ``t`` bits over GF(2^m) with primitive polynomial ``prim_poly``: the least common
    multiple of the minimal polynomials of alpha^1, alpha^3, ..., alpha^(2t-1). Returned
    as an int, bit i the coefficient of x^i; its degree is the number of parity bits.
    ``prim_poly`` must be primitive of degree ``m`` (not checked here; :class:`BchCode`
    checks it)."""
    n = (1 << m) - 1
    exp, log = (a.tolist() for a in _gf_tables(m, prim_poly))
    g = 1
    done: set[int] = set()
    for i in range(1, 2 * t, 2):
        if i % n in done:
            continue
        coset = [i % n]  # exponents of the conjugates alpha^i, alpha^2i, alpha^4i, ...
        while 2 * coset[-1] % n != coset[0]:
            coset.append(2 * coset[-1] % n)
        done.update(coset)
        # minimal polynomial: the product of (x + alpha^c) over the coset
        poly = [1]  # poly[k]: coefficient of x^k, in GF(2^m) while multiplying
        for c in coset:
            nxt = [0, *poly]
            for k, a in enumerate(poly):
                if a:
                    nxt[k] ^= exp[(log[a] + c) % n]
            poly = nxt
        if any(a > 1 for a in poly):
            raise AssertionError("minimal polynomial with coefficients outside GF(2)")
        g = _clmul(g, sum(a << k for k, a in enumerate(poly)))
    return g


class BchCode:
    """A shortened binary BCH code in the Linux kernel's ``encode_bch`` convention.

    ``m``: field GF(2^m), 5 <= m <= 15; ``t``: correctable bits, at least 1;
    ``data_bytes``: bytes per sector; ``prim_poly``: primitive polynomial of degree m
    (default: the kernel's, :data:`DEFAULT_PRIM_POLY`). The sector's bits plus the
    parity bits must fit the code length 2^m - 1.

    Attributes: ``generator`` (g(x), bit i = coefficient of x^i), ``ecc_bits`` (its
    degree, m t for the usual parameters), ``ecc_bytes`` (parity bytes per sector),
    ``data_bits``, ``codeword_bits`` (data and parity bits, the shortened length).
    Raises ValueError for parameters out of range.
    """

    def __init__(self, m: int = ECC_M, t: int = ECC_T, data_bytes: int = ECC_SECTOR_SIZE,
                 prim_poly: int | None = None) -> None:
        m, t, data_bytes = operator.index(m), operator.index(t), operator.index(data_bytes)
        if not 5 <= m <= 15:
            raise ValueError(f"m must be in 5..15, not {m}")
        n = (1 << m) - 1
        if not 1 <= t or m * t >= n:
            raise ValueError(f"t must be at least 1 with m * t below 2**m - 1 = {n}, not {t}")
        if data_bytes < 1:
            raise ValueError(f"data_bytes must be at least 1, not {data_bytes}")
        prim_poly = DEFAULT_PRIM_POLY[m] if prim_poly is None else operator.index(prim_poly)
        if not _is_primitive(m, prim_poly):
            raise ValueError(f"prim_poly must be a primitive polynomial of degree {m}, not "
                             f"{prim_poly:#x}")
        self.m, self.t, self.data_bytes, self.prim_poly = m, t, data_bytes, prim_poly
        self.n = n
        self.generator = generator_polynomial(m, t, prim_poly)
        self.ecc_bits = self.generator.bit_length() - 1
        self.ecc_bytes = (self.ecc_bits + 7) // 8
        self.data_bits = 8 * data_bytes
        self.codeword_bits = self.data_bits + self.ecc_bits
        if self.codeword_bits > n:
            raise ValueError(f"{data_bytes} data bytes and {self.ecc_bits} parity bits exceed "
                             f"the code length 2**{m} - 1 = {n} bits")
        self._exp, self._log = _gf_tables(m, prim_poly)
        self._exp_list, self._log_list = self._exp.tolist(), self._log.tolist()  # scalar use
        # Chien search exponents: -i k mod n for position i of the shortened codeword
        self._chien = (-np.arange(t + 1)[:, None] * np.arange(self.codeword_bits)) % n
        self._words = (self.ecc_bytes + 7) // 8  # uint64 words per parity in the tables
        self._table = self._byte_tables()
        self._offsets = np.arange(data_bytes, dtype=np.intp) * 256

    def __repr__(self) -> str:
        return (f"BchCode(m={self.m}, t={self.t}, data_bytes={self.data_bytes}, "
                f"prim_poly={self.prim_poly:#x})")

    # -- encoding --------------------------------------------------------------------

    def _remainder_bytes(self, r: int) -> bytes:
        """A remainder polynomial (degree < ecc_bits, bit i = coefficient of x^i) as
        parity bytes: highest coefficient first, left-aligned in ``ecc_bytes`` bytes."""
        return (r << (8 * self.ecc_bytes - self.ecc_bits)).to_bytes(self.ecc_bytes, "big")

    def _bit_remainders(self) -> list[int]:
        """``x^(ecc_bits + data_bits - 1 - k) mod g(x)`` for each data bit k of the
        sector (k = 0 is bit 7 of byte 0): the parity of a sector with only bit k set."""
        g, e = self.generator, self.ecc_bits
        r = g ^ (1 << e)  # x^e mod g
        out = []
        for _ in range(self.data_bits):
            out.append(r)
            r <<= 1
            if r >> e:
                r ^= g
        return out[::-1]

    def _byte_tables(self) -> np.ndarray:
        """``T[p * 256 + v]``: the parity of a sector holding only byte v at position p,
        zero-padded to whole uint64 words, as one ``V(8 W)`` item (gathered in one go)."""
        width = 8 * self._words
        basis = np.zeros((self.data_bits, width), dtype=np.uint8)
        for k, r in enumerate(self._bit_remainders()):
            basis[k, :self.ecc_bytes] = np.frombuffer(self._remainder_bytes(r), dtype=np.uint8)
        basis = basis.reshape(self.data_bytes, 8, width)  # [p, 7 - j]: bit j of byte p
        table = np.zeros((self.data_bytes, 256, width), dtype=np.uint8)
        values = np.arange(256)
        for j in range(8):
            has = ((values >> j) & 1).astype(bool)
            table[:, has, :] ^= basis[:, None, 7 - j, :]
        return table.reshape(-1).view(f"V{width}")  # one opaque item per (p, v)

    def encode(self, sectors: np.ndarray) -> np.ndarray:
        """Parity of each sector: ``(n, data_bytes)`` uint8 -> ``(n, ecc_bytes)`` uint8,
        byte for byte what the kernel's ``encode_bch`` gives for each row. Raises
        ValueError for another shape or dtype."""
        sectors = _check("sectors", sectors, self.data_bytes)
        out = np.empty((len(sectors), self._words), dtype=np.uint64)
        idx = np.empty((self.data_bytes, _CHUNK), dtype=np.intp)
        for i in range(0, len(sectors), _CHUNK):
            block = sectors[i:i + _CHUNK]
            np.add(block.T, self._offsets[:, None], out=idx[:, :len(block)])
            # one 8 W-byte item per (position, sector), then XOR over the positions
            terms = self._table[idx[:, :len(block)]].reshape(-1).view(np.uint64)
            out[i:i + _CHUNK] = np.bitwise_xor.reduce(
                terms.reshape(self.data_bytes, -1), axis=0).reshape(-1, self._words)
        return out.view(np.uint8)[:, :self.ecc_bytes].copy()

    # -- decoding --------------------------------------------------------------------

    def decode(self, sectors: np.ndarray, parity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Correct each sector with its received parity.

        ``sectors`` ``(n, data_bytes)`` uint8 and ``parity`` ``(n, ecc_bytes)`` uint8, as
        read. Returns ``(corrected, nerr)``: a corrected copy of the sectors (the inputs
        are not modified) and ``nerr`` ``(n,)`` int: the number of bit errors corrected in
        the sector's data and parity (0..t), or -1 where the sector has more than t
        errors and the decoder can tell (locator of degree above t, fewer roots than its
        degree, or a root outside the shortened codeword); such sectors are returned as
        read. Every success is a codeword exactly ``nerr`` bits from the word read. Like
        every bounded-distance decoder, a word with more than t errors that lies within t
        bits of another codeword is "corrected" into that codeword: for this code a
        chance of about V(4200, 8) / 2^104 = 1e-7 per word (none seen in 200,000 random
        words with 9 to 16 errors). The roots are found by an exhaustive Chien search
        over the shortened codeword, so a locator that does not split there is always
        refused (the kernel root finder as packaged in bchlib 2.1.3 reports a
        "correction" that is no codeword for about 1 in 10^4 such words). Bits of the
        parity's last byte that carry no parity (codes whose ``ecc_bits`` is not a
        multiple of 8) are ignored.
        Throughput: clean sectors at the encoder's speed; a sector with errors costs
        about 0.1 ms (one locator per distinct remainder, so identical words such as
        erased sectors cost one).
        """
        sectors = _check("sectors", sectors, self.data_bytes)
        parity = _check("parity", parity, self.ecc_bytes)
        if len(parity) != len(sectors):
            raise ValueError(f"parity has {len(parity)} rows for {len(sectors)} sectors")
        rem = self.encode(sectors) ^ parity
        pad = 8 * self.ecc_bytes - self.ecc_bits
        if pad:
            rem[:, -1] &= (0xFF << pad) & 0xFF
        corrected = sectors.copy()
        nerr = np.zeros(len(sectors), dtype=np.int64)
        bad = np.flatnonzero(rem.any(axis=1))
        if not len(bad):
            return corrected, nerr
        # equal remainders have equal error patterns: solve each once (an image full of
        # erased or identically damaged sectors costs one locator)
        unique, inverse = np.unique(rem[bad], axis=0, return_inverse=True)
        found = [self._locate(s.tolist())
                 for i in range(0, len(unique), _CHUNK)
                 for s in self._syndromes(unique[i:i + _CHUNK])]
        nerr[bad] = np.array([-1 if f is None else len(f) for f in found])[inverse.ravel()]
        rows, bits = [], []
        for row, which in zip(bad, inverse.ravel(), strict=True):
            positions = found[which]
            if positions is not None:
                data = positions[positions < self.data_bits]
                rows.append(np.full(len(data), row))
                bits.append(data)
        if rows:
            row, bit = np.concatenate(rows), np.concatenate(bits)
            np.bitwise_xor.at(corrected, (row, bit // 8), (0x80 >> (bit % 8)).astype(np.uint8))
        return corrected, nerr

    def _syndromes(self, rem: np.ndarray) -> np.ndarray:
        """S_1 .. S_2t of each received word from its remainder bytes ``rem`` (k, ecc_bytes):
        S_j = R(alpha^j), the same as the word's value at alpha^j since g(alpha^j) = 0."""
        bits = np.unpackbits(rem, axis=1)[:, :self.ecc_bits].astype(bool)
        degrees = np.arange(self.ecc_bits - 1, -1, -1, dtype=np.int64)
        j = np.arange(1, 2 * self.t + 1, dtype=np.int64)
        powers = self._exp[(degrees[None, :] * j[:, None]) % self.n]  # (2t, ecc_bits)
        terms = np.where(bits[:, None, :], powers[None, :, :], 0)
        return np.bitwise_xor.reduce(terms, axis=2)

    def _mul(self, a: int, b: int) -> int:
        if a == 0 or b == 0:
            return 0
        return self._exp_list[self._log_list[a] + self._log_list[b]]

    def _div(self, a: int, b: int) -> int:
        if a == 0:
            return 0
        return self._exp_list[(self._log_list[a] - self._log_list[b]) % self.n]

    def error_locator(self, syndromes: list[int]) -> list[int]:
        """Berlekamp-Massey: the shortest LFSR generating the syndromes S_1 .. S_2t, as
        the error locator Lambda(x) (list index k: coefficient of x^k, Lambda_0 = 1) of
        length L + 1 for an LFSR of length L (its top coefficient is 0 when the degree
        falls short of L, which no correctable pattern gives)."""
        size = 2 * len(syndromes) + 2
        c, b = [1] + [0] * size, [1] + [0] * size
        length, shift, last = 0, 1, 1
        for i, s in enumerate(syndromes):
            d = s
            for k in range(1, length + 1):
                d ^= self._mul(c[k], syndromes[i - k])
            if d == 0:
                shift += 1
                continue
            coef = self._div(d, last)
            old = c.copy()
            for k, v in enumerate(b[:size + 1 - shift]):
                if v:
                    c[k + shift] ^= self._mul(coef, v)
            if 2 * length <= i:
                b, length, last, shift = old, i + 1 - length, d, 1
            else:
                shift += 1
        return c[:length + 1]

    def error_positions(self, locator: list[int]) -> np.ndarray:
        """Chien search: the codeword positions i (degree of x; 0 = last parity bit) in
        the shortened codeword for which Lambda(alpha^-i) = 0."""
        value = np.zeros(self.codeword_bits, dtype=np.int64)
        for k, a in enumerate(locator):
            if a:
                value ^= self._exp[self._log_list[a] + self._chien[k]]
        return np.flatnonzero(value == 0)

    def _locate(self, syndromes: list[int]) -> np.ndarray | None:
        """The stream bits in error (0 = bit 7 of data byte 0; parity bits from
        ``data_bits`` on) for the syndromes of one received word, or None if it has more
        than t errors as far as the decoder can tell."""
        locator = self.error_locator(syndromes)
        degree = len(locator) - 1
        if degree > self.t or locator[-1] == 0:
            return None
        positions = self.error_positions(locator)
        if len(positions) != degree:
            return None  # roots outside the shortened code or not in the field: > t errors
        return self.codeword_bits - 1 - positions


@functools.cache
def default_code() -> BchCode:
    """The page ECC code: m = ECC_M, t = ECC_T, ECC_SECTOR_SIZE bytes, ECC_PRIM_POLY."""
    return BchCode(ECC_M, ECC_T, ECC_SECTOR_SIZE, ECC_PRIM_POLY)


def encode(sectors: np.ndarray) -> np.ndarray:
    """Parity of each sector of the page code: ``(n, 512)`` uint8 -> ``(n, 13)`` uint8,
    bit for bit the kernel's ``encode_bch`` (``bchlib.BCH(t=8, m=13).encode``)."""
    return default_code().encode(sectors)


def decode(sectors: np.ndarray, parity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Correct ``(n, 512)`` sectors with their ``(n, 13)`` received parity; returns the
    corrected sectors and the bit errors per sector, 0..8, -1 if uncorrectable (see
    :meth:`BchCode.decode`)."""
    return default_code().decode(sectors, parity)


def encode_pages(main: np.ndarray) -> np.ndarray:
    """ECC bytes of whole pages: main areas ``(n, 2048)`` uint8 -> ``(n, 52)`` uint8, the
    parity of sector k (main bytes 512 k .. 512 k + 511) in bytes 13 k .. 13 k + 12,
    which go to spare bytes ECC_OFFSET .. ECC_OFFSET + 51."""
    main = _check("main", main, ECC_SECTORS * ECC_SECTOR_SIZE)
    parity = encode(main.reshape(-1, ECC_SECTOR_SIZE))
    return parity.reshape(len(main), ECC_SECTORS * ECC_BYTES)


def decode_pages(main: np.ndarray, ecc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Correct whole pages: main areas ``(n, 2048)`` and their ECC bytes ``(n, 52)``
    (spare bytes ECC_OFFSET .. ECC_OFFSET + 51) -> the corrected main areas ``(n, 2048)``
    and ``nerr`` ``(n, 4)``, per sector the corrected bit errors (0..8) or -1. An erased
    page (main and spare all FFh) is not a codeword and decodes as -1 in every sector:
    recognise erased pages before decoding."""
    main = _check("main", main, ECC_SECTORS * ECC_SECTOR_SIZE)
    ecc = _check("ecc", ecc, ECC_SECTORS * ECC_BYTES)
    if len(ecc) != len(main):
        raise ValueError(f"ecc has {len(ecc)} rows for {len(main)} pages")
    corrected, nerr = decode(main.reshape(-1, ECC_SECTOR_SIZE), ecc.reshape(-1, ECC_BYTES))
    return corrected.reshape(main.shape), nerr.reshape(len(main), ECC_SECTORS)
