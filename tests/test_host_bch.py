"""host.bch against bchlib, the Python wrapper of the Linux kernel's lib/bch.c.

Parity bit for bit on random and edge data; every pattern of 1..8 bit errors in data and
parity corrected exactly; more than 8 errors reported -1 and never "corrected" into data
other than the original where bchlib fails.

bchlib 2.1.3's root finder (the kernel's Berlekamp trace algorithm) occasionally returns
t roots for an error locator that has fewer, and so reports a correction whose result is
not a codeword (its own decode rejects it): about 1 in 10^4 words with 9 to 40 errors.
Where bchlib does that, host.bch must report -1; everywhere else the two must agree.
"""

import bchlib
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odoscope.host import bch
from odoscope.host import format as F  # noqa: N812

REF = bchlib.BCH(t=8, m=13)
DATA_BITS = 8 * 512
CODEWORD_BITS = DATA_BITS + 104
SLOW = settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.too_slow])


def ref_encode(sectors: np.ndarray, ref=REF) -> np.ndarray:
    return np.array([np.frombuffer(ref.encode(bytes(s)), np.uint8) for s in sectors],
                    dtype=np.uint8).reshape(len(sectors), ref.ecc_bytes)


def ref_decode(data: np.ndarray, parity: np.ndarray) -> tuple[int, bytes, bool]:
    """bchlib's verdict on one received sector: (nerr, corrected data, whether its
    corrected data and parity form a codeword)."""
    d, p = bytearray(data.tobytes()), bytearray(parity.tobytes())
    nerr = REF.decode(d, p)
    if nerr < 0:
        return nerr, bytes(data), False
    REF.correct(d, p)
    return nerr, bytes(d), REF.decode(bytearray(d), bytearray(p)) == 0


def random_sectors(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 512), dtype=np.uint8)


def damage(sectors: np.ndarray, parity: np.ndarray, patterns) -> tuple[np.ndarray, np.ndarray]:
    """Flip codeword bits: ``patterns[i]`` lists stream bits of sector i (0 = bit 7 of data
    byte 0, 4096.. the parity bits, bit 7 of parity byte 0 first)."""
    bits = np.unpackbits(np.concatenate([sectors, parity], axis=1), axis=1)
    for i, pattern in enumerate(patterns):
        bits[i, list(pattern)] ^= 1
    word = np.packbits(bits, axis=1)
    return word[:, :512], word[:, 512:]


def random_patterns(rng, n: int, lo: int, hi: int) -> list[np.ndarray]:
    return [rng.choice(CODEWORD_BITS, rng.integers(lo, hi + 1), replace=False)
            for _ in range(n)]


# -- the code ------------------------------------------------------------------------


def test_constants_are_the_formats():
    code = bch.default_code()
    assert (code.m, code.t, code.data_bytes, code.prim_poly) == (
        F.ECC_M, F.ECC_T, F.ECC_SECTOR_SIZE, F.ECC_PRIM_POLY)
    assert code.ecc_bits == 104 and code.ecc_bytes == F.ECC_BYTES == REF.ecc_bytes
    assert F.ECC_SECTORS * F.ECC_SECTOR_SIZE == F.PAGE_DATA_SIZE
    assert F.ECC_OFFSET + F.ECC_SECTORS * F.ECC_BYTES <= F.PAGE_SPARE_SIZE
    assert REF.prim_poly == F.ECC_PRIM_POLY


def test_generator_polynomial_textbook_and_roots():
    # Lin & Costello table: the (31, 21) double-error-correcting code, 3551 octal
    assert bch.generator_polynomial(5, 2, 0x25) == 0o3551
    code = bch.default_code()
    g = code.generator
    assert g.bit_length() - 1 == 104
    for j in range(1, 2 * code.t + 1):  # g(alpha^j) = 0 for the 2t consecutive powers
        value = 0
        for k in range(g.bit_length()):
            if g >> k & 1:
                value ^= int(code._exp[(j * k) % code.n])
        assert value == 0, j
    # g divides x^n + 1 (a cyclic code of length 2^13 - 1)
    r, n = (1 << code.n) | 1, code.n
    while r.bit_length() > 104:
        r ^= g << (r.bit_length() - 105)
    assert r == 0 and n == 8191


def test_bad_parameters_are_refused(refused):
    refused(lambda: bch.BchCode(m=4), "m must be in 5..15, not 4")
    refused(lambda: bch.BchCode(m=16), "m must be in 5..15, not 16")
    refused(lambda: bch.BchCode(t=0), "t must be at least 1 with m * t below 2**m - 1 = 8191, "
            "not 0")
    refused(lambda: bch.BchCode(m=5, t=7, data_bytes=1),
            "t must be at least 1 with m * t below 2**m - 1 = 31, not 7")
    refused(lambda: bch.BchCode(data_bytes=0), "data_bytes must be at least 1, not 0")
    refused(lambda: bch.BchCode(prim_poly=0x2019),
            "prim_poly must be a primitive polynomial of degree 13, not 0x2019")
    refused(lambda: bch.BchCode(prim_poly=0x1B),
            "prim_poly must be a primitive polynomial of degree 13, not 0x1b")
    refused(lambda: bch.BchCode(data_bytes=1011),
            "1011 data bytes and 104 parity bits exceed the code length 2**13 - 1 = 8191 bits")
    assert bch.BchCode(data_bytes=1010).codeword_bits == 8184


def test_bad_arrays_are_refused():
    with pytest.raises(ValueError, match=r"^sectors must be a uint8 array of shape \(n, 512\), "
                                         r"not int64 \(2, 512\)$"):
        bch.encode(np.zeros((2, 512), dtype=np.int64))
    with pytest.raises(ValueError, match=r"shape \(n, 512\), not uint8 \(512,\)"):
        bch.encode(np.zeros(512, dtype=np.uint8))
    with pytest.raises(ValueError, match=r"^parity must be a uint8 array of shape \(n, 13\)"):
        bch.decode(np.zeros((2, 512), np.uint8), np.zeros((2, 12), np.uint8))
    with pytest.raises(ValueError, match=r"^parity has 1 rows for 2 sectors$"):
        bch.decode(np.zeros((2, 512), np.uint8), np.zeros((1, 13), np.uint8))
    with pytest.raises(ValueError, match=r"^main must be a uint8 array of shape \(n, 2048\)"):
        bch.encode_pages(np.zeros((1, 2112), np.uint8))
    with pytest.raises(ValueError, match=r"^ecc has 2 rows for 1 pages$"):
        bch.decode_pages(np.zeros((1, 2048), np.uint8), np.zeros((2, 52), np.uint8))


# -- encoding ------------------------------------------------------------------------


def test_parity_equals_bchlib_on_random_data():
    sectors = random_sectors(500, seed=1)
    assert np.array_equal(bch.encode(sectors), ref_encode(sectors))


def test_parity_equals_bchlib_on_edge_data():
    zeros, ones = np.zeros((1, 512), np.uint8), np.full((1, 512), 0xFF, np.uint8)
    single = np.packbits(np.eye(DATA_BITS, dtype=np.uint8), axis=1)  # every single bit
    bytes_at_ends = np.zeros((512, 512), np.uint8)
    bytes_at_ends[:256, 0] = np.arange(256)
    bytes_at_ends[256:, 511] = np.arange(256)
    edge = np.concatenate([zeros, ones, single, ~single, bytes_at_ends])
    parity = bch.encode(edge)
    assert not parity[0].any()  # no inversion: all-zero data, all-zero parity
    assert np.array_equal(parity, ref_encode(edge))


def test_empty_and_chunked_batches():
    assert bch.encode(np.zeros((0, 512), np.uint8)).shape == (0, 13)
    sectors = random_sectors(1000, seed=2)  # several table-lookup passes, a partial last one
    whole = bch.encode(sectors)
    assert np.array_equal(whole[::97], np.concatenate([bch.encode(s[None]) for s in
                                                       sectors[::97]]))
    assert np.array_equal(bch.encode(sectors[::-1].copy()), whole[::-1])
    assert np.array_equal(bch.encode(sectors[:, ::1][::3]), whole[::3])  # a strided view


@pytest.mark.parametrize(("m", "t", "data_bytes"), [
    (5, 2, 2), (8, 4, 16), (13, 4, 512), (13, 1, 100), (13, 12, 512), (14, 16, 1024),
    (15, 4, 64),
])
def test_other_codes_agree_with_bchlib(m, t, data_bytes):
    """The same class for other kernel parameters, parity that is not whole bytes
    (13 x 4 = 52 bits) included: parity bit for bit, t errors corrected."""
    code, ref = bch.BchCode(m, t, data_bytes), bchlib.BCH(t=t, m=m)
    assert (code.ecc_bits, code.ecc_bytes, code.prim_poly) == (ref.ecc_bits, ref.ecc_bytes,
                                                               ref.prim_poly)
    rng = np.random.default_rng(m * 100 + t)
    sectors = rng.integers(0, 256, (60, data_bytes), dtype=np.uint8)
    parity = code.encode(sectors)
    assert np.array_equal(parity, ref_encode(sectors, ref))
    bits = np.unpackbits(np.concatenate([sectors, parity], axis=1), axis=1)
    for row in bits:
        row[rng.choice(code.codeword_bits, rng.integers(1, t + 1), replace=False)] ^= 1
    word = np.packbits(bits, axis=1)
    corrected, nerr = code.decode(word[:, :data_bytes], word[:, data_bytes:])
    assert np.array_equal(corrected, sectors)
    assert np.array_equal(nerr, (bits != np.unpackbits(np.concatenate(
        [sectors, parity], axis=1), axis=1)).sum(axis=1))


def test_pages_are_four_sectors_in_order():
    main = random_sectors(12, seed=3).reshape(3, 2048)
    ecc = bch.encode_pages(main)
    assert ecc.shape == (3, 52)
    for k in range(4):
        assert np.array_equal(ecc[:, 13 * k:13 * k + 13],
                              ref_encode(main[:, 512 * k:512 * k + 512]))


# -- decoding ------------------------------------------------------------------------


def test_clean_sectors_decode_unchanged_and_inputs_are_not_modified():
    sectors = random_sectors(300, seed=4)
    parity = bch.encode(sectors)
    data_in, parity_in = sectors.copy(), parity.copy()
    corrected, nerr = bch.decode(sectors, parity)
    assert np.array_equal(corrected, sectors) and not nerr.any()
    assert corrected is not sectors
    bad, bad_parity = damage(sectors, parity, [[5, 4100]] * len(sectors))
    bad_in = bad.copy()
    bch.decode(bad, bad_parity)
    assert np.array_equal(bad, bad_in)
    assert np.array_equal(sectors, data_in) and np.array_equal(parity, parity_in)


def test_a_single_error_at_every_position_is_corrected():
    sector = random_sectors(1, seed=5)
    sectors = np.repeat(sector, CODEWORD_BITS, axis=0)
    parity = np.repeat(bch.encode(sector), CODEWORD_BITS, axis=0)
    bad, bad_parity = damage(sectors, parity, [[k] for k in range(CODEWORD_BITS)])
    corrected, nerr = bch.decode(bad, bad_parity)
    assert np.array_equal(corrected, sectors) and np.all(nerr == 1)


def test_bulk_1_to_8_errors_are_corrected_exactly_like_bchlib():
    rng = np.random.default_rng(6)
    sectors = random_sectors(3000, seed=6)
    parity = bch.encode(sectors)
    patterns = random_patterns(rng, len(sectors), 1, 8)
    bad, bad_parity = damage(sectors, parity, patterns)
    corrected, nerr = bch.decode(bad, bad_parity)
    assert np.array_equal(corrected, sectors)
    assert np.array_equal(nerr, [len(p) for p in patterns])
    for i in range(0, len(sectors), 10):
        n, data, _ = ref_decode(bad[i], bad_parity[i])
        assert n == nerr[i] and data == corrected[i].tobytes()


def test_exactly_8_errors_all_in_the_parity_or_one_byte():
    sectors = random_sectors(4, seed=7)
    parity = bch.encode(sectors)
    patterns = [range(4096, 4104), range(4192, 4200), range(0, 8), range(4088, 4096)]
    bad, bad_parity = damage(sectors, parity, patterns)
    corrected, nerr = bch.decode(bad, bad_parity)
    assert np.array_equal(corrected, sectors) and list(nerr) == [8] * 4


@st.composite
def batch(draw, lo: int, hi: int):
    """Sectors (from a seed) and one damage pattern of lo..hi distinct bits per sector."""
    seed = draw(st.integers(0, 2**32 - 1))
    patterns = draw(st.lists(st.lists(st.integers(0, CODEWORD_BITS - 1), min_size=lo,
                                      max_size=hi, unique=True), min_size=1, max_size=40))
    return random_sectors(len(patterns), seed), patterns


@SLOW
@given(batch(1, 8))
def test_any_1_to_8_errors_are_corrected(case):
    sectors, patterns = case
    parity = bch.encode(sectors)
    bad, bad_parity = damage(sectors, parity, patterns)
    corrected, nerr = bch.decode(bad, bad_parity)
    assert np.array_equal(corrected, sectors)
    assert list(nerr) == [len(p) for p in patterns]


def check_against_bchlib(sectors, bad, bad_parity, corrected, nerr) -> dict[str, int]:
    """The contract for words beyond t errors, sector by sector; returns counts."""
    stats = {"failed": 0, "bchlib_noncodeword": 0, "miscorrected": 0}
    for i in range(len(sectors)):
        n, data, codeword = ref_decode(bad[i], bad_parity[i])
        if n >= 0 and not codeword:
            # bchlib "corrected" into a non-codeword: a detectable failure we must report
            stats["bchlib_noncodeword"] += 1
            assert nerr[i] == -1, i
            continue
        assert nerr[i] == n and corrected[i].tobytes() == data, i  # same verdict, same data
        if n < 0:
            stats["failed"] += 1
            assert np.array_equal(corrected[i], bad[i])  # returned as read
        else:  # a genuine miscorrection: another codeword, nerr bits from the word read
            stats["miscorrected"] += 1
            assert corrected[i].tobytes() != sectors[i].tobytes()
            flips = np.unpackbits(corrected[i] ^ bad[i]).sum() + np.unpackbits(
                bch.encode(corrected[i][None])[0] ^ bad_parity[i]).sum()
            assert flips == nerr[i] <= 8
    return stats


@SLOW
@given(batch(9, 64))
def test_more_than_8_errors_are_reported_like_bchlib(case):
    sectors, patterns = case
    parity = bch.encode(sectors)
    bad, bad_parity = damage(sectors, parity, patterns)
    corrected, nerr = bch.decode(bad, bad_parity)
    check_against_bchlib(sectors, bad, bad_parity, corrected, nerr)


@pytest.mark.slow
def test_bulk_9_to_40_errors_agree_with_bchlib():
    rng = np.random.default_rng(8)
    sectors = random_sectors(20000, seed=8)
    parity = bch.encode(sectors)
    patterns = random_patterns(rng, len(sectors), 9, 40)
    bad, bad_parity = damage(sectors, parity, patterns)
    corrected, nerr = bch.decode(bad, bad_parity)
    stats = check_against_bchlib(sectors, bad, bad_parity, corrected, nerr)
    print(f"9..40 errors in {len(sectors)} sectors: {stats}")
    assert stats["failed"] + stats["bchlib_noncodeword"] + stats["miscorrected"] == len(sectors)
    assert stats["miscorrected"] == 0  # ~1e-7 per word in theory


def test_garbage_and_erased_sectors_are_uncorrectable():
    rng = np.random.default_rng(9)
    garbage = rng.integers(0, 256, (200, 512 + 13), dtype=np.uint8)
    corrected, nerr = bch.decode(garbage[:, :512], garbage[:, 512:])
    assert np.all(nerr == -1) and np.array_equal(corrected, garbage[:, :512])
    erased = np.full((5, 512 + 13), 0xFF, np.uint8)  # identical words: one locator
    corrected, nerr = bch.decode(erased[:, :512], erased[:, 512:])
    assert np.all(nerr == -1) and np.all(corrected == 0xFF)


def test_identical_damage_in_many_sectors_is_corrected_in_each():
    sectors = np.repeat(random_sectors(1, seed=10), 50, axis=0)
    parity = bch.encode(sectors)
    bad, bad_parity = damage(sectors, parity, [[1, 77, 4099]] * 25 + [[3]] * 25)
    corrected, nerr = bch.decode(bad, bad_parity)
    assert np.array_equal(corrected, sectors) and list(nerr) == [3] * 25 + [1] * 25


def test_pages_decode_per_sector():
    main = random_sectors(8, seed=11).reshape(2, 2048)
    ecc = bch.encode_pages(main)
    bad, bad_ecc = main.copy(), ecc.copy()
    bad[0, 3] ^= 0x81            # sector 0: 2 errors
    bad[0, 1024 + 9] ^= 0x10     # sector 2: 1 error, plus 1 in its parity
    bad_ecc[0, 26] ^= 0x01
    bad[1, 1536:1536 + 3] ^= 0xFF  # sector 3 of page 1: 24 errors
    corrected, nerr = bch.decode_pages(bad, bad_ecc)
    assert nerr.tolist() == [[2, 0, 2, 0], [0, 0, 0, -1]]
    assert np.array_equal(corrected[0], main[0])
    assert np.array_equal(corrected[1, :1536], main[1, :1536])
    assert np.array_equal(corrected[1, 1536:], bad[1, 1536:])
