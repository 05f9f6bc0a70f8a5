"""Tests of the bulk MOTION conversion of charanim_usd.anim.bvh.decimals and of messy, held-out BVH inputs.

The bulk path (:func:`decimals.plain_decimals`) only runs on MOTION blocks of at least
``fast._BULK_MIN`` characters, so every text here is large enough to take it. Every result is compared
with ``float()`` (bit for bit, sign of zero included) or with the line-by-line reference parser
(same result or the same ``file:line`` error).
"""

from __future__ import annotations

import os
import re
import tempfile

import numpy as np
import pytest

from charanim_usd.anim.bvh import decimals, fast, parse_bvh, parser, read_bvh
from charanim_usd.errors import BVHParseError

HEAD = """HIERARCHY
ROOT A
{
\tOFFSET 1 2 3
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT B
\t{
\t\tOFFSET 0 1 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT C
\t\t{
\t\t\tOFFSET 0 0 2
\t\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 1 0 0
\t\t\t}
\t\t}
\t}
}
MOTION
"""
C = 12


@pytest.fixture(autouse=True)
def _bulk_for_every_size(monkeypatch):
    """Every MOTION block of these tests takes the bulk path (by default only blocks >= 28 KB do)."""
    monkeypatch.setattr(fast, "_BULK_MIN", 0)


HEAD_LINES = HEAD.count("\n")  # lines before "Frames:"


def _rows(frames, seed=0):
    rng = np.random.default_rng(seed)
    vals = rng.uniform(-200, 200, size=(frames, C))
    vals[rng.random(vals.shape) < 0.1] = 0.0
    return [" ".join(f"{v:.4f}" for v in row) for row in vals]


def _text(rows, frames=None, frame_time="Frame Time: 0.0333333", eol="\n", final_eol=True):
    frames = len(rows) if frames is None else frames
    lines = HEAD.split("\n")[:-1] + [f"Frames: {frames}", frame_time] + rows
    return eol.join(lines) + (eol if final_eol else "")


def _floats(rows):
    return np.array([[float(t) for t in r.split()] for r in rows if r.strip()])


def _same_bits(a, b):
    np.testing.assert_array_equal(a, b)
    assert (np.signbit(a) == np.signbit(b)).all()


@pytest.fixture(autouse=True)
def _head_only_for_every_size(monkeypatch):
    """read_bvh decodes only the lines up to 'Frame Time' of every ASCII file (by default of files > 32 KB)."""
    monkeypatch.setattr(parser, "_HEAD_ONLY", 0)


def _read_as_file(text, path, position_mode):
    """read_bvh of ``text`` written to a file, errors reported under ``path``."""
    with tempfile.TemporaryDirectory() as tmp:
        f = os.path.join(tmp, "messy.bvh")
        with open(f, "wb") as fh:
            fh.write(text.encode("utf-8"))
        try:
            return read_bvh(f, position_mode)
        except BVHParseError as e:
            raise BVHParseError(
                path,
                e.line,
                str(e).replace(f, path).split(": ", 1)[1]
                if e.line is None
                else str(e).split(f"{f}:{e.line}: ", 1)[1],
            ) from None


def _outcome(fn, text):
    try:
        return ("ok", fn(text, "messy.bvh", "auto"))
    except BVHParseError as e:
        return ("error", str(e), e.line)


def _same_as_reference(text):
    """parse_bvh gives the reference parser's result or exactly its error; the outcome."""
    got, want = _outcome(parse_bvh, text), _outcome(parser.parse_bvh_reference, text)
    assert got[0] == want[0], (got, want)
    from_file = _outcome(_read_as_file, text)  # read_bvh: the file's bytes, its head only decoded
    assert from_file[0] == want[0], (from_file, want)
    if from_file[0] == "ok":
        _same_bits(from_file[1].motion, want[1].motion)
        assert from_file[1].line_count == want[1].line_count
    else:
        assert from_file == want
    if got[0] == "ok":
        _same_bits(got[1].motion, want[1].motion)
        assert got[1].line_count == want[1].line_count
        assert got[1].joint_names == want[1].joint_names
        np.testing.assert_array_equal(got[1].offsets, want[1].offsets)
    else:
        assert got == want
    return got


# ---------------------------------------------------------------------- the bulk converter itself
def _random_tokens(n, rng):
    toks = []
    for _ in range(n):
        nd = int(rng.integers(1, 16))
        digs = "".join(rng.choice(list("0123456789"), nd))
        d = int(rng.integers(-1, nd + 1))  # dot position, -1: none
        t = digs if d < 0 else digs[:d] + "." + digs[d:]
        toks.append(str(rng.choice(["", "-", "+"])) + t)
    return toks


def test_plain_decimals_bit_identical_to_float():
    rng = np.random.default_rng(1)
    toks = _random_tokens(60_000, rng) + [
        "0",
        "-0",
        "-0.000000",
        ".5",
        "5.",
        "-.5",
        "+7",
        "00012.50",
        "9007199254740991",
    ]
    toks += ["123456789012345.", ".000000000000001", "-99999999.9999999", "12345678", "1234567.8", ".1234567"]
    k = len(toks) // 4 * 4
    toks = toks[:k]
    rows = [" ".join(toks[i : i + 4]) for i in range(0, k, 4)]
    raw = ("\n".join(rows) + "\n").encode()
    values, newlines = decimals.plain_decimals(raw, k, 4)
    _same_bits(values, np.array([float(t) for t in toks]))
    assert newlines == len(rows)
    # pieces of whole lines: a small piece size gives the same numbers
    old = decimals._PIECE
    try:
        decimals._PIECE = 97
        _same_bits(decimals.plain_decimals(raw, k, 4)[0], values)
    finally:
        decimals._PIECE = old


@pytest.mark.parametrize(
    "token",
    [
        "1e5",
        "1E-3",
        "nan",
        "inf",
        "1.2.3",
        "--1",
        "+-1",
        "1-2",
        "1+",
        ".",
        "-",
        "+",
        "-.",
        "12345678901234567",
        "9007199254740993",
        "0x10",
        "1_0",
        "\u0663",
        "1234567-89.5",
        "12345678.-1",
        "-1234567.8+",
        "5.-",
        "1.-",
    ],
)
def test_plain_decimals_declines_other_spellings(token):
    rows = _rows(400)
    rows[123] = rows[123].split(" ", 1)[1] + " " + token  # one value replaced, at the line's end
    raw = "\n".join(rows).encode("utf-8")
    if token.isascii() and not raw.translate(None, decimals.PLAIN_CHARS):
        assert decimals.plain_decimals(raw, 400 * C, C) is None
    # the whole parser: the reference outcome (loadtxt for valid spellings, else the file:line error)
    out = _same_as_reference(_text(rows))
    if token in ("1e5", "1E-3", "9007199254740993", "12345678901234567"):
        assert out[0] == "ok" and out[1].motion[123, -1] == float(token)
    else:
        assert out[0] == "error" and out[2] == HEAD_LINES + 2 + 124


def test_plain_decimals_declines_wrong_counts_and_lone_cr():
    rows = _rows(300)
    raw = "\n".join(rows).encode()
    assert decimals.plain_decimals(raw, 300 * C, C) is not None
    assert decimals.plain_decimals(raw, 300 * C, C - 1) is None  # lines of C values, not C - 1
    assert decimals.plain_decimals(raw, 299 * C, C) is None  # more values than expected
    moved = rows[:10] + [rows[10] + " " + rows[11].split(" ", 1)[0], rows[11].split(" ", 1)[1]] + rows[12:]
    assert decimals.plain_decimals("\n".join(moved).encode(), 300 * C, C) is None  # same total, ragged lines
    assert decimals.plain_decimals("\r".join(rows).encode(), 300 * C, C) is None  # lone CR: a line end


def test_plain_decimals_in_place_after_a_header():
    # the block at the end of the file's bytes: read in place, the header's letters and CRs ignored
    rows = _rows(300)
    block = ("\n".join(rows) + "\n").encode()
    header = b"HIERARCHY\rROOT x{\r\nFrame Time: 0.0333333\n"
    ref = decimals.plain_decimals(block, 300 * C, C)
    got = decimals.plain_decimals(header + block, 300 * C, C, len(header))
    _same_bits(got[0], ref[0])
    assert got[1] == ref[1] == 300
    # other characters and a lone CR are still found in the block, and only there
    for bad in (b"1.5x", b"1.5\r2.5"):
        edited = header + block.replace(rows[7].split(" ")[0].encode(), bad, 1)
        assert decimals.plain_decimals(edited, 300 * C, C, len(header)) is None
    # no final line end: copied with padding, same numbers
    got = decimals.plain_decimals(header + block[:-1], 300 * C, C, len(header))
    _same_bits(got[0], ref[0])


def test_real_files_take_the_bulk_path(realdata):
    for f in sorted((realdata / "bvh").glob("*.bvh")):
        text = f.read_bytes().decode("utf-8")
        m = read_bvh(f)
        block = text[text.index("Frame Time") :].split("\n", 1)[1]
        if len(block) < fast._BULK_MIN:
            continue
        got = decimals.plain_decimals(block.encode(), m.motion.size, m.motion.shape[1])
        assert got is not None, f.name
        _same_bits(got[0].reshape(m.motion.shape), parser.parse_bvh_reference(text, str(f)).motion)


# ---------------------------------------------------------------------- messy, held-out inputs
def test_long_blocks_parse_like_the_reference_under_edits():
    """Random edits of the MOTION data of large texts: the reference result or its exact error."""
    rng = np.random.default_rng(11)
    valid = ["0.5", "-12", "+.5", "1e-3", "7.", "-0"]  # replacing a value keeps the text valid
    invalid = ["nan", "-inf", "1.2.3", "x", "0.5 0.5", "-", "1_0", ""]
    spaces = [" ", "\t", "  ", "\n", "\n\n", "\r\n", "\r", " \t "]  # after a value: valid but for CR/LF
    bases = [_text(_rows(250, seed=s), eol=e) for s, e in ((0, "\n"), (1, "\r\n"))]
    outcomes = set()
    for base in bases:
        start = base.index("Frame Time")
        start = base.index("\n", start) + 1
        spans = [(start + m.start(), start + m.end()) for m in re.finditer(r"\S+", base[start:])]
        for _ in range(60):
            text = base
            for a, b in sorted((spans[i] for i in rng.choice(len(spans), 2, replace=False)), reverse=True):
                kind = rng.integers(3)
                pool = (valid, invalid, spaces)[kind]
                tok = pool[rng.integers(len(pool))]
                text = text[:b] + tok + text[b:] if kind == 2 else text[:a] + tok + text[b:]
            outcomes.add(_same_as_reference(text)[0])
    assert outcomes == {"ok", "error"}


def test_trailing_whitespace_no_final_newline_blank_lines_tabs():
    rows = _rows(300)
    want = _floats(rows)
    messy = [r.replace(" ", "\t", 3) + (" \t " if i % 7 == 0 else "") for i, r in enumerate(rows)]
    messy.insert(100, "")
    messy.insert(200, "   \t")
    for text in (
        _text(messy, frames=300),
        _text(rows, final_eol=False),
        _text(rows, eol="\r\n", final_eol=False),
    ):
        m = _same_as_reference(text)[1]
        _same_bits(m.motion, want)
        assert fast.parse_fast(text, "messy.bvh", "auto") is not None  # all of these stay on the fast path


def test_frame_time_with_extra_spaces_reads():
    rows = _rows(300)
    for header in ("Frame Time:    0.0333333", "Frame   Time: 0.0333333", "  Frame Time:\t0.0333333   "):
        m = _same_as_reference(_text(rows, frame_time=header))[1]
        assert m.frame_time == 0.0333333
        _same_bits(m.motion, _floats(rows))


@pytest.mark.parametrize("eol", ["\n", "\r\n"])
def test_frame_count_larger_or_smaller_than_the_data(eol):
    rows = _rows(300)
    first_data = HEAD_LINES + 3  # 1-based line of frame 0
    with pytest.raises(BVHParseError) as e:
        parse_bvh(_text(rows, frames=301, eol=eol), path="long.bvh")
    assert (
        str(e.value).startswith("long.bvh:") and "truncated MOTION" in str(e.value) and "301" in str(e.value)
    )
    with pytest.raises(BVHParseError) as e:
        parse_bvh(_text(rows, frames=299, eol=eol), path="long.bvh")
    assert e.value.line == first_data + 299 and "more frame lines than 'Frames: 299'" in str(e.value)
    assert str(e.value).startswith(f"long.bvh:{first_data + 299}: ")


def test_values_split_across_lines_are_an_error():
    """A frame is one line: a frame broken over two lines is refused, naming its first line."""
    rows = _rows(300)
    a, b = rows[40].split(" ", 6)[:6], rows[40].split(" ", 6)[6]
    split = rows[:40] + [" ".join(a), b] + rows[41:]
    with pytest.raises(BVHParseError) as e:
        parse_bvh(_text(split, frames=300), path="split.bvh")
    assert e.value.line == HEAD_LINES + 3 + 40
    assert "frame 40: too few values: expected 12, got 6" in str(e.value)


@pytest.mark.parametrize(
    "bad, what",
    [
        ("nan", "not finite"),
        ("-inf", "not finite"),
        ("1e999", "not finite"),
        ("1.2.3", "expected a number"),
        ("12,5", "expected a number"),
    ],
)
def test_bad_value_in_a_long_block_names_its_line(bad, what):
    rows = _rows(300)
    parts = rows[250].split()
    parts[5] = bad
    rows[250] = " ".join(parts)
    with pytest.raises(BVHParseError) as e:
        parse_bvh(_text(rows), path="bad.bvh")
    assert e.value.line == HEAD_LINES + 3 + 250 and what in str(e.value), str(e.value)
    assert str(e.value).startswith(f"bad.bvh:{HEAD_LINES + 3 + 250}: ")


def test_scientific_notation_in_a_long_block_reads_exactly():
    rows = _rows(300)
    rows = [" ".join(f"{float(t):.6e}" if i % 3 == 0 else t for i, t in enumerate(r.split())) for r in rows]
    m = _same_as_reference(_text(rows))[1]
    _same_bits(m.motion, _floats(rows))


@pytest.mark.parametrize(
    "token", ["1_0", "\u0663", "1e2", "-.5", "nan", "inf", "1e999", "abc", "1}", "{", "CHANNELS"]
)
@pytest.mark.parametrize("where", ["\t\tOFFSET 0 1 0", "\t\t\t\tOFFSET 1 0 0"])
def test_offset_spellings_read_like_the_reference(token, where):
    # any token float() reads as a finite number is an OFFSET value, in a joint and in an End Site
    text = _text(_rows(5)).replace(where, where.replace(" 1 ", f" {token} "), 1)
    assert text != _text(_rows(5))
    out = _same_as_reference(text)
    if token in ("1_0", "\u0663", "1e2", "-.5"):
        assert out[0] == "ok"
        m = out[1]
        read = m.offsets[1] if where.count("\t") == 2 else m.end_sites[2][0]
        np.testing.assert_array_equal(
            read, [0, float(token), 0] if where.count("\t") == 2 else [float(token), 0, 0]
        )
    else:
        assert out[0] == "error"


def test_plain_decimals_declines_every_other_byte_anywhere():
    # the characters are checked per token and by counts (no whole-block translate): every byte value
    # outside digits, '.', '+', '-', space, tab, CR and LF is declined at a token's start, inside a
    # short or a long token, at its end and in place of a space; in place after a header and copied
    rows = _rows(300)
    header = b"HIERARCHY\nFrame Time: 0.0333333\n"
    first, rest = rows[7].split(" ", 1)
    allowed = set(decimals.PLAIN_CHARS)
    spots = [
        b"%s12.5",
        b"-1%s2.5",
        b"-12.5%s",
        b"-12345%s6789.25",
        b"%s123456789.25",
        b"-12345678.%s5",
        b"-1%s",
        b"12%s456789",
        b"123456789%s",
        b"1.23456789%s",
        b"000000001%s2",
    ]
    checked = 0
    for byte in range(256):
        ch = bytes([byte])
        edits = [(spot % ch).decode("latin-1") + " " + rest for spot in spots] + [
            first + ch.decode("latin-1") + rest
        ]
        for line in edits:
            block = ("\n".join(rows[:7] + [line] + rows[8:]) + "\n").encode("latin-1")
            for got in (
                decimals.plain_decimals(header + block, 300 * C, C, len(header)),
                decimals.plain_decimals(block[:-1], 300 * C, C),
            ):
                if byte in b"0123456789" and line is not edits[-1]:  # a digit: read (the test can fail)
                    assert got is not None and got[0][7 * C] == float(line.split()[0])
                elif byte not in allowed:
                    assert got is None, (byte, line[:20])
                    checked += 1
    assert checked == 2 * len(edits) * (256 - len(allowed))


def test_swar_popcount_counts_bits_as_python_does():
    """The numpy < 2 stand-in for ``np.bitwise_count``: every uint64 edge value and 2000 random ones
    against ``int.bit_count``."""
    from charanim_usd.anim.bvh.decimals import _swar_popcount

    rng = np.random.default_rng(7)
    values = rng.integers(0, 2**63, 2000, dtype=np.uint64) * np.uint64(2) + rng.integers(0, 2, 2000).astype(
        np.uint64
    )
    edges = [0, 1, 2**63, 2**64 - 1, 0x5555555555555555, 0xAAAAAAAAAAAAAAAA, 0x0101010101010101]
    values = np.concatenate([values, np.array(edges, dtype=np.uint64)])
    got = _swar_popcount(values)
    assert got.dtype == np.uint8
    assert got.tolist() == [int(v).bit_count() for v in values.tolist()]
