"""BVH (Biovision Hierarchy) motion capture: reader and forward kinematics (numpy only).

The reader follows the BVH format as written by the common exporters (Biovision, CMU/cgspeed,
MotionBuilder, Blender, Mixamo, MakeHuman): a ``HIERARCHY`` block of ``ROOT``/``JOINT``/``End Site``
nodes with ``OFFSET`` and ``CHANNELS``, then a ``MOTION`` block with ``Frames:``, ``Frame Time:`` and
one line of channel values per frame.

Conventions
-----------
* Euler rotation channels compose in the order listed, in column-vector terms: for
  ``Zrotation Xrotation Yrotation`` the local rotation is ``R = Rz @ Rx @ Ry`` applied to a column
  vector. Angles are degrees. Several orders in one file are supported (joint by joint).
* Local transform of a joint (column-vector terms): ``T(t) @ R`` where ``t`` is the local translation.
* Matrices returned by :meth:`BVHMotion.world_transforms` follow USD's row-vector convention of
  ``notes/interfaces.md``: ``[x, y, z, 1] @ M``, translation in ``M[3, :3]``,
  ``world_child = local_child @ world_parent``.
* Quaternions are ``(w, x, y, z)`` (real part first), unit length, Hamilton product; the quaternion
  ``q`` represents the column-vector rotation ``R(q)``; the row-vector matrix is ``R(q).T``.
* Position channels: on the root (and any other joint) they are read either as the whole local
  translation replacing ``OFFSET`` (``"replace"``: Blender, Bandai Namco dataset, usdBVHAnim) or as a
  delta added to ``OFFSET`` (``"delta"``: MakeHuman). ``position_mode="auto"`` decides joint by joint
  from the data (see :func:`detect_position_modes`).
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from charanim_usd.errors import BVHParseError

__all__ = [
    "BVHMotion",
    "read_bvh",
    "parse_bvh",
    "detect_position_modes",
    "euler_to_quat",
    "quat_to_matrix",
    "quat_multiply",
    "POSITION_MODES",
    "SkelSpaceMotion",
    "to_stage_space",
    "up_axis_rotation",
    "forward_kinematics",
]

#: Accepted values of ``position_mode``.
POSITION_MODES = ("auto", "replace", "delta")

_CHANNEL_NAMES = {
    "xposition": ("position", 0),
    "yposition": ("position", 1),
    "zposition": ("position", 2),
    "xrotation": ("rotation", 0),
    "yrotation": ("rotation", 1),
    "zrotation": ("rotation", 2),
}
_CANONICAL = ["Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"]
_AXES = "XYZ"


@dataclass
class BVHMotion:
    """A parsed BVH file.

    Attributes
    ----------
    path : str
        The file read (or ``"<string>"``).
    joint_names : list of str
        Joint names in file order (``ROOT``/``JOINT``; End Sites excluded), length J.
    parents : ndarray, shape (J,), int
        Parent index of each joint, -1 for the root(s). Parents precede children.
    offsets : ndarray, shape (J, 3), float64
        ``OFFSET`` of each joint (rest local translation).
    channels : list of list of str
        Channel names per joint, as listed (canonical capitalisation, e.g. ``"Zrotation"``).
    rotation_orders : list of str
        Rotation order per joint, e.g. ``"ZXY"`` (``""`` for a joint without rotation channels,
        fewer than 3 letters where only some rotation channels exist).
    end_sites : dict of int to ndarray (k, 3)
        ``OFFSET`` of the End Site leaves of each joint that has any (leaf data, not joints).
    frame_time : float
        Seconds per frame.
    motion : ndarray, shape (F, C), float64
        Channel values, one row per frame, C = total channel count.
    channel_start : ndarray, shape (J,), int
        Column of the first channel of each joint in :attr:`motion`.
    position_modes : list of (str or None)
        ``"replace"`` or ``"delta"`` for each joint with position channels (what was used), None
        for a joint without position channels.
    line_count : int
        Lines in the file.
    """

    path: str
    joint_names: list
    parents: np.ndarray
    offsets: np.ndarray
    channels: list
    rotation_orders: list
    end_sites: dict
    frame_time: float
    motion: np.ndarray
    channel_start: np.ndarray
    position_modes: list
    line_count: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ sizes
    @property
    def num_joints(self) -> int:
        """Number of joints J (End Sites excluded)."""
        return len(self.joint_names)

    @property
    def num_frames(self) -> int:
        """Number of frames F."""
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``."""
        return 1.0 / self.frame_time

    # ------------------------------------------------------------ kinematics
    def local_translations(self) -> np.ndarray:
        """Local translation of every joint at every frame.

        Returns
        -------
        ndarray, shape (F, J, 3), float64
            ``OFFSET`` with the position channels applied per :attr:`position_modes`.
        """
        if "t" not in self._cache:
            F, J = self.num_frames, self.num_joints
            t = np.broadcast_to(self.offsets, (F, J, 3)).copy()
            for j, chans in enumerate(self.channels):
                mode = self.position_modes[j]
                if mode is None:
                    continue
                base = self.channel_start[j]
                for k, name in enumerate(chans):
                    kind, axis = _CHANNEL_NAMES[name.lower()]
                    if kind != "position":
                        continue
                    col = self.motion[:, base + k]
                    if mode == "replace":
                        t[:, j, axis] = col
                    else:
                        t[:, j, axis] += col
            self._cache["t"] = t
        return self._cache["t"]

    def local_quaternions(self) -> np.ndarray:
        """Local rotation of every joint at every frame as unit quaternions.

        Returns
        -------
        ndarray, shape (F, J, 4), float64
            ``(w, x, y, z)``; identity for a joint without rotation channels.
        """
        if "q" not in self._cache:
            F, J = self.num_frames, self.num_joints
            q = np.zeros((F, J, 4))
            q[..., 0] = 1.0
            groups: dict = {}
            for j, chans in enumerate(self.channels):
                cols = [self.channel_start[j] + k for k, c in enumerate(chans) if c.endswith("rotation")]
                if cols:
                    groups.setdefault(self.rotation_orders[j], []).append((j, cols))
            for order, members in groups.items():
                idx = np.array([j for j, _ in members])
                cols = np.array([c for _, c in members])  # (k, n)
                angles = self.motion[:, cols]  # (F, k, n)
                q[:, idx] = euler_to_quat(angles, order)
            self._cache["q"] = q
        return self._cache["q"]

    def local_rotations(self) -> np.ndarray:
        """Local rotation matrices, column-vector convention (``v' = R @ v``).

        Returns
        -------
        ndarray, shape (F, J, 3, 3), float64
            Transpose the last two axes for the row-vector convention of USD.
        """
        return quat_to_matrix(self.local_quaternions())

    def local_transforms(self) -> np.ndarray:
        """Local 4x4 transforms in USD's row-vector convention.

        Returns
        -------
        ndarray, shape (F, J, 4, 4), float64
            ``M[:3, :3] = R.T``, ``M[3, :3] = t``.
        """
        F, J = self.num_frames, self.num_joints
        m = np.zeros((F, J, 4, 4))
        m[..., :3, :3] = np.swapaxes(self.local_rotations(), -1, -2)
        m[..., 3, :3] = self.local_translations()
        m[..., 3, 3] = 1.0
        return m

    def world_transforms(self) -> np.ndarray:
        """Forward kinematics: joint-to-world 4x4 transforms, row-vector convention.

        Returns
        -------
        ndarray, shape (F, J, 4, 4), float64
            ``world[j] = local[j] @ world[parent[j]]`` (BVH space, no unit or up-axis change).
        """
        if "w" not in self._cache:
            self._cache["w"] = forward_kinematics(self.local_transforms(), self.parents)
        return self._cache["w"]

    def world_positions(self) -> np.ndarray:
        """Joint world positions.

        Returns
        -------
        ndarray, shape (F, J, 3), float64
        """
        return self.world_transforms()[..., 3, :3]

    def rest_world_transforms(self) -> np.ndarray:
        """Rest pose (translations = ``OFFSET``, no rotation) joint-to-world transforms.

        Returns
        -------
        ndarray, shape (J, 4, 4), float64
            Row-vector convention; these are the skeleton-space bind transforms.
        """
        local = np.broadcast_to(np.eye(4), (1, self.num_joints, 4, 4)).copy()
        local[0, :, 3, :3] = self.offsets
        return forward_kinematics(local, self.parents)[0]

    def depth(self) -> np.ndarray:
        """Depth of each joint in the hierarchy, shape (J,), 0 for roots."""
        d = np.zeros(self.num_joints, dtype=int)
        for j, p in enumerate(self.parents):
            if p >= 0:
                d[j] = d[p] + 1
        return d

    def position_mode_summary(self) -> str:
        """One line: the position mode used for the root(s) and for the other joints."""
        parts = []
        for label, is_root in (("root", True), ("non-root joints", False)):
            counts: dict = {}
            for j, mode in enumerate(self.position_modes):
                if mode is not None and (self.parents[j] < 0) == is_root:
                    counts[mode] = counts.get(mode, 0) + 1
            if counts:
                parts.append(label + " " + ", ".join(f"{n} {m}" for m, n in sorted(counts.items())))
        if not parts:
            return "position channels: none"
        return "position channels: " + "; ".join(parts)


# ---------------------------------------------------------------------- rotation helpers
def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(w, x, y, z)`` quaternions, shapes broadcast (..., 4)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def euler_to_quat(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Quaternion of intrinsic Euler angles composed in the listed order.

    Parameters
    ----------
    angles_deg : ndarray, shape (..., n)
        Angles in degrees, one per letter of ``order``.
    order : str
        Axes, e.g. ``"ZXY"``: ``R = Rz(a0) @ Rx(a1) @ Ry(a2)`` (column-vector terms).

    Returns
    -------
    ndarray, shape (..., 4)
        Unit quaternions ``(w, x, y, z)``.
    """
    half = np.radians(np.asarray(angles_deg, dtype=np.float64)) * 0.5
    shape = half.shape[:-1]
    if not order:
        q = np.zeros(shape + (4,))
        q[..., 0] = 1.0
        return q
    # contiguous component arrays; multiply by one elementary quaternion (c, s e_a) at a time:
    # w' = w c - s v_a, v'_a = v_a c + s w, v'_b = v_b c + s v_d, v'_d = v_d c - s v_b ((a, b, d) cyclic)
    c = [np.ascontiguousarray(np.cos(half[..., k])) for k in range(len(order))]
    sn = [np.ascontiguousarray(np.sin(half[..., k])) for k in range(len(order))]
    zero = np.zeros(shape)
    a0 = _AXES.index(order[0])
    w = c[0]
    v = [zero, zero, zero]
    v[a0] = sn[0]
    for k in range(1, len(order)):
        a = _AXES.index(order[k])
        b, d = (a + 1) % 3, (a + 2) % 3
        ck, sk = c[k], sn[k]
        w, va, vb, vd = w * ck - sk * v[a], v[a] * ck + sk * w, v[b] * ck + sk * v[d], v[d] * ck - sk * v[b]
        v = [None, None, None]
        v[a], v[b], v[d] = va, vb, vd
    return np.stack([w, v[0], v[1], v[2]], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Column-vector rotation matrices of ``(w, x, y, z)`` quaternions.

    Parameters
    ----------
    q : ndarray, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``R`` with ``v' = R @ v`` (its transpose is USD's row-vector rotation).
    """
    q = np.asarray(q, dtype=np.float64)
    comp = np.moveaxis(q, -1, 0)
    w, x, y, z = comp / np.sqrt(np.einsum("i...,i...->...", comp, comp))
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def forward_kinematics(local: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Compose local transforms down the hierarchy (row-vector convention).

    Parameters
    ----------
    local : ndarray, shape (F, J, 4, 4)
        Joint-to-parent transforms.
    parents : ndarray, shape (J,), int
        Parent index, -1 for roots; parents must precede children.

    Returns
    -------
    ndarray, shape (F, J, 4, 4)
        Joint-to-world ``world[j] = local[j] @ world[parents[j]]``, vectorised level by level.
    """
    parents = np.asarray(parents)
    J = len(parents)
    depth = np.zeros(J, dtype=int)
    for j in range(J):
        if parents[j] >= 0:
            depth[j] = depth[parents[j]] + 1
    world = np.array(local, dtype=np.float64, copy=True)
    for d in range(1, int(depth.max(initial=0)) + 1):
        idx = np.nonzero(depth == d)[0]
        world[:, idx] = local[:, idx] @ world[:, parents[idx]]
    return world


# ---------------------------------------------------------------------- position modes
def detect_position_modes(offsets, channels, channel_start, motion, joint_names=None) -> list:
    """Decide joint by joint whether position channels replace ``OFFSET`` or add to it.

    For every joint with position channels, the per-channel median over frames ``v`` is compared
    with the offset components ``o`` of the same axes: replacing values sit near the offset
    (``|v - o|`` small), deltas sit near zero (``|v|`` small). ``"delta"`` is chosen only when the
    evidence is clear, ``|v| < 0.5 |v - o|``; otherwise ``"replace"`` (the convention of Blender and
    usdBVHAnim, and the only sensible reading of a root that travels far from its offset). A zero
    offset gives the same translation either way.

    Parameters
    ----------
    offsets : ndarray, shape (J, 3)
    channels : list of list of str
    channel_start : ndarray, shape (J,), int
    motion : ndarray, shape (F, C)

    Returns
    -------
    list of (str or None), length J
        ``"replace"``, ``"delta"`` or None (no position channels).
    """
    cols, joints, axes = [], [], []
    for j, chans in enumerate(channels):
        for k, name in enumerate(chans):
            kind, axis = _CHANNEL_NAMES[name.lower()]
            if kind == "position":
                cols.append(int(channel_start[j]) + k)
                joints.append(j)
                axes.append(axis)
    return _position_modes(np.asarray(offsets, dtype=np.float64), motion, cols, joints, axes, len(channels))


def _position_modes(offsets, motion, cols, joints, axes, J):
    """:func:`detect_position_modes` from the position columns.

    ``cols[i]`` is a motion column holding axis ``axes[i]`` of joint ``joints[i]`` (non-decreasing); lists or (P,) int arrays.
    """
    modes: list = [None] * J
    if len(cols) == 0:
        return modes
    F = motion.shape[0]
    if F == 0:
        v = np.zeros(len(cols))
    elif F == 1:
        v = motion[0, cols]
    else:  # np.median's result (middle value, or the mean of the two middle ones), without its overhead
        a = np.sort(motion[:, cols], axis=0)
        v = a[F // 2] if F % 2 else (a[F // 2 - 1] + a[F // 2]) / 2
    joints, axes = np.asarray(joints, dtype=np.int64), np.asarray(axes, dtype=np.int64)
    first = np.flatnonzero(np.concatenate(([True], joints[1:] != joints[:-1])))
    d = v - offsets[joints, axes]
    d_replace = np.sqrt(np.add.reduceat(d * d, first))
    d_delta = np.sqrt(np.add.reduceat(v * v, first))
    for j, is_delta in zip(joints[first].tolist(), (d_delta < 0.5 * d_replace).tolist()):
        modes[j] = "delta" if is_delta else "replace"
    return modes


# ---------------------------------------------------------------------- parsing
def read_bvh(path, position_mode: str = "auto") -> BVHMotion:
    """Read a BVH file.

    Parameters
    ----------
    path : str or path-like
    position_mode : {"auto", "replace", "delta"}
        How position channels combine with ``OFFSET``; ``"auto"`` decides per joint
        (:func:`detect_position_modes`). The choice is recorded in ``BVHMotion.position_modes``.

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
    name = path if type(path) is str else str(Path(path))  # Path(): same TypeError as before for non-paths
    try:
        with open(name, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise BVHParseError(str(path), None, f"cannot read file: {exc.strerror or exc}") from None
    if position_mode not in POSITION_MODES:
        raise ValueError(f"position_mode must be one of {POSITION_MODES}, got {position_mode!r}")
    if len(raw) > _HEAD_ONLY and raw.isascii():
        # a large ASCII file: the fast path decodes only the lines up to 'Frame Time' (the MOTION block
        # is read from the bytes); whenever it declines, the whole text is decoded as usual
        end = raw.find(b"Frame Time")
        end = raw.find(b"\n", end) if end >= 0 else -1
        if end >= 0:
            fast = _parse_fast(raw[: end + 1].decode("ascii"), str(path), position_mode, raw)
            if fast is not None:
                return fast
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
        raw = None
    fast = _parse_fast(
        text, str(path), position_mode, raw if raw is not None and len(raw) == len(text) else None
    )  # ASCII
    if fast is not None:
        return fast
    return _parse_bvh_reference(text, str(path), position_mode)


#: files larger than this (bytes) are decoded only up to the MOTION data by the fast path of read_bvh
_HEAD_ONLY = 32_768


def parse_bvh(text: str, path: str = "<string>", position_mode: str = "auto") -> BVHMotion:
    """Parse BVH text (see :func:`read_bvh`; ``path`` only names the source in errors).

    A fast path reads files written the usual way in a few C-level passes (one regular expression
    over the HIERARCHY, :func:`numpy.loadtxt` or one ``str.split`` over the MOTION data, no line
    bookkeeping). It accepts a text only when its result is certain to equal the line-by-line
    reference parser's; anything else (every malformed file, and valid but unusual spellings:
    lower-case keywords, names with spaces, a brace glued to a name...) goes to the reference parser,
    which produces the result or the ``file:line`` error.
    """
    if position_mode not in POSITION_MODES:
        raise ValueError(f"position_mode must be one of {POSITION_MODES}, got {position_mode!r}")
    fast = _parse_fast(text, path, position_mode)
    if fast is not None:
        return fast
    return _parse_bvh_reference(text, path, position_mode)


# Fast path. Every token must be followed by whitespace (the reference splits lines into
# whitespace tokens), keywords are spelled exactly, frame values and the frame time are plain ASCII
# decimals (what float() and numpy parse identically), OFFSET values are any token float() reads as
# a finite number (as in the reference parser), a name is one token on its keyword's line.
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
        pos = tuple((k, _AXES.index(c[0])) for k, c in enumerate(chans) if c[1] == "p")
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


def _parse_fast(text, path, position_mode, raw=None):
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
    if not (math.isfinite(frame_time) and frame_time > 0):
        return None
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
    if not (np.isfinite(offsets).all() and np.isfinite(es).all()):
        return None  # e.g. 1e999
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
        modes = _position_modes(offsets, values, cols, np.repeat(pj, counts), axes, J)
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
    :func:`_plain_decimals`; any other spelling (exponents, ``nan``...) goes to loadtxt. ``raw``, if
    given, is the whole text encoded as ASCII (it spares copying and encoding the block; ``text`` may
    then be only its beginning, up to ``data`` at least).
    """
    block = None
    if (
        F > 0 and C > 0 and (len(text) if raw is None else len(raw)) - data >= _BULK_MIN
    ):  # (smaller: loadtxt's fixed cost wins)
        begin = data
        if raw is None:
            block = text[data:]
            raw = block.encode("ascii") if block.isascii() else None
            begin = 0
        if raw is not None:
            got = _plain_decimals(raw, F * C, C, begin)  # declines other characters and a lone CR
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


# Bulk decimal conversion (SWAR: "SIMD within a register", eight characters per uint64, on whole
# arrays of tokens). A token's last eight characters are read as one little-endian word (its last
# character in the most significant byte) and XORed with '00000000' (digits become 0..9, and every
# other allowed character has bit 4 set); the bytes before the token (and its sign) are cleared, the
# dot is taken out by shifting the characters after it one byte down (a digit 0 then ends the
# word), and the eight digits are combined with three multiplications (the method of simdjson,
# Langdale & Lemire 2019, "Parsing gigabytes of JSON per second", section on number parsing).
# value = mantissa / 10**(digits after the dot, + 1 for the appended 0), both exact in float64
# (mantissa < 2**53, power <= 10**16): IEEE division rounds correctly, so the result is bit for bit
# float(token) (Clinger's fast path).
_PLAIN_CHARS = b"0123456789.-+ \t\r\n"
#: characters of MOTION data from which the bulk conversion is used: below it, loadtxt's lower fixed
#: cost per call wins. Measured on a quiet machine (best of 30): bulk about 0.10 ms + 2.9 us/KB,
#: loadtxt about 6.6 us/KB (9 KB: 0.13 vs 0.056 ms; 89 KB: 0.36 vs 0.59 ms; 905 KB: ~3.2 vs 6.5 ms)
_BULK_MIN = 28_000
_U64 = np.uint64
_ZEROS = _U64(0x3030303030303030)
_LOW7 = _U64(0x7F7F7F7F7F7F7F7F)
_HIGH = _U64(0x8080808080808080)
_DOTS = _U64(0x2E2E2E2E2E2E2E2E)
_BIT4 = _U64(0x1010101010101010)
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
_PIECE = (
    65536  # bytes per piece: temporaries stay small (in cache, reused by the allocator); 32-64 KB measured
)
# best when each read follows another program's (bvhio in bench/bench_bvh.py): 2-5% less than 128 KB in total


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
    dots = np.bitwise_count(fl_lo) + np.bitwise_count(fl_hi)
    if dots.max() > 1:
        return None
    has_lo = fl_lo != 0
    hasdot = has_lo | (fl_hi != 0)
    col = np.where(
        has_lo, 8 + (np.bitwise_count(fl_lo - _U64(1)) >> 3), np.bitwise_count(fl_hi - _U64(1)) >> 3
    )
    k = np.where(hasdot, 15 - col.astype(np.intp), 0)
    frac = f1 % _POW10_U[k + 1]
    m = np.where(hasdot, (f1 - frac) // _U64(10) + frac, f1)  # exact: f1 < 10**16 < 2**64
    if m.max() >= 2**53:
        return None  # not exact in float64
    v = m.astype(np.float64) / _POW10_F[k]
    np.negative(v, out=v, where=neg)
    return v, np.count_nonzero(hasdot)


def _plain_decimals(raw, T, C, begin=0):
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
    if np.bitwise_count(one).max() > 1:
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
    j = np.bitwise_count(below).astype(np.intp)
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


def _tokens(lines, start, stop):
    """Whitespace tokens of ``lines[start:stop]`` with 1-based line numbers."""
    return [(tok, i + 1) for i in range(start, stop) for tok in lines[i].split()]


def _parse_bvh_reference(text: str, path: str = "<string>", position_mode: str = "auto") -> BVHMotion:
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

    def fail(line, msg):
        raise BVHParseError(path, line, msg)

    # locate HIERARCHY and MOTION lines (keywords are case-sensitive in practice; accept any case)
    first = 0
    while first < len(lines) and not lines[first].strip():
        first += 1
    if first == len(lines):
        fail(None, "empty file, expected 'HIERARCHY'")
    head = lines[first].split()
    if head[0].upper() != "HIERARCHY":
        fail(first + 1, f"expected 'HIERARCHY', got {head[0]!r}")
    motion_line = None
    for i in range(first + 1, len(lines)):
        s = lines[i].lstrip()
        if s[:6].upper() == "MOTION" and (len(s) == 6 or s[6].isspace()):
            motion_line = i
            break
    hier_stop = motion_line if motion_line is not None else len(lines)
    toks = _tokens(lines, first, hier_stop)
    toks[0:1] = []  # HIERARCHY
    extra_head = head[1:]
    if extra_head:
        fail(first + 1, f"unexpected {extra_head[0]!r} after 'HIERARCHY'")

    names: list = []
    parents: list = []
    offsets: list = []
    channels: list = []
    orders: list = []
    end_sites: dict = {}
    name_line: dict = {}
    pos = 0
    n = len(toks)
    last_line = hier_stop if hier_stop > first else first + 1

    def peek():
        return toks[pos] if pos < n else (None, last_line)

    def take(what):
        nonlocal pos
        if pos >= n:
            where = "'MOTION'" if motion_line is not None else "end of file"
            fail(last_line if motion_line is None else motion_line + 1, f"expected {what}, got {where}")
        tok = toks[pos]
        pos += 1
        return tok

    def expect(word):
        tok, line = take(repr(word))
        if tok != word and tok.upper() != word.upper():
            fail(line, f"expected {word!r}, got {tok!r}")
        return line

    def read_floats(k, what):
        nonlocal pos
        chunk = toks[pos : pos + k]
        try:
            vals = [float(t) for t, _ in chunk]
            if len(vals) == k and all(map(math.isfinite, vals)):
                pos += k
                return vals
        except ValueError:
            pass
        vals = []
        for _ in range(k):  # slow path: name the culprit
            tok, line = take(what)
            try:
                v = float(tok)
            except ValueError:
                fail(line, f"expected a number for {what}, got {tok!r}")
            if not math.isfinite(v):
                fail(line, f"{what} is not finite: {tok!r}")
            vals.append(v)
        return vals  # pragma: no cover

    def parse_node(parent, kw_line, is_end):
        nonlocal pos
        # name: the rest of the keyword's line (names may contain spaces), minus a trailing '{'
        if is_end:
            # "End Site" (the word after End is normally "Site"; tolerate anything on that line)
            while pos < n and toks[pos][1] == kw_line and toks[pos][0] != "{":
                pos += 1
        else:
            parts = []
            while pos < n and toks[pos][1] == kw_line and toks[pos][0] != "{":
                parts.append(toks[pos][0])
                pos += 1
            if not parts:
                fail(kw_line, "expected a joint name")
            name = " ".join(parts)
            if name in name_line:
                fail(kw_line, f"duplicate joint name {name!r} (first defined on line {name_line[name]})")
            name_line[name] = kw_line
        expect("{")
        tok, line = take("'OFFSET'")
        if tok.upper() != "OFFSET":
            fail(line, f"expected 'OFFSET', got {tok!r}")
        off = read_floats(3, "OFFSET")
        if is_end:
            end_sites.setdefault(parent, []).append(off)
            tok, line = take("'}'")
            if tok != "}":
                fail(line, f"expected '}}' closing End Site, got {tok!r}")
            return
        j = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        tok, line = take("'CHANNELS'")
        if tok.upper() != "CHANNELS":
            fail(line, f"expected 'CHANNELS', got {tok!r}")
        tok, line = take("channel count")
        try:
            count = int(tok)
        except ValueError:
            fail(line, f"expected a channel count, got {tok!r}")
        if count < 0 or count > 6:
            fail(line, f"channel count must be 0..6, got {count}")
        chans = []
        for i in range(count):
            tok, cline = take(f"{count} channel names")
            key = tok.lower()
            if key not in _CHANNEL_NAMES:
                if tok.upper() in ("JOINT", "END", "}", "{", "ROOT", "OFFSET", "CHANNELS"):
                    fail(
                        cline,
                        f"channel count mismatch: CHANNELS {count} lists only {i} channel names, got {tok!r}",
                    )
                fail(cline, f"unknown channel name {tok!r} (expected X/Y/Z position/rotation)")
            canon = _CANONICAL[
                ["xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation"].index(key)
            ]
            if canon in chans:
                fail(cline, f"channel {canon} listed twice for joint {name!r}")
            chans.append(canon)
        channels.append(chans)
        orders.append("".join(c[0] for c in chans if c.endswith("rotation")))
        while True:
            if pos >= n:
                fail(
                    last_line if motion_line is None else motion_line + 1,
                    f"unbalanced braces: joint {name!r} (line {name_line[name]}) is not closed with '}}'",
                )
            tok, line = take("'JOINT', 'End Site' or '}'")
            up = tok.upper()
            if up == "JOINT":
                parse_node(j, line, False)
            elif up == "END":
                parse_node(j, line, True)
            elif tok == "}":
                return
            elif tok.lower() in _CHANNEL_NAMES:
                fail(
                    line, f"channel count mismatch: CHANNELS {count} but more channel names follow ({tok!r})"
                )
            else:
                fail(line, f"expected 'JOINT', 'End Site' or '}}', got {tok!r}")

    tok, line = peek()
    if tok is None or tok.upper() != "ROOT":
        if tok is None:
            fail(last_line, "missing ROOT: expected 'ROOT', got end of HIERARCHY")
        fail(line, f"expected 'ROOT', got {tok!r}")
    while pos < n:
        tok, line = take("'ROOT'")
        if tok.upper() != "ROOT":
            if tok == "}":
                fail(line, "unbalanced braces: '}' without a matching '{'")
            fail(line, f"expected 'ROOT' or 'MOTION', got {tok!r}")
        parse_node(-1, line, False)

    if motion_line is None:
        fail(len(lines), "truncated file: expected 'MOTION' after the HIERARCHY")

    # ------------------------------------------------------------------ MOTION header
    C = sum(len(c) for c in channels)
    J = len(names)
    i = motion_line + 1

    def header(i, key):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            fail(len(lines), f"truncated MOTION: expected '{key}', got end of file")
        s = lines[i].strip()
        k = s.find(":")
        label = s[:k] if k >= 0 else s
        if k < 0 or " ".join(label.split()).lower() != key.lower():
            fail(i + 1, f"expected '{key}:', got {s[:40]!r}")
        return i, s[k + 1 :].strip()

    i, value = header(i, "Frames")
    try:
        F = int(value)
    except ValueError:
        fail(i + 1, f"expected an integer frame count after 'Frames:', got {value!r}")
    if F < 0:
        fail(i + 1, f"frame count must be >= 0, got {F}")
    i, value = header(i + 1, "Frame Time")
    try:
        frame_time = float(value)
    except ValueError:
        fail(i + 1, f"expected a number after 'Frame Time:', got {value!r}")
    if not (math.isfinite(frame_time) and frame_time > 0):
        fail(i + 1, f"frame time must be a positive number, got {value!r}")
    data_start = i + 1

    # ------------------------------------------------------------------ MOTION data, in bulk
    # numpy's C loadtxt parses every line at once and refuses ragged rows; on any failure the
    # per-line scan names the first bad line.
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
        fail(data_start + 1, f"MOTION data does not hold {F} frames of {C} values")  # pragma: no cover
    motion = values
    if not np.isfinite(motion).all():
        bad = np.argwhere(~np.isfinite(motion))[0]
        row_lines = [k for k in range(data_start, len(lines)) if lines[k].strip()]
        fail(
            row_lines[bad[0]] + 1,
            f"frame {bad[0]}: value {bad[1] + 1} is not finite ({motion[bad[0], bad[1]]})",
        )

    starts = np.zeros(J, dtype=int)
    if J:
        starts[1:] = np.cumsum([len(c) for c in channels])[:-1]
    offsets_a = np.array(offsets, dtype=np.float64).reshape(J, 3)
    if position_mode == "auto":
        modes = detect_position_modes(offsets_a, channels, starts, motion)
    else:
        modes = [position_mode if any(c.endswith("position") for c in ch) else None for ch in channels]
    return BVHMotion(
        path=path,
        joint_names=names,
        parents=np.array(parents, dtype=int),
        offsets=offsets_a,
        channels=channels,
        rotation_orders=orders,
        end_sites={j: np.array(v, dtype=np.float64) for j, v in end_sites.items()},
        frame_time=frame_time,
        motion=motion,
        channel_start=starts,
        position_modes=modes,
        line_count=len(lines),
    )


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
                if (
                    "_" in t or not t.isascii()
                ):  # float() reads "1_0" and "\u0663" (3), numpy's reader does not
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


# ---------------------------------------------------------------------- stage space
@dataclass
class SkelSpaceMotion:
    """A BVH motion converted to a stage's space (unit scale applied, Y up), ready for UsdSkel.

    Attributes
    ----------
    joint_names : list of str, length J
    parents : ndarray, shape (J,), int
    translations : ndarray, shape (F, J, 3)
        Joint-local translations, scaled.
    rotations : ndarray, shape (F, J, 4)
        Joint-local unit quaternions ``(w, x, y, z)``; roots carry the up-axis rotation.
    rest : ndarray, shape (J, 4, 4)
        Joint-local rest transforms (translation = scaled ``OFFSET``), row-vector convention.
    bind : ndarray, shape (J, 4, 4)
        Skeleton-space rest pose transforms, row-vector convention.
    scale : float
    up_axis : str
        Up axis of the source ("Y" or "Z"); the result is always Y up.
    frame_time : float
    """

    joint_names: list
    parents: np.ndarray
    translations: np.ndarray
    rotations: np.ndarray
    rest: np.ndarray
    bind: np.ndarray
    scale: float
    up_axis: str
    frame_time: float
    _world: np.ndarray = field(default=None, repr=False, compare=False)

    def world_transforms(self) -> np.ndarray:
        """Skeleton-space joint transforms at every frame (FK of the above), shape (F, J, 4, 4).

        Row-vector convention; computed on first use.
        """
        if self._world is None:
            local = np.zeros(self.translations.shape[:2] + (4, 4))
            local[..., :3, :3] = np.swapaxes(quat_to_matrix(self.rotations), -1, -2)
            local[..., 3, :3] = self.translations
            local[..., 3, 3] = 1.0
            self._world = forward_kinematics(local, self.parents)
        return self._world


def up_axis_rotation(up_axis: str) -> np.ndarray:
    """Column-vector rotation taking a ``up_axis``-up space to Y up, shape (3, 3).

    Z up -> Y up is a -90 degree turn about X: ``(x, y, z) -> (x, z, -y)`` (a Z-up character facing
    -Y then faces +Z).

    Raises
    ------
    ValueError
        ``up_axis`` is not "Y" or "Z" (any case).
    """
    up = str(up_axis).upper()
    if up == "Y":
        return np.eye(3)
    if up == "Z":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    raise ValueError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of one column-vector rotation matrix (3, 3) (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def to_stage_space(motion: BVHMotion, scale: float = 1.0, up_axis: str = "Y") -> SkelSpaceMotion:
    """Convert a motion to a Y-up stage space with lengths multiplied by ``scale``.

    Every local translation (and ``OFFSET``) is multiplied by ``scale``; the root joints' local
    transforms are then rotated by :func:`up_axis_rotation` (applied after them, in the parent
    space), so every joint's skeleton-space transform is ``world_bvh`` (scaled) ``@ C`` with ``C``
    the row-vector up-axis rotation.

    Parameters
    ----------
    motion : BVHMotion
    scale : float
        Length multiplier (e.g. 0.01 for centimetres to metres).
    up_axis : {"Y", "Z"}
        Up axis of the BVH data.

    Returns
    -------
    SkelSpaceMotion

    Raises
    ------
    ValueError
        ``scale`` is not a positive finite number or ``up_axis`` is unknown.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    rc = up_axis_rotation(up_axis)
    qc = _matrix_to_quat(rc)
    roots = motion.parents < 0
    t = motion.local_translations() * scale
    q = motion.local_quaternions().copy()
    t[:, roots] = t[:, roots] @ rc.T
    q[:, roots] = quat_multiply(qc, q[:, roots])
    J = motion.num_joints
    rest = np.broadcast_to(np.eye(4), (J, 4, 4)).copy()
    rest[:, 3, :3] = motion.offsets * scale
    rest[roots, :3, :3] = rc.T
    rest[roots, 3, :3] = rest[roots, 3, :3] @ rc.T
    bind = forward_kinematics(rest[None], motion.parents)[0]
    return SkelSpaceMotion(
        joint_names=list(motion.joint_names),
        parents=motion.parents.copy(),
        translations=t,
        rotations=q,
        rest=rest,
        bind=bind,
        scale=float(scale),
        up_axis=str(up_axis).upper(),
        frame_time=motion.frame_time,
    )
