"""Batch manifests: read and validate the YAML/JSON file that lists templates, characters and motions.

A manifest names every input once and says which motions go with which character::

    version: 1
    defaults: {resolution: 1024, frame_range: "0:120"}
    templates:
      humanoid: rigs/humanoid.usda                 # name: path, or {path: ..., skel_root: /Root}
    motions:
      - {name: walk, file: bvh/walk.bvh}
      - {name: jump, file: bvh/jump.bvh, options: {in_place: true}}
      - {name: wave, file: bvh/wave.bvh, characters: [hero]}   # or say here who gets it
    characters:
      - name: hero
        image: drawings/hero.png
        mask: drawings/hero_mask.png               # optional
        back_image: drawings/hero_back.png         # optional: a drawing of the back (--back image)
        annotations: drawings/hero.yaml            # optional (or correspondences:)
        template: humanoid
        motions: [walk, jump]                      # optional: every motion that names no characters
        options: {resolution: 2048}                # optional per-entry overrides

Relative paths are relative to the manifest's folder. Options merge ``defaults`` < character
``options`` < motion ``options`` (a motion may only carry animation and verification options).
Everything wrong with the manifest itself (unknown key, missing file, unknown name, duplicate name,
bad option value) is a :class:`~charanim_usd.errors.ManifestError` naming the entry, raised before any
task runs, e.g. ``batch.yaml: characters[2] 'bob': image 'bob.png' does not exist``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from charanim_usd.errors import ManifestError
from charanim_usd.io.safeload import load_data

__all__ = [
    "MotionJob",
    "CharacterJob",
    "FIT_OPTIONS",
    "TEXTURE_OPTIONS",
    "ANIMATION_OPTIONS",
    "VERIFY_OPTIONS",
    "OPTION_DEFAULTS",
    "read_manifest",
    "load_manifest",
    "check_options",
]

#: Options of each step, with their defaults (those of ``charanim run``).
FIT_OPTIONS = {"contour_spacing": 1.0, "keep_poor_fit": False, "force": False, "reference_template": False}
TEXTURE_OPTIONS = {"resolution": 2048, "texture_format": "png", "backdrop": True, "back": "clean"}
ANIMATION_OPTIONS = {"map_file": None, "in_place": False, "frame_range": None, "fps": None, "up": "auto"}
VERIFY_OPTIONS = {"verify_frames": "all", "tolerance": 1e-5}
OPTION_DEFAULTS = {**FIT_OPTIONS, **TEXTURE_OPTIONS, **ANIMATION_OPTIONS, **VERIFY_OPTIONS}

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")
_TOP_KEYS = {"version", "defaults", "templates", "characters", "motions"}
_CHAR_KEYS = {
    "name",
    "image",
    "mask",
    "back_image",
    "annotations",
    "correspondences",
    "template",
    "motions",
    "options",
}
_MOTION_KEYS = {"name", "file", "options", "characters"}
_TEMPLATE_KEYS = {"path", "skel_root"}


@dataclass
class MotionJob:
    """One motion given to one character.

    Attributes
    ----------
    name : str
        Names the motion's layer (``motions/<name>.usda``) and its variant.
    path : str
        The BVH file (absolute).
    options : dict
        Animation and verification options (every key of ``ANIMATION_OPTIONS`` and ``VERIFY_OPTIONS``).
    """

    name: str
    path: str
    options: dict = field(default_factory=dict)


@dataclass
class CharacterJob:
    """One character: its inputs, its fit and texture options and its motions.

    Attributes
    ----------
    name : str
        Names the character's output folder ``OUTDIR/<name>``.
    template, image : str
        Absolute paths.
    mask, annotations, correspondences, skel_root : str or None
    back_image : str or None
        A drawing of the back: the texture's ``back`` option is then ``"image"``.
    options : dict
        Fit and texture options (every key of ``FIT_OPTIONS`` and ``TEXTURE_OPTIONS``).
    motions : list of MotionJob
    """

    name: str
    template: str
    image: str
    mask: str | None = None
    back_image: str | None = None
    annotations: str | None = None
    correspondences: str | None = None
    skel_root: str | None = None
    options: dict = field(default_factory=dict)
    motions: list = field(default_factory=list)


def _check_value(key, value, where) -> object:
    """Check one option's value; returns it normalised. ``where`` prefixes the message."""

    def bad(expected):
        return ManifestError(f"{where}: option {key!r} must be {expected}, got {value!r}")

    if key in ("backdrop", "in_place", "keep_poor_fit", "force", "reference_template"):
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if key == "resolution":
        if isinstance(value, bool) or not isinstance(value, int) or value < 16:
            raise bad("an integer >= 16")
        return value
    if key in ("contour_spacing", "tolerance", "fps"):
        if key == "fps" and value is None:
            return None
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value <= 0
        ):
            raise bad("a positive number")
        return float(value)
    choices = {
        "texture_format": ("png", "exr", "tx"),
        "back": ("clean", "mirror", "nearest"),
        "up": ("auto", "y", "z"),
    }
    if key in choices:
        if value not in choices[key]:
            raise bad(" or ".join(choices[key]))
        return value
    if key == "frame_range":
        if value is None:
            return None
        if not isinstance(value, str) or not re.fullmatch(r"\s*-?\d*\s*:\s*-?\d*\s*", value):
            raise bad("a string 'A:B' (frame indices, B excluded)")
        return value
    if key == "verify_frames":
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise bad("'all', 'A:B' or a number of frames")
        return str(value)
    if key == "map_file":
        if value is not None and not isinstance(value, str):
            raise bad("a file path")
        return value
    raise ManifestError(f"{where}: unknown option {key!r} (known: {', '.join(sorted(OPTION_DEFAULTS))})")


def check_options(options, where: str, allowed=None) -> dict:
    """Validate an option mapping; returns a normalised copy.

    Parameters
    ----------
    options : dict or None
    where : str
        Prefix of the error messages (file and entry).
    allowed : iterable of str, optional
        The keys allowed here (default: every option).

    Raises
    ------
    ManifestError
        Not a mapping, an unknown or not-allowed key, a bad value.
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ManifestError(f"{where}: options must be a mapping, got {type(options).__name__}")
    allowed = set(OPTION_DEFAULTS if allowed is None else allowed)
    out = {}
    for key, value in options.items():
        if key in OPTION_DEFAULTS and key not in allowed:
            raise ManifestError(
                f"{where}: option {key!r} cannot be set here (allowed: {', '.join(sorted(allowed))})"
            )
        out[key] = _check_value(key, value, where)
    return out


def _load(path: Path):
    """The manifest's data: YAML or JSON within the size, depth and alias limits, no duplicate keys
    (:func:`charanim_usd.io.safeload.load_data`)."""
    if not path.exists():
        raise ManifestError(f"{path}: manifest does not exist")
    return load_data(path, ManifestError, "manifest")


def read_manifest(path) -> list:
    """Read and validate a manifest; returns its jobs.

    Parameters
    ----------
    path : path-like
        ``.yaml``/``.yml`` or ``.json``.

    Returns
    -------
    list of CharacterJob
        In manifest order, each with its motions in the order the character lists them.

    Raises
    ------
    ManifestError
        The manifest is unreadable or malformed; one line naming the file (as given) and the entry.
    """
    path = Path(path)
    return load_manifest(_load(path), base=path.resolve().parent, name=str(path))


def _file(value, base: Path, where: str, role: str, required: bool = True):
    if value is None:
        if required:
            raise ManifestError(f"{where}: {role} is required")
        return None
    if not isinstance(value, str) or not value:
        raise ManifestError(f"{where}: {role} must be a file path, got {value!r}")
    p = Path(value)
    p = p if p.is_absolute() else base / p
    if not p.is_file():
        problem = "is not a regular file (a folder, FIFO or device)" if p.exists() else "does not exist"
        raise ManifestError(f"{where}: {role} {value!r} {problem}")
    return str(p.resolve())


def _entries(data, key: str, name: str) -> list:
    value = data.get(key)
    if value is None:
        raise ManifestError(f"{name}: '{key}' is required (a list)")
    if not isinstance(value, list) or not value:
        raise ManifestError(f"{name}: '{key}' must be a non-empty list")
    return value


def _entry_name(entry, where: str, seen: dict) -> str:
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ManifestError(f"{where}: 'name' must be letters, digits, '_' or '-' (got {name!r})")
    if name in seen:
        raise ManifestError(f"{where} {name!r}: duplicate name (also {seen[name]})")
    seen[name] = where
    return name


def _check_keys(entry: dict, known: set, where: str) -> None:
    """Raise ManifestError naming the first key of ``entry`` not in ``known``."""
    bad = sorted(set(entry) - known, key=str)
    if bad:
        raise ManifestError(f"{where}: unknown key {bad[0]!r} (known: {', '.join(sorted(known))})")


def _resolve_map_file(opts: dict, base: Path, where: str) -> dict:
    """``opts`` with its ``map_file`` (if any) made an absolute path to an existing file."""
    if opts.get("map_file") is not None:
        opts["map_file"] = _file(opts["map_file"], base, where, "map_file")
    return opts


def load_manifest(data, base=".", name: str = "manifest") -> list:
    """Validate an already-parsed manifest (a dict as YAML/JSON gives it); returns its jobs.

    Parameters
    ----------
    data : dict
    base : path-like
        Folder relative paths are taken from.
    name : str
        Names the manifest in messages.

    Returns
    -------
    list of CharacterJob

    Raises
    ------
    ManifestError
    """
    base = Path(base).resolve()
    if not isinstance(data, dict):
        raise ManifestError(
            f"{name}: the manifest must be a mapping with 'templates', 'characters' and 'motions'"
        )
    _check_keys(data, _TOP_KEYS, name)
    if data.get("version", 1) != 1:
        raise ManifestError(f"{name}: version {data.get('version')!r} is not supported (1)")
    defaults = check_options(data.get("defaults"), f"{name}: defaults")
    templates = _read_templates(data.get("templates"), base, name)
    motions = _read_motions(data, base, name)
    _resolve_map_file(defaults, base, f"{name}: defaults")
    jobs = []
    seen: dict = {}
    for i, entry in enumerate(_entries(data, "characters", name)):
        jobs.append(
            _read_character(entry, f"{name}: characters[{i}]", seen, base, templates, motions, defaults)
        )
    for i, entry in enumerate(data["motions"]):
        for c in entry.get("characters") or ():
            if c not in seen:
                raise ManifestError(
                    f"{name}: motions[{i}] {entry['name']!r}: character {c!r} does not exist "
                    f"in 'characters' ({', '.join(seen)})"
                )
    return jobs


def _read_templates(templates_raw, base: Path, name: str) -> dict:
    """Template name -> (absolute path, SkelRoot path or None)."""
    if not isinstance(templates_raw, dict) or not templates_raw:
        raise ManifestError(f"{name}: 'templates' must be a non-empty mapping of name: path")
    templates = {}
    for tname, entry in templates_raw.items():
        where = f"{name}: templates {tname!r}"
        if not isinstance(tname, str) or not _NAME.fullmatch(tname):
            raise ManifestError(f"{where}: template names must be letters, digits, '_' or '-'")
        if isinstance(entry, str):
            entry = {"path": entry}
        if not isinstance(entry, dict):
            raise ManifestError(f"{where}: must be a path or a mapping with 'path'")
        _check_keys(entry, _TEMPLATE_KEYS, where)
        skel_root = entry.get("skel_root")
        if skel_root is not None and (not isinstance(skel_root, str) or not skel_root.startswith("/")):
            raise ManifestError(f"{where}: skel_root must be an absolute prim path, got {skel_root!r}")
        templates[tname] = (_file(entry.get("path"), base, where, "path"), skel_root)
    return templates


def _read_motions(data: dict, base: Path, name: str) -> dict:
    """Motion name -> (absolute BVH path, its options, the characters it names or None), in order."""
    motions = {}
    seen: dict = {}
    motion_allowed = set(ANIMATION_OPTIONS) | set(VERIFY_OPTIONS)
    for i, entry in enumerate(_entries(data, "motions", name)):
        where = f"{name}: motions[{i}]"
        if not isinstance(entry, dict):
            raise ManifestError(f"{where}: must be a mapping with 'name' and 'file'")
        mname = _entry_name(entry, where, seen)
        where = f"{where} {mname!r}"
        _check_keys(entry, _MOTION_KEYS, where)
        opts = _resolve_map_file(
            check_options(entry.get("options"), where, allowed=motion_allowed), base, where
        )
        chars = entry.get("characters")
        if chars is not None and (
            not isinstance(chars, list) or not chars or not all(isinstance(c, str) for c in chars)
        ):
            raise ManifestError(f"{where}: 'characters' must be a non-empty list of character names")
        motions[mname] = (_file(entry.get("file"), base, where, "file"), opts, chars)
    return motions


def _character_motions(entry: dict, where: str, cname: str, motions: dict) -> list:
    """The names of the motions that go with a character, in order.

    A motion naming its characters goes to them; a character listing its motions gets those; a motion
    naming no character goes to every character that lists none.
    """
    names = entry.get("motions")
    if names is not None:
        if not isinstance(names, list) or not names or not all(isinstance(m, str) for m in names):
            raise ManifestError(f"{where}: 'motions' must be a non-empty list of motion names")
        if len(set(names)) != len(names):
            dup = next(m for m in names if names.count(m) > 1)
            raise ManifestError(f"{where}: motion {dup!r} is listed twice")
    named = [m for m, (_, _, chars) in motions.items() if chars is not None and cname in chars]
    if names is None:
        names = [m for m, (_, _, chars) in motions.items() if chars is None] + named
    else:
        names = names + [m for m in named if m not in names]
    if not names:
        raise ManifestError(f"{where}: no motion goes with this character")
    return names


def _read_character(
    entry, where: str, seen: dict, base: Path, templates: dict, motions: dict, defaults: dict
):
    """One ``characters`` entry as a CharacterJob with its motions."""
    if not isinstance(entry, dict):
        raise ManifestError(f"{where}: must be a mapping with 'name', 'image' and 'template'")
    cname = _entry_name(entry, where, seen)
    where = f"{where} {cname!r}"
    _check_keys(entry, _CHAR_KEYS, where)
    tname = entry.get("template")
    if tname is None and len(templates) == 1:
        tname = next(iter(templates))
    if tname not in templates:
        raise ManifestError(f"{where}: template {tname!r} is not in 'templates' ({', '.join(templates)})")
    opts = _resolve_map_file(check_options(entry.get("options"), where), base, where)
    image = _file(entry.get("image"), base, where, "image")
    mask = _file(entry.get("mask"), base, where, "mask", required=False)
    back_image = _file(entry.get("back_image"), base, where, "back_image", required=False)
    if back_image is not None and "back" in opts:
        raise ManifestError(f"{where}: give back_image or the option 'back', not both")
    ann = _file(entry.get("annotations"), base, where, "annotations", required=False)
    corr = _file(entry.get("correspondences"), base, where, "correspondences", required=False)
    if ann is not None and corr is not None:
        raise ManifestError(f"{where}: give annotations or correspondences, not both")
    names = _character_motions(entry, where, cname, motions)
    merged = {**OPTION_DEFAULTS, **defaults, **opts}
    if back_image is not None:
        merged["back"] = "image"
    job = CharacterJob(
        name=cname,
        template=templates[tname][0],
        skel_root=templates[tname][1],
        image=image,
        mask=mask,
        back_image=back_image,
        annotations=ann,
        correspondences=corr,
        options={k: merged[k] for k in (*FIT_OPTIONS, *TEXTURE_OPTIONS)},
    )
    for mname in names:
        if mname not in motions:
            raise ManifestError(
                f"{where}: motion {mname!r} does not exist in 'motions' ({', '.join(motions)})"
            )
        mpath, mopts, _ = motions[mname]
        mm = {**merged, **mopts}
        job.motions.append(MotionJob(mname, mpath, {k: mm[k] for k in (*ANIMATION_OPTIONS, *VERIFY_OPTIONS)}))
    return job
