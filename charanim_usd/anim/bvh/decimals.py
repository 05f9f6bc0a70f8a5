"""Bulk conversion of a MOTION block of plain decimals to float64, bit for bit ``float(token)``.

SWAR ("SIMD within a register"): eight characters per uint64, on whole arrays of tokens. A
token's last eight characters are read as one little-endian word (its last character in the most
significant byte) and XORed with ``'00000000'`` (digits become 0..9, and every other allowed
character has bit 4 set); the bytes before the token (and its sign) are cleared, the dot is taken
out by shifting the characters after it one byte down (a digit 0 then ends the word), and the eight
digits are combined with three multiplications (the method of simdjson: Langdale and Lemire,
"Parsing gigabytes of JSON per second", section on number parsing).
``value = mantissa / 10**(digits after the dot, + 1 for the appended 0)``, both exact in float64
(mantissa < 2**53, power <= 10**16): IEEE division rounds correctly, so the result is bit for bit
``float(token)`` (Clinger's fast path).

:func:`plain_decimals` declines (returns None) any block it cannot convert exactly; the caller then
uses :func:`numpy.loadtxt`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PLAIN_CHARS", "plain_decimals"]

#: the only bytes a block converted here may hold
PLAIN_CHARS = b"0123456789.-+ \t\r\n"
_U64 = np.uint64
_ZEROS = _U64(0x3030303030303030)
_LOW7 = _U64(0x7F7F7F7F7F7F7F7F)
_HIGH = _U64(0x8080808080808080)
_DOTS = _U64(0x2E2E2E2E2E2E2E2E)
_BIT4 = _U64(0x1010101010101010)


def _swar_popcount(x: np.ndarray) -> np.ndarray:
    """Set bits of each uint64 (numpy < 2 has no ``np.bitwise_count``); uint8, as bitwise_count."""
    x = x - ((x >> _U64(1)) & _U64(0x5555555555555555))
    x = (x & _U64(0x3333333333333333)) + ((x >> _U64(2)) & _U64(0x3333333333333333))
    x = (x + (x >> _U64(4))) & _U64(0x0F0F0F0F0F0F0F0F)
    return ((x * _U64(0x0101010101010101)) >> _U64(56)).astype(np.uint8)


#: ``np.bitwise_count`` (numpy >= 2), else the same count in a few array operations.
_popcount = getattr(np, "bitwise_count", _swar_popcount)
#: _KEEP[n]: the n most significant bytes of a word (a token's last n characters)
_KEEP = np.array([0] + [(1 << 64) - (1 << (8 * (8 - n))) for n in range(1, 9)], dtype=np.uint64)
_POW10_U = np.array([10**k for k in range(17)], dtype=np.uint64)
_POW10_F = np.array([10.0**k for k in range(17)])
#: signed divisor of a short token, index: bits of the mask below its dot (8 * dot byte, 64 without a
#: dot) + 65 if negative; the mantissa carries one appended 0 when there is a dot
_DIVISOR = np.ones(130)
for _j in range(8):
    _DIVISOR[8 * _j] = 10.0 ** (8 - _j)
_DIVISOR[65:] = -_DIVISOR[:65]
#: by a token's first character: 65 for '-', 0 for '+', '.' and digits, out of _DIVISOR's range for the
#: other characters (take raises IndexError: the block is declined)
_SIGN_INDEX = np.full(256, 1 << 20, dtype=np.intp)
_SIGN_INDEX[ord("-")] = 65
_SIGN_INDEX[list(b"+.0123456789")] = 0
del _j
_PAD = b" " * 16  # spaces before the block, so that every token's two words lie inside the buffer
#: bytes per piece of a block: the temporaries of one piece stay small (in cache, and reused by the
#: allocator instead of fresh pages)
_PIECE = 65536


def _swar8(v):
    """Values of 8 decimal digits per word (byte values 0..9, first digit in the lowest byte).

    Computed in place in ``v`` (returned), with one temporary: no fresh arrays per step.
    """
    t = v >> _U64(8)
    v *= _U64(10)
    v += t
    np.right_shift(v, _U64(16), out=t)
    t &= _U64(0x000000FF000000FF)
    t *= _U64(1 + (10000 << 32))
    v &= _U64(0x000000FF000000FF)
    v *= _U64(100 + (1000000 << 32))
    v += t
    v >>= _U64(32)
    return v


def _dot_flags(w):
    """0x80 in every byte of ``w`` that holds '.', 0 elsewhere (exact zero-byte test of ``w ^ '....'``)."""
    x = w ^ _DOTS
    return ~(((x & _LOW7) + _LOW7) | x) & _HIGH


def _long_decimals(words, e, n, neg):
    """Values of tokens of 9..16 characters after the sign (last character at ``e - 1``), or None.

    Both words of each token are read, the dot is replaced by '0' and removed arithmetically
    (``int * 10**(k+1) + frac  ->  int * 10**k + frac``, k digits after the dot).
    """
    parts, flags = [], []
    for back, keep in ((8, np.minimum(n, 8)), (16, n - 8)):
        k = _KEEP[keep]
        w = (words.take(e - back) & k) | (_ZEROS & ~k)
        fl = _dot_flags(w)
        x = (w + (fl >> _U64(6))) ^ _ZEROS  # the dot made '0', then digits 0..9 (other bytes 10..0x1f)
        if ((x + _U64(0x7676767676767676)) & _HIGH).any():
            return None  # another character than digits and one dot
        parts.append(x)
        flags.append(fl)
    f1 = _swar8(parts[1]) * _U64(10**8) + _swar8(parts[0])
    fl_lo, fl_hi = flags
    dots = _popcount(fl_lo) + _popcount(fl_hi)
    if dots.max() > 1:
        return None
    has_lo = fl_lo != 0
    hasdot = has_lo | (fl_hi != 0)
    col = np.where(has_lo, 8 + (_popcount(fl_lo - _U64(1)) >> 3), _popcount(fl_hi - _U64(1)) >> 3)
    k = np.where(hasdot, 15 - col.astype(np.intp), 0)
    frac = f1 % _POW10_U[k + 1]
    m = np.where(hasdot, (f1 - frac) // _U64(10) + frac, f1)  # exact: f1 < 10**16 < 2**64
    if m.max() >= 2**53:
        return None  # not exact in float64
    v = m.astype(np.float64) / _POW10_F[k]
    np.negative(v, out=v, where=neg)
    return v, np.count_nonzero(hasdot)


def plain_decimals(raw, T, C, begin=0):
    """The T numbers of the block ``raw[begin:]`` (bytes), or None.

    None unless the block holds only ASCII digits, '.', '+', '-', spaces, tabs and line ends (LF or
    CRLF), every whitespace-separated token is a plain decimal (optional sign, digits with at most
    one dot, at least one digit, at most 16 characters after the sign, < 2**53 as an integer),
    there are exactly T tokens and every non-blank line holds exactly C of them.
    The block is converted in pieces of whole lines of about :data:`_PIECE` bytes, so that every
    temporary array stays small (in cache, and reused by the allocator instead of fresh pages).

    Returns
    -------
    values : ndarray, shape (T,), float64
        Equal bit for bit to ``float(token)`` of each token in order.
    newlines : int
        LF characters in the block.
    """
    if begin >= len(_PAD) and raw[-1] in b" \t\n":
        pb = raw  # in place (no copy of a large block): the bytes before it stand in for the padding
        start = begin
    else:
        pb = b"".join((_PAD, raw[begin:], b" "))
        start = len(_PAD)
    whole = np.frombuffer(pb, np.uint8)
    blk = whole[start:]
    # other characters (no whole-block bytes.translate): above '9' here; control characters by their
    # count below; those of ' '..'/' in the tokens (_plain_piece, _long_decimals)
    if blk.max() > 57:
        return None
    controls = np.count_nonzero(blk < 32)  # LF, CR and tab only (checked after the pieces)
    if pb.find(b"\t", start) >= 0:
        controls -= np.count_nonzero(blk == 9)
    if pb.find(b"\r", start) >= 0:
        crs = np.flatnonzero(blk == 13)
        if not (whole[crs + (start + 1)] == 10).all():
            return None  # a lone CR (a line end of its own); (bytes.count is a byte-by-byte loop)
        controls -= len(crs)
    words = np.ndarray(shape=(len(pb) - 7,), dtype=np.uint64, buffer=pb, strides=(1,))  # word at every byte
    out = np.empty(T)
    done = lines = 0
    size = len(pb)
    while start < size:
        stop = pb.find(b"\n", start + _PIECE) + 1 if start + _PIECE < size else size
        if stop <= 0:
            stop = size
        got = _plain_piece(whole, words, start, stop, C, out, done)
        if got is None:
            return None
        done += got[0]
        lines += got[1]
        start = stop
    return (out, lines) if done == T and controls == lines else None


def _plain_piece(whole, words, start, stop, C, out, done):
    """Convert the numbers of the whole lines ``whole[start:stop]`` into ``out[done:]``: (numbers, LFs), or None.

    ``whole`` is the padded block (bytes ``start - 1`` and ``stop - 1`` are whitespace), ``words`` the
    little-endian uint64 starting at each of its bytes.
    """
    b = whole[start - 1 : stop]
    p = b[1:]  # the piece
    ws = b <= 32
    edges = np.flatnonzero(ws[1:] != ws[:-1])  # token starts and ends (first whitespace) in p, alternating
    T = len(edges) >> 1
    if done + T > len(out) or len(edges) & 1:
        return None
    s, e = edges.reshape(T, 2).T.copy()  # contiguous (faster gathers and arithmetic than strided views)
    # tokens per line: every non-blank line holds 0 or C
    line_ends = np.flatnonzero(p == 10)
    L = len(line_ends)
    cum = np.empty(L + 2, dtype=np.intp)
    cum[0] = 0
    cum[-1] = T
    cum[1:-1] = s.searchsorted(line_ends)
    per_line = cum[1:] - cum[:-1]
    if not (per_line * (per_line - C) == 0).all():
        return None
    if T == 0:
        return 0, L
    first = p.take(s)
    signed = first < 46  # '+' or '-' (the other characters are '.' and digits)
    n = e - s
    n -= signed  # characters after the sign
    w = words[start - 8 : stop].take(
        e
    )  # the token's last eight characters (take copies its source if unaligned: a slice)
    w ^= _ZEROS  # digits 0..9, '.' 0x1e, '+' 0x1b, '-' 0x1d, whitespace 0x10, 0x39, 0x3a, 0x3d
    try:
        w &= _KEEP.take(n)  # the token after its sign (an IndexError: some are longer than 8)
        long = None
    except IndexError:
        long = np.flatnonzero(n > 8)
        w &= _KEEP.take(np.minimum(n, 8))
    one = w & _BIT4  # bit 4 of its non-digits
    one >>= _U64(4)  # (bit 0)
    if _popcount(one).max() > 1:
        return None  # two dots, or a dot and a sign inside
    below = one - _U64(1)  # the bytes below its dot (all of them without a dot)
    hasdot = one != 0
    if (n <= hasdot).any():
        return None  # no digit ('', '-', '.', '-.')
    dots = np.count_nonzero(hasdot)  # a dot, or a sign after the first character (checked below)
    up = w >> _U64(8)
    w ^= up
    w &= below
    w ^= up  # bytes above the dot moved one down over it (a 0 enters at the top)
    m = _swar8(w)
    j = _popcount(below).astype(np.intp)
    j += _SIGN_INDEX.take(first)
    res = out[done : done + T]
    try:
        div = _DIVISOR.take(j)
    except IndexError:
        return None  # a token starts with another character
    np.divide(m.view(np.int64), div, out=res)
    if long is not None:
        if n[long].max() > 16:
            return None
        nl = n[long]
        got = _long_decimals(words, e[long] + start, nl, first[long] == 45)
        if got is None:
            return None
        dots += got[1] - np.count_nonzero(hasdot[long])
        res[long] = got[0]
        # signs: only a token's first character
        if np.count_nonzero(signed) != np.count_nonzero(p == 45) + np.count_nonzero(p == 43):
            return None
    # every dot is its token's only non-digit (and so no sign hides inside a short token)
    if dots != np.count_nonzero(p == 46):
        return None
    return T, L
