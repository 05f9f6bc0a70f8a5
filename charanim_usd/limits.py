"""The limits charanim puts on untrusted input, each documented and overridable.

A bad or hostile file must fail with one clear line, not exhaust the machine. Every limit has a
default sized well above real production input and an environment variable that overrides it
(``CHARANIM_MAX_IMAGE_PIXELS=400000000 charanim fit ...``); the command line's ``--max-memory``
overrides :data:`MAX_MEMORY`.

================================  ===========================  ===================================================
limit                             default                      environment variable
================================  ===========================  ===================================================
image pixels (width x height)     100,000,000 (100 MP)         ``CHARANIM_MAX_IMAGE_PIXELS``
working resolution of a drawing   16,000,000 pixels (16 MP)    ``CHARANIM_MAX_WORK_PIXELS``
texture resolution (texels)       4096                         ``CHARANIM_MAX_TEXTURE_RESOLUTION``
BVH frames                        10,000,000                   ``CHARANIM_MAX_BVH_FRAMES``
BVH joints                        10,000                       ``CHARANIM_MAX_BVH_JOINTS``
BVH hierarchy depth               200                          ``CHARANIM_MAX_BVH_DEPTH``
BVH value magnitude               1e18 (OFFSET and channels)   ``CHARANIM_MAX_BVH_VALUE``
frame rate (fps, 1 / Frame Time)  1e-3 .. 10,000               ``CHARANIM_MIN_FPS``, ``CHARANIM_MAX_FPS``
manifest file size (bytes)        16 MiB                       ``CHARANIM_MAX_MANIFEST_BYTES``
manifest nesting depth            64                           ``CHARANIM_MAX_MANIFEST_DEPTH``
manifest YAML alias uses          1000                         ``CHARANIM_MAX_MANIFEST_ALIASES``
manifest nodes after expansion    1,000,000                    ``CHARANIM_MAX_MANIFEST_NODES``
memory ceiling of a command       1.75 GiB (``--max-memory``)   ``CHARANIM_MAX_MEMORY`` (0: none)
memory granted per template point 12 KiB (default ceiling only) ``CHARANIM_MEMORY_PER_POINT``
memory granted per drawing pixel  96 bytes (default ceiling only) ``CHARANIM_MEMORY_PER_PIXEL``
================================  ===========================  ===================================================

A drawing past the working resolution is read downscaled by an integer factor to within it
(:func:`charanim_usd.io.image.working_scale`): the fit, the bake and the editor then hold 16 MP at
most, whatever the file's size (a 95 MP drawing: under 2 GB). The fitted stage's pixel positions are
in that grid, so every step of one character must run with the same ``CHARANIM_MAX_WORK_PIXELS``. The texture bake holds about 90 bytes
a texel (a 4096 texture: 1.6 GB at its peak), hence its limit of 4096: past it a bake would end at
the memory ceiling after a minute of work instead of being refused at once.

BVH frames are also checked against the file's size before anything is allocated: each frame line
holds at least two bytes per channel value. The memory ceiling is ``resource.setrlimit`` on the
process's data segment (``RLIMIT_DATA``: heap and anonymous mappings, not shared libraries), so an
allocation past it fails inside the process (``MemoryError``, reported as one line naming the file
being read) instead of the system's OOM killer taking the machine's other work with it.

The default ceiling is what reading any input may take: 1.75 GiB, so a hostile file (a crate claiming
billions of tokens, a header promising a huge image) fails inside that bound: the process's resident
memory, libraries included, stays under 1.8 GB (measured: a process allocating until it fails). A valid template earns
more for the work it really is: once the reader of skinning has read and checked a SkelRoot's
skeletons and skinned meshes, :func:`grant_memory` raises the ceiling to 1.75 GiB plus
:data:`MEMORY_PER_POINT` (12 KiB) per point of them, the measured cost of a whole ``run`` per point
(fit, texture, verify and preview: 2.93 GB at 256k points), so a studio-size template is not stopped
by a bound meant for bad files; likewise the image reader grants :data:`MEMORY_PER_PIXEL` (96 bytes)
per pixel of a drawing it has read (the texture's backdrop plate costs about 85 bytes a working
pixel: a 16 MP drawing's ``run`` peaks at 2.0 GB). A ceiling given explicitly (``--max-memory``, ``CHARANIM_MAX_MEMORY``)
is the user's and is never raised. No grant takes the ceiling past 3/4 of the machine's memory.
"""

from __future__ import annotations

import os

__all__ = [
    "limit",
    "MAX_IMAGE_PIXELS",
    "MAX_WORK_PIXELS",
    "MAX_TEXTURE_RESOLUTION",
    "MAX_BVH_FRAMES",
    "MAX_BVH_JOINTS",
    "MAX_BVH_DEPTH",
    "MAX_BVH_VALUE",
    "MIN_FPS",
    "MAX_FPS",
    "MAX_MANIFEST_BYTES",
    "MAX_MANIFEST_DEPTH",
    "MAX_MANIFEST_ALIASES",
    "MAX_MANIFEST_NODES",
    "MAX_MEMORY",
    "MEMORY_PER_POINT",
    "MEMORY_PER_PIXEL",
    "reserve_memory",
    "set_memory_ceiling",
    "grant_memory",
    "parse_size",
]

MAX_IMAGE_PIXELS = "MAX_IMAGE_PIXELS"
MAX_WORK_PIXELS = "MAX_WORK_PIXELS"
MAX_TEXTURE_RESOLUTION = "MAX_TEXTURE_RESOLUTION"
MAX_BVH_FRAMES = "MAX_BVH_FRAMES"
MAX_BVH_JOINTS = "MAX_BVH_JOINTS"
MAX_BVH_DEPTH = "MAX_BVH_DEPTH"
MAX_BVH_VALUE = "MAX_BVH_VALUE"
MIN_FPS = "MIN_FPS"
MAX_FPS = "MAX_FPS"
MAX_MANIFEST_BYTES = "MAX_MANIFEST_BYTES"
MAX_MANIFEST_DEPTH = "MAX_MANIFEST_DEPTH"
MAX_MANIFEST_ALIASES = "MAX_MANIFEST_ALIASES"
MAX_MANIFEST_NODES = "MAX_MANIFEST_NODES"
MAX_MEMORY = "MAX_MEMORY"
MEMORY_PER_POINT = "MEMORY_PER_POINT"
MEMORY_PER_PIXEL = "MEMORY_PER_PIXEL"

_DEFAULTS = {
    MAX_IMAGE_PIXELS: 100_000_000,
    MAX_WORK_PIXELS: 16_000_000,
    MAX_TEXTURE_RESOLUTION: 4096,
    MAX_BVH_FRAMES: 10_000_000,
    MAX_BVH_JOINTS: 10_000,
    MAX_BVH_DEPTH: 200,
    MAX_BVH_VALUE: 1e18,
    MIN_FPS: 1e-3,
    MAX_FPS: 10_000.0,
    MAX_MANIFEST_BYTES: 16 * 2**20,
    MAX_MANIFEST_DEPTH: 64,
    MAX_MANIFEST_ALIASES: 1000,
    MAX_MANIFEST_NODES: 1_000_000,
    MAX_MEMORY: 7 * 2**28,  # 1.75 GiB
    MEMORY_PER_POINT: 12 * 2**10,
    MEMORY_PER_PIXEL: 96,
}

# [base, most points, most pixels granted, the limit grants stop at] while the default ceiling is in force; else None
_grantable: list | None = None


def limit(name: str) -> float:
    """The value of a limit: ``CHARANIM_<name>`` from the environment, else its default.

    Raises
    ------
    CharanimError
        The environment variable is not a number.
    """
    text = os.environ.get(f"CHARANIM_{name}")
    default = _DEFAULTS[name]
    if text is None or not text.strip():
        return default
    try:
        value = parse_size(text) if name in (MAX_MEMORY, MEMORY_PER_POINT, MEMORY_PER_PIXEL) else float(text)
    except ValueError:
        from charanim_usd.errors import CharanimError

        raise CharanimError(f"CHARANIM_{name}={text[:40]!r}: not a number") from None
    return int(value) if isinstance(default, int) else value


def parse_size(text: str) -> int:
    """Bytes of a size such as ``8G``, ``512M``, ``2.5GiB`` or ``1000000`` (``0``: no ceiling).

    Raises
    ------
    ValueError
        Not a size.
    """
    t = text.strip().upper().removesuffix("IB").removesuffix("B")
    scale = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}.get(t[-1:], 1)
    if scale != 1:
        t = t[:-1]
    value = float(t)
    if not value >= 0 or value == float("inf"):
        raise ValueError(text)
    return int(value * scale)


def set_memory_ceiling(nbytes: int | None = None) -> int:
    """Cap this process's data segment at ``nbytes`` (default: :data:`MAX_MEMORY`); 0 leaves it.

    Only lowers the limit (an existing lower one is kept). With neither ``nbytes`` nor
    ``CHARANIM_MAX_MEMORY`` given, the ceiling is the default one that :func:`grant_memory` may raise
    for a validated template. Returns the ceiling in force (0: none).
    """
    import resource

    global _grantable
    explicit = nbytes is not None or bool(os.environ.get(f"CHARANIM_{MAX_MEMORY}", "").strip())
    nbytes = int(limit(MAX_MEMORY) if nbytes is None else nbytes)
    _grantable = None
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    if nbytes <= 0:
        return 0 if soft == resource.RLIM_INFINITY else int(soft)
    if hard != resource.RLIM_INFINITY:
        nbytes = min(nbytes, int(hard))
    if soft == resource.RLIM_INFINITY or nbytes <= soft:
        resource.setrlimit(resource.RLIMIT_DATA, (nbytes, hard))
        if not explicit:  # grants may raise it back up to the limit found, never past it
            _grantable = [nbytes, 0, 0, hard if soft == resource.RLIM_INFINITY else soft]
        return nbytes
    return int(soft)


def release_memory_ceiling(saved) -> None:
    """Restore the data-segment limit ``saved`` (``resource.getrlimit``) and end the grants."""
    import resource

    global _grantable
    _grantable = None
    resource.setrlimit(resource.RLIMIT_DATA, saved)


def grant_memory(points: int = 0, pixels: int = 0) -> int:
    """Raise the default ceiling to cover the work of validated input: template points, drawing pixels.

    The ceiling becomes the default plus :data:`MEMORY_PER_POINT` per point and
    :data:`MEMORY_PER_PIXEL` per pixel of the largest template and drawing seen by this command
    (reading the same character again, as ``run`` does to verify and preview it, grants nothing more).
    Called by the reader of skinning once a SkelRoot's skeletons and meshes are read and checked, and by
    the image reader once a drawing's pixels are read; a no-op under an explicit ceiling or none.
    Returns the ceiling in force (0: none).
    """
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    if _grantable is None or (points <= _grantable[1] and pixels <= _grantable[2]):
        return 0 if soft == resource.RLIM_INFINITY else int(soft)
    _grantable[1] = max(_grantable[1], int(points))
    _grantable[2] = max(_grantable[2], int(pixels))
    want = (
        _grantable[0]
        + _grantable[1] * int(limit(MEMORY_PER_POINT))
        + _grantable[2] * int(limit(MEMORY_PER_PIXEL))
    )
    if _grantable[3] != resource.RLIM_INFINITY:
        want = min(want, int(_grantable[3]))
    want = min(want, _physical_memory() * 3 // 4)  # never a ceiling the machine cannot hold
    if soft != resource.RLIM_INFINITY and want > soft:
        resource.setrlimit(resource.RLIMIT_DATA, (want, hard))
        return want
    return int(soft)


def _physical_memory() -> int:
    """Bytes of physical memory (the largest ceiling a grant reaches is 3/4 of it)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 2**62


def reserve_memory(nbytes: int) -> None:
    """Raise :class:`MemoryError` unless ``nbytes`` more could be allocated under the ceiling now.

    For libraries that do not fail cleanly when an allocation is refused (OpenImageIO's push-pull
    fill dies of SIGFPE): the probe maps ``nbytes`` untouched and frees them at once, so its cost is
    an address-space reservation, not memory.
    """
    import numpy as np

    probe = np.empty(max(int(nbytes), 0), dtype=np.uint8)
    del probe
