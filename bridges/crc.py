"""The CRC-32 that Unitree puts in the ``crc`` field of LowCmd_ / LowState_.

The algorithm (from Unitree's SDKs): polynomial 0x04C11DB7, register initialised to 0xFFFFFFFF, no
reflection of input or output, no final XOR, fed the message packed C-style and read as little-endian
u32 words, each word most-significant bit first, every word except the trailing ``crc``.

Feeding a word MSB first is feeding its four bytes in big-endian order, so the value equals
CRC-32/MPEG-2 of the words byte-swapped to big-endian.

Fast path: ``zlib.crc32`` (C, always present) is the *reflected* CRC-32 with the same polynomial and
the same initial value (all ones, which bit reversal leaves unchanged), plus a final XOR with
0xFFFFFFFF. A reflected CRC reads each byte least-significant bit first; so give it every byte with
its bits reversed, undo its final XOR and reverse the 32 bits of the result, and it has computed the
non-reflected CRC. Reversing the bits of each byte *and* swapping the bytes of each word is one 32-bit
bit reversal per word: the whole transformation is one byte swap (numpy) plus one ``bytes.translate``.
About 2 us for a LowCmd_ here, against ~160 us for a bit loop in Python.

``crc32_words_table`` is the same CRC as a classic MSB-first byte-table loop in pure Python, kept as
a second, independent reference for tests and the bench.
"""

from __future__ import annotations

import zlib

import numpy as np

POLY = 0x04C11DB7
INIT = 0xFFFFFFFF


def _reverse_bits8(v: int) -> int:
    r = 0
    for _ in range(8):
        r = (r << 1) | (v & 1)
        v >>= 1
    return r


# bytes.translate table: each byte value -> the same byte with its 8 bits in reverse order
_REV8 = bytes(_reverse_bits8(i) for i in range(256))


def _msb_table() -> tuple[int, ...]:
    out = []
    for i in range(256):
        r = i << 24
        for _ in range(8):
            r = ((r << 1) ^ POLY) if r & 0x80000000 else (r << 1)
        out.append(r & 0xFFFFFFFF)
    return tuple(out)


_TABLE = _msb_table()


def crc32_words(data: bytes | bytearray | memoryview | np.ndarray) -> int:
    """Unitree CRC over ``data`` read as little-endian u32 words (all of them: pass the message
    without its trailing crc word). ``len(data)`` must be a multiple of 4."""
    words = np.frombuffer(data, dtype="<u4") if not isinstance(data, np.ndarray) else data.view("<u4").ravel()
    return crc32_words_be(words.astype(">u4"))


def crc32_words_be(words: np.ndarray) -> int:
    """The same CRC over ``words``, a contiguous (k,) ``>u4`` array: the message's words already stored
    big-endian. The codecs fill such an array in place (copying ``<u4`` words into it does the byte swap),
    so the hot path allocates nothing but the stream below."""
    # each word big-endian, then the bits of every byte reversed = each word bit-reversed, stored LE
    stream = words.tobytes().translate(_REV8)
    r = zlib.crc32(stream) ^ 0xFFFFFFFF
    # reverse the 32 bits of the result: reverse each byte's bits, then read the bytes in the other order
    return int.from_bytes(r.to_bytes(4, "little").translate(_REV8), "big")


def crc32_words_table(data: bytes | bytearray | memoryview) -> int:
    """The same CRC with a precomputed MSB-first byte table, pure Python (slow: a reference only)."""
    b = bytes(data)
    if len(b) % 4:
        raise ValueError(f"CRC input must be whole u32 words, got {len(b)} bytes")
    tbl = _TABLE
    r = INIT
    for i in range(0, len(b), 4):
        for byte in (b[i + 3], b[i + 2], b[i + 1], b[i]):  # the LE word, most significant byte first
            r = ((r << 8) & 0xFFFFFFFF) ^ tbl[(r >> 24) ^ byte]
    return r
