"""The fast path of the BVH reader: files written the usual way, in a few C-level passes.

One regular expression reads the HIERARCHY, and :func:`numpy.loadtxt` or the bulk conversion of
:mod:`charanim_usd.anim.bvh.decimals` reads the MOTION data, with no line bookkeeping.
:func:`parse_fast` returns a result only when it is certain to equal the reference parser's
(:mod:`charanim_usd.anim.bvh.parser`), and None otherwise: every token must be followed by
whitespace (the reference splits lines into whitespace tokens), keywords are spelled exactly, frame
values and the frame time are plain ASCII decimals (what ``float()`` and numpy parse identically),
OFFSET values are any token ``float()`` reads as a finite number (as in the reference parser), and a
name is one token on its keyword's line.
"""

from __future__ import annotations

import math
import re
import warnings

import numpy as np

from charanim_usd.anim.bvh.decimals import plain_decimals
from charanim_usd.anim.bvh.model import AXES, BVHMotion
from charanim_usd.anim.bvh.positions import position_modes_of_columns
from charanim_usd.limits import MAX_BVH_DEPTH, MAX_BVH_FRAMES, MAX_BVH_JOINTS, MAX_BVH_VALUE, limit

__all__ = ["parse_fast"]

#: characters of MOTION data from which the bulk conversion is used: below it, the lower fixed
#: cost per call of :func:`numpy.loadtxt` wins
_BULK_MIN = 28_000
_NUM = r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_FAST_HEAD = re.compile(r"\s*HIERARCHY[ \t]*(?:\r\n?|\n)")
_FAST_MOTION_END = re.compile(r"MOTION[ \t]*(?:\r\n?|\n)")
_FAST_ITEM = re.compile(
    # ROOT/JOINT header: kind, name, offset "x y z", channel count, channel names, closing braces. The
    # offsets are any three tokens (one group: fewer groups, a faster match), converted by float()
    # as the reference parser does (a token float() refuses makes the fast path decline)
    r"(ROOT|JOINT)[ \t]+([^\s{}]+)\s+\{\s+OFFSET\s+(\S+\s+\S+\s+\S+)\s+CHANNELS\s+([0-6])\s+"
    r"((?:[XYZ](?:position|rotation)\s+)*)((?:\}\s+)*)"
    # End Site: offset "x y z", closing braces after its own
    r"|End[ \t]+Site\s+\{\s+OFFSET\s+(\S+\s+\S+\s+\S+)\s+\}\s+((?:\}\s+)*)"
    # anything else: the fast path declines the text
    r"|(\S+)"
)
_FAST_FRAMES = re.compile(
    rf"\s*Frames:[ \t]*([0-9]+)[ \t]*(?:\r\n?|\n)\s*Frame Time:[ \t]*({_NUM})[ \t]*(?:\r\n?|\n|\Z)"
)
#: channel list as written -> (count as written, channel names, rotation order, position (k, axis))
_CHANNEL_SPECS: dict = {}


def _channel_spec(written):
    """Decode one run of canonical channel names (cached); None if a channel repeats."""
    spec = _CHANNEL_SPECS.get(written)
    if spec is None:
        chans = written.split()
        if len(set(chans)) != len(chans):
            return None
        order = "".join(c[0] for c in chans if c[1] == "r")
        pos = tuple((k, AXES.index(c[0])) for k, c in enumerate(chans) if c[1] == "p")
        spec = (
            str(len(chans)),
            tuple(chans),
            order,
            pos,
            np.array([k for k, _ in pos], dtype=np.intp),
            np.array([a for _, a in pos], dtype=np.intp),
        )
        if len(_CHANNEL_SPECS) > 256:
            _CHANNEL_SPECS.clear()
        _CHANNEL_SPECS[written] = spec
    return spec


def parse_fast(text, path, position_mode, raw=None):
    """The whole parse for usual files, or None whenever the reference parser must decide.

    ``raw``: the text as ASCII bytes, if the caller has them (spares encoding the MOTION block); then
    ``text`` may be only its beginning, up to (at least) the end of the ``Frame Time`` line.
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    head = _FAST_HEAD.match(text)
    if head is None:
        return None
    has_cr = "\r" in text if raw is None else raw.find(b"\r") >= 0
    motion_kw = _find_motion_line(text, head.end(), has_cr)
    if motion_kw is None:
        return None
    names, parents, offs, channels, orders, starts = [], [], [], [], [], []
    pos_entries = []
    es_parents, es_offs = [], []
    stack = []
    total = 0
    spec_of = _CHANNEL_SPECS.get
    max_depth = int(limit(MAX_BVH_DEPTH)) + 1
    for kind, name, xyz, count, written, closing, exyz, es_closing, junk in _FAST_ITEM.findall(
        text, head.end(), motion_kw.start()
    ):
        if kind:
            if (kind == "ROOT") == bool(stack):
                return None  # ROOT inside a joint or JOINT at the top level
            spec = spec_of(written) or _channel_spec(written)
            if spec is None or spec[0] != count:
                return None
            j = len(names)
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offs.append(xyz)
            channels.append(list(spec[1]))
            orders.append(spec[2])
            starts.append(total)
            if spec[3]:
                pos_entries.append((j, total, spec))
            total += len(spec[1])
            if len(stack) >= max_depth:
                return None  # deeper than the limit: the reference parser says so
            stack.append(j)
        elif junk:
            return None
        else:
            if not stack:
                return None
            es_parents.append(stack[-1])
            es_offs.append(exyz)
            closing = es_closing
        if closing:
            n = closing.count("}")
            if n > len(stack):
                return None
            del stack[len(stack) - n :]
    if stack or not names or len(set(names)) != len(names):
        return None
    frames = _FAST_FRAMES.match(text, motion_kw.end())
    if frames is None:
        return None
    F = int(frames.group(1))
    frame_time = float(frames.group(2))
    if not (math.isfinite(frame_time) and frame_time > 0) or not _within_limits(
        F, total, len(names), len(text) if raw is None else len(raw), frames.end(), frame_time
    ):
        return None  # the reference parser names the limit
    data = frames.end()
    values, block_lines = _motion_fast(text, data, F, total, has_cr, raw)
    if values is None:
        return None

    J = len(names)
    try:
        offsets = np.array(list(map(float, " ".join(offs).split())), dtype=np.float64).reshape(J, 3)
        es = np.array(list(map(float, " ".join(es_offs).split())), dtype=np.float64).reshape(-1, 3)
    except ValueError:
        return None  # not a number
    top = limit(MAX_BVH_VALUE)
    if not ((np.abs(offsets) <= top).all() and (np.abs(es) <= top).all() and (np.abs(values) <= top).all()):
        return None  # e.g. 1e999, or past the value limit
    end_sites = {}
    if es_parents:
        rows: dict = {}
        for i, p in enumerate(es_parents):
            rows.setdefault(p, []).append(i)
        for p, r in rows.items():
            end_sites[p] = es[r[0] : r[0] + 1] if len(r) == 1 else es[r]
    if position_mode == "auto" and not pos_entries:
        modes = [None] * J
    elif position_mode == "auto":
        pj, ps, specs = zip(*pos_entries)
        counts = [len(sp[3]) for sp in specs]
        cols = np.repeat(ps, counts) + np.concatenate([sp[4] for sp in specs])
        axes = np.concatenate([sp[5] for sp in specs])
        modes = position_modes_of_columns(offsets, values, cols, np.repeat(pj, counts), axes, J)
    else:
        modes = [None] * J
        for j, _, _ in pos_entries:
            modes[j] = position_mode
    # lines of the text with CRLF and CR read as line ends, like the reference parser
    line_count = text.count("\n", 0, data) + block_lines
    if has_cr:
        line_count += text.count("\r", 0, data) - text.count("\r\n", 0, data)
    return BVHMotion(
        path=path,
        joint_names=names,
        parents=np.array(parents, dtype=int),
        offsets=offsets,
        channels=channels,
        rotation_orders=orders,
        end_sites=end_sites,
        frame_time=frame_time,
        motion=values,
        channel_start=np.array(starts, dtype=int),
        position_modes=modes,
        line_count=line_count,
    )


def _within_limits(F, C, J, size, data, frame_time) -> bool:
    """Whether the header's figures are within the limits, and F frames of C values fit in the bytes
    after ``data`` (each value needs at least two bytes): checked before anything is allocated."""
    from charanim_usd.anim.bvh.parser import frame_time_bounds

    low, high = frame_time_bounds()
    max_frames, max_joints = limit(MAX_BVH_FRAMES), limit(MAX_BVH_JOINTS)
    if max_frames < F or max_joints < J or not low <= frame_time <= high:
        return False
    return F * max(C, 1) * 2 <= size - data + 2 or C == 0


def _find_motion_line(text, start, has_cr):
    """Match of the first line after ``start`` holding only ``MOTION``, or None."""
    pos = text.find("MOTION", start)
    while pos >= 0:
        line_start = text.rfind("\n", 0, pos)
        if has_cr:
            line_start = max(line_start, text.rfind("\r", 0, pos))
        if line_start >= start - 1 and (line_start == pos - 1 or text[line_start + 1 : pos].isspace()):
            return _FAST_MOTION_END.match(text, pos)
        pos = text.find("MOTION", pos + 1)
    return None


def _motion_fast(text, data, F, C, has_cr, raw=None):
    """Frame values of the block ``text[data:]`` and its line count (CRLF, CR and LF ends), or (None, 0).

    The values are an (F, C) float64 array, returned only when the block holds exactly F non-blank
    lines of C finite numbers, each as float() and :func:`numpy.loadtxt` (the reference parser's own
    reader) read them. Plain decimals (``-12.345``, the usual BVH spelling) are converted in bulk by
    :func:`plain_decimals`; any other spelling (exponents, ``nan``...) goes to loadtxt. ``raw``, if
    given, is the whole text encoded as ASCII (it spares copying and encoding the block; ``text`` may
    then be only its beginning, up to ``data`` at least).
    """
    block = None
    if F > 0 and C > 0 and (len(text) if raw is None else len(raw)) - data >= _BULK_MIN:
        begin = data
        if raw is None:
            block = text[data:]
            raw = block.encode("ascii") if block.isascii() else None
            begin = 0
        if raw is not None:
            got = plain_decimals(raw, F * C, C, begin)  # declines other characters and a lone CR
            if got is not None:
                return got[0].reshape(F, C), got[1] + 1
    if block is None:
        block = text[data:] if raw is None else raw[data:].decode("ascii")
    if has_cr and "\r" in block and block.count("\r") != block.count("\r\n"):
        block = block.replace("\r\n", "\n").replace("\r", "\n")  # a lone CR ends a line too
    if F == 0:
        return (np.zeros((0, C)) if (not block or block.isspace()) else None), block.count("\n") + 1
    if C == 0:
        return None, 0
    lines = block.split("\n")  # CRLF: the CR left at a line's end is whitespace to loadtxt
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            values = np.loadtxt(lines, dtype=np.float64, comments=None, ndmin=2)
    except (ValueError, UserWarning):
        return None, 0
    if values.shape != (F, C) or not np.isfinite(values).all():
        return None, 0
    return values, len(lines)
