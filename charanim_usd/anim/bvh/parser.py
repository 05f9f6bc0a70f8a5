"""Reading BVH files: :func:`read_bvh` and :func:`parse_bvh`, and the line-by-line reference parser.

Both entry points try the fast path (:mod:`charanim_usd.anim.bvh.fast`) first; it returns a result
only when it is certain to equal the reference parser's. Everything else (every malformed file, and
valid but unusual spellings: lower-case keywords, names with spaces, a brace glued to a name...)
goes to the reference parser of this module, which produces the result or the ``file:line`` error.
"""

from __future__ import annotations

import math
import os
import stat
import warnings
from pathlib import Path

import numpy as np

from charanim_usd.anim.bvh.fast import parse_fast
from charanim_usd.anim.bvh.model import CANONICAL, CHANNEL_NAMES, POSITION_MODES, BVHMotion
from charanim_usd.anim.bvh.positions import detect_position_modes
from charanim_usd.errors import BVHParseError
from charanim_usd.limits import (
    MAX_BVH_DEPTH,
    MAX_BVH_FRAMES,
    MAX_BVH_JOINTS,
    MAX_BVH_VALUE,
    MAX_FPS,
    MIN_FPS,
    limit,
)

__all__ = ["read_bvh", "parse_bvh", "parse_bvh_reference"]

#: files larger than this (bytes) are decoded only up to the MOTION data by the fast path of read_bvh
_HEAD_ONLY = 32_768


def read_bvh(path, position_mode: str = "auto") -> BVHMotion:
    """Read a BVH file.

    Parameters
    ----------
    path : str or path-like
    position_mode : {"auto", "replace", "delta"}
        How position channels combine with ``OFFSET``; ``"auto"`` decides per joint
        (:func:`~charanim_usd.anim.bvh.positions.detect_position_modes`). The choice is recorded in
        ``BVHMotion.position_modes``.

    Returns
    -------
    BVHMotion

    Raises
    ------
    BVHParseError
        The file cannot be read or is malformed (message ``file:line: what was expected``).
    ValueError
        ``position_mode`` is not one of :data:`POSITION_MODES`.
    """
    name = path if type(path) is str else str(Path(path))  # Path(): a TypeError for what is not a path
    try:
        st = os.stat(name)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO or a device)"
            raise BVHParseError(str(path), None, f"is {kind}; expected a BVH file")
        with open(name, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise BVHParseError(str(path), None, f"cannot read file: {exc.strerror or exc}") from None
    except MemoryError:
        raise BVHParseError(str(path), None, "out of memory reading the file") from None
    if position_mode not in POSITION_MODES:
        raise ValueError(f"position_mode must be one of {POSITION_MODES}, got {position_mode!r}")
    if len(raw) > _HEAD_ONLY and raw.isascii():
        # a large ASCII file: the fast path decodes only the lines up to 'Frame Time' (the MOTION block
        # is read from the bytes); whenever it declines, the whole text is decoded as usual
        end = raw.find(b"Frame Time")
        end = raw.find(b"\n", end) if end >= 0 else -1
        if end >= 0:
            fast = parse_fast(raw[: end + 1].decode("ascii"), str(path), position_mode, raw)
            if fast is not None:
                return fast
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
        raw = None
    ascii_raw = raw if raw is not None and len(raw) == len(text) else None
    fast = parse_fast(text, str(path), position_mode, ascii_raw)
    if fast is not None:
        return fast
    return parse_bvh_reference(text, str(path), position_mode)


def parse_bvh(text: str, path: str = "<string>", position_mode: str = "auto") -> BVHMotion:
    """Parse BVH text (see :func:`read_bvh`; ``path`` only names the source in errors)."""
    if position_mode not in POSITION_MODES:
        raise ValueError(f"position_mode must be one of {POSITION_MODES}, got {position_mode!r}")
    fast = parse_fast(text, path, position_mode)
    if fast is not None:
        return fast
    return parse_bvh_reference(text, path, position_mode)


def parse_bvh_reference(text: str, path: str = "<string>", position_mode: str = "auto") -> BVHMotion:
    """The line-by-line parser: the reference for every result and every error message.

    :func:`parse_bvh` runs it whenever its fast path declines a text (any malformed or unusual
    file), so errors always come from here, with the line numbers of the text after CRLF/CR
    normalisation. Same parameters, result and exceptions as :func:`parse_bvh`.
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    first, motion_line = _locate_blocks(lines, path)
    hier = _Hierarchy(lines, first, motion_line, path)
    hier.read_roots()
    if motion_line is None:
        hier.fail(len(lines), "truncated file: expected 'MOTION' after the HIERARCHY")
    F, frame_time, data_start = _motion_header(lines, motion_line, path)
    C = sum(len(c) for c in hier.channels)
    motion = _motion_values(lines, data_start, F, C, path)
    J = len(hier.names)
    starts = np.zeros(J, dtype=int)
    if J:
        starts[1:] = np.cumsum([len(c) for c in hier.channels])[:-1]
    offsets = np.array(hier.offsets, dtype=np.float64).reshape(J, 3)
    if position_mode == "auto":
        modes = detect_position_modes(offsets, hier.channels, starts, motion)
    else:
        modes = [position_mode if any(c.endswith("position") for c in ch) else None for ch in hier.channels]
    return BVHMotion(
        path=path,
        joint_names=hier.names,
        parents=np.array(hier.parents, dtype=int),
        offsets=offsets,
        channels=hier.channels,
        rotation_orders=hier.orders,
        end_sites={j: np.array(v, dtype=np.float64) for j, v in hier.end_sites.items()},
        frame_time=frame_time,
        motion=motion,
        channel_start=starts,
        position_modes=modes,
        line_count=len(lines),
    )


def _locate_blocks(lines, path):
    """Index of the ``HIERARCHY`` line and of the ``MOTION`` line (None if there is none).

    Keywords are case-sensitive in practice; any case is accepted.
    """
    first = 0
    while first < len(lines) and not lines[first].strip():
        first += 1
    if first == len(lines):
        raise BVHParseError(path, None, "empty file, expected 'HIERARCHY'")
    head = lines[first].split()
    if head[0].upper() != "HIERARCHY":
        raise BVHParseError(path, first + 1, f"expected 'HIERARCHY', got {head[0]!r}")
    motion_line = None
    for i in range(first + 1, len(lines)):
        s = lines[i].lstrip()
        if s[:6].upper() == "MOTION" and (len(s) == 6 or s[6].isspace()):
            motion_line = i
            break
    if len(head) > 1:
        raise BVHParseError(path, first + 1, f"unexpected {head[1]!r} after 'HIERARCHY'")
    return first, motion_line


class _Hierarchy:
    """Token reader of a HIERARCHY block (the reference parser's first half).

    The tokens are the whitespace tokens of the lines after ``HIERARCHY`` up to ``MOTION`` (or the end
    of the text), each with its 1-based line number. :meth:`read_roots` fills the joint tables.
    """

    def __init__(self, lines, first, motion_line, path):
        hier_stop = motion_line if motion_line is not None else len(lines)
        self.toks = [(tok, i + 1) for i in range(first, hier_stop) for tok in lines[i].split()][1:]
        self.n = len(self.toks)
        self.pos = 0
        self.path = path
        self.motion_line = motion_line
        self.last_line = hier_stop if hier_stop > first else first + 1
        self.names: list = []
        self.parents: list = []
        self.offsets: list = []
        self.channels: list = []
        self.orders: list = []
        self.end_sites: dict = {}
        self.name_line: dict = {}
        self.max_depth = int(limit(MAX_BVH_DEPTH))
        self.max_joints = int(limit(MAX_BVH_JOINTS))
        self.max_value = float(limit(MAX_BVH_VALUE))

    def fail(self, line, msg):
        raise BVHParseError(self.path, line, msg)

    def _end_line(self):
        """Line named when the HIERARCHY tokens run out."""
        return self.last_line if self.motion_line is None else self.motion_line + 1

    def take(self, what):
        if self.pos >= self.n:
            where = "'MOTION'" if self.motion_line is not None else "end of file"
            self.fail(self._end_line(), f"expected {what}, got {where}")
        tok = self.toks[self.pos]
        self.pos += 1
        return tok

    def expect(self, word):
        tok, line = self.take(repr(word))
        if tok != word and tok.upper() != word.upper():
            self.fail(line, f"expected {word!r}, got {tok!r}")
        return line

    def read_floats(self, k, what):
        chunk = self.toks[self.pos : self.pos + k]
        try:
            vals = [float(t) for t, _ in chunk]
            if len(vals) == k and all(abs(v) <= self.max_value for v in vals):
                self.pos += k
                return vals
        except ValueError:
            pass
        vals = []
        for _ in range(k):  # slow path: name the culprit
            tok, line = self.take(what)
            try:
                v = float(tok)
            except ValueError:
                self.fail(line, f"expected a number for {what}, got {tok!r}")
            if not math.isfinite(v):
                self.fail(line, f"{what} is not finite: {tok!r}")
            if abs(v) > self.max_value:
                self.fail(
                    line, f"{what} value {v:g} is beyond +-{self.max_value:g} (CHARANIM_{MAX_BVH_VALUE})"
                )
            vals.append(v)
        return vals  # pragma: no cover

    def read_roots(self):
        """Read every ``ROOT`` and its joints."""
        if self.pos >= self.n:
            self.fail(self.last_line, "missing ROOT: expected 'ROOT', got end of HIERARCHY")
        tok, line = self.toks[self.pos]
        if tok.upper() != "ROOT":
            self.fail(line, f"expected 'ROOT', got {tok!r}")
        while self.pos < self.n:
            tok, line = self.take("'ROOT'")
            if tok.upper() != "ROOT":
                if tok == "}":
                    self.fail(line, "unbalanced braces: '}' without a matching '{'")
                self.fail(line, f"expected 'ROOT' or 'MOTION', got {tok!r}")
            self.node(-1, line, False)

    def _node_name(self, kw_line, is_end):
        """The name on the keyword's line (names may contain spaces), up to a '{'; None for an End Site."""
        toks, n = self.toks, self.n
        if is_end:
            # "End Site" (the word after End is normally "Site"; tolerate anything on that line)
            while self.pos < n and toks[self.pos][1] == kw_line and toks[self.pos][0] != "{":
                self.pos += 1
            return None
        parts = []
        while self.pos < n and toks[self.pos][1] == kw_line and toks[self.pos][0] != "{":
            parts.append(toks[self.pos][0])
            self.pos += 1
        if not parts:
            self.fail(kw_line, "expected a joint name")
        name = " ".join(parts)
        if name in self.name_line:
            self.fail(
                kw_line, f"duplicate joint name {name!r} (first defined on line {self.name_line[name]})"
            )
        self.name_line[name] = kw_line
        return name

    def _channel_list(self, name):
        """``CHANNELS n name...``: (the channel names in canonical capitalisation, n)."""
        tok, line = self.take("'CHANNELS'")
        if tok.upper() != "CHANNELS":
            self.fail(line, f"expected 'CHANNELS', got {tok!r}")
        tok, line = self.take("channel count")
        try:
            count = int(tok)
        except ValueError:
            self.fail(line, f"expected a channel count, got {tok!r}")
        if count < 0 or count > 6:
            self.fail(line, f"channel count must be 0..6, got {count}")
        chans = []
        for i in range(count):
            tok, cline = self.take(f"{count} channel names")
            key = tok.lower()
            if key not in CHANNEL_NAMES:
                if tok.upper() in ("JOINT", "END", "}", "{", "ROOT", "OFFSET", "CHANNELS"):
                    self.fail(
                        cline,
                        f"channel count mismatch: CHANNELS {count} lists only {i} channel names, got {tok!r}",
                    )
                self.fail(cline, f"unknown channel name {tok!r} (expected X/Y/Z position/rotation)")
            canon = CANONICAL[list(CHANNEL_NAMES).index(key)]
            if canon in chans:
                self.fail(cline, f"channel {canon} listed twice for joint {name!r}")
            chans.append(canon)
        return chans, count

    def node(self, parent, kw_line, is_end, depth=0):
        """Read one ``ROOT``/``JOINT`` (with its children, recursively) or ``End Site`` after its keyword."""
        if depth > self.max_depth:
            self.fail(
                kw_line, f"the hierarchy is more than {self.max_depth} joints deep (CHARANIM_{MAX_BVH_DEPTH})"
            )
        if len(self.names) >= self.max_joints:
            self.fail(kw_line, f"more than {self.max_joints} joints (CHARANIM_{MAX_BVH_JOINTS})")
        name = self._node_name(kw_line, is_end)
        self.expect("{")
        tok, line = self.take("'OFFSET'")
        if tok.upper() != "OFFSET":
            self.fail(line, f"expected 'OFFSET', got {tok!r}")
        off = self.read_floats(3, "OFFSET")
        if is_end:
            self.end_sites.setdefault(parent, []).append(off)
            tok, line = self.take("'}'")
            if tok != "}":
                self.fail(line, f"expected '}}' closing End Site, got {tok!r}")
            return
        j = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        self.offsets.append(off)
        chans, count = self._channel_list(name)
        self.channels.append(chans)
        self.orders.append("".join(c[0] for c in chans if c.endswith("rotation")))
        while True:
            if self.pos >= self.n:
                self.fail(
                    self._end_line(),
                    f"unbalanced braces: joint {name!r} (line {self.name_line[name]}) is not closed with '}}'",
                )
            tok, line = self.take("'JOINT', 'End Site' or '}'")
            up = tok.upper()
            if up == "JOINT":
                self.node(j, line, False, depth + 1)
            elif up == "END":
                self.node(j, line, True, depth + 1)
            elif tok == "}":
                return
            elif tok.lower() in CHANNEL_NAMES:
                self.fail(
                    line, f"channel count mismatch: CHANNELS {count} but more channel names follow ({tok!r})"
                )
            else:
                self.fail(line, f"expected 'JOINT', 'End Site' or '}}', got {tok!r}")


def _motion_header(lines, motion_line, path):
    """``Frames:`` and ``Frame Time:`` after the ``MOTION`` line: (F, frame time, first data line index)."""

    def header(i, key):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise BVHParseError(path, len(lines), f"truncated MOTION: expected '{key}', got end of file")
        s = lines[i].strip()
        k = s.find(":")
        label = s[:k] if k >= 0 else s
        if k < 0 or " ".join(label.split()).lower() != key.lower():
            raise BVHParseError(path, i + 1, f"expected '{key}:', got {s[:40]!r}")
        return i, s[k + 1 :].strip()

    i, value = header(motion_line + 1, "Frames")
    try:
        F = int(value)
    except ValueError:
        raise BVHParseError(
            path, i + 1, f"expected an integer frame count after 'Frames:', got {value!r}"
        ) from None
    if F < 0:
        raise BVHParseError(path, i + 1, f"frame count must be >= 0, got {F}")
    max_frames = limit(MAX_BVH_FRAMES)
    if max_frames < F:
        raise BVHParseError(
            path, i + 1, f"Frames: {F} is more than {max_frames:g} (CHARANIM_{MAX_BVH_FRAMES})"
        )
    i, value = header(i + 1, "Frame Time")
    try:
        frame_time = float(value)
    except ValueError:
        raise BVHParseError(path, i + 1, f"expected a number after 'Frame Time:', got {value!r}") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BVHParseError(path, i + 1, f"frame time must be a positive number, got {value[:40]!r}")
    bounds = frame_time_bounds()
    if not bounds[0] <= frame_time <= bounds[1]:
        raise BVHParseError(
            path,
            i + 1,
            f"Frame Time {frame_time:g} s is outside {bounds[0]:g} .. {bounds[1]:g} s "
            f"(CHARANIM_{MAX_FPS} / CHARANIM_{MIN_FPS} set the frame rate's bounds)",
        )
    return F, frame_time, i + 1


def frame_time_bounds() -> tuple:
    """The shortest and longest frame time accepted: 1 / the MAX_FPS and MIN_FPS limits (s)."""
    return 1.0 / limit(MAX_FPS), 1.0 / limit(MIN_FPS)


def _motion_values(lines, data_start, F, C, path):
    """The (F, C) frame values of the lines from ``data_start``, in bulk.

    numpy's C loadtxt parses every line at once and refuses ragged rows; on any failure the per-line
    scan (:func:`_scan_motion`) names the first bad line.
    """
    values = None
    if F == 0:
        _scan_motion(lines, data_start, F, C, path)  # raises on any frame line
        values = np.zeros((0, C))
    else:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                values = np.loadtxt(lines[data_start:], dtype=np.float64, comments=None, ndmin=2)
        except (ValueError, UserWarning):
            values = None
    if values is None or values.shape != (F, C):
        _scan_motion(lines, data_start, F, C, path)
        raise BVHParseError(  # pragma: no cover
            path, data_start + 1, f"MOTION data does not hold {F} frames of {C} values"
        )
    top = limit(MAX_BVH_VALUE)
    if not (np.abs(values) <= top).all():
        bad = np.argwhere(~(np.abs(values) <= top))[0]
        row_lines = [k for k in range(data_start, len(lines)) if lines[k].strip()]
        raise BVHParseError(
            path,
            row_lines[bad[0]] + 1,
            f"frame {bad[0]}: value {bad[1] + 1} is {values[bad[0], bad[1]]:g} (not finite, or beyond "
            f"+-{top:g}: CHARANIM_{MAX_BVH_VALUE})",
        )
    return values


def _scan_motion(lines, data_start, F, C, path):
    """Slow path: find the first bad MOTION line and raise :class:`BVHParseError` naming it."""
    frame = 0
    for k in range(data_start, len(lines)):
        toks = lines[k].split()
        if not toks:
            continue
        if frame >= F:
            raise BVHParseError(path, k + 1, f"more frame lines than 'Frames: {F}'")
        for t in toks:
            try:
                # float() reads "1_0" and "\u0663" (3), numpy's reader does not
                if "_" in t or not t.isascii():
                    raise ValueError(t)
                float(t)
            except ValueError:
                raise BVHParseError(path, k + 1, f"frame {frame}: expected a number, got {t!r}") from None
        if len(toks) != C:
            what = "too few" if len(toks) < C else "too many"
            raise BVHParseError(path, k + 1, f"frame {frame}: {what} values: expected {C}, got {len(toks)}")
        frame += 1
    if frame < F:
        raise BVHParseError(path, len(lines), f"truncated MOTION: 'Frames: {F}' but only {frame} frame lines")
