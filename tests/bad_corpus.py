"""A generated corpus of bad input for the command line: BVH, images, USD stages, manifests, CLI misuse,
outputs aimed at inputs.

:func:`build` writes every bad file into a work folder (from the bundled sample stages, mutated by code)
and returns the cases: the arguments of ``charanim``, and a text the error line must hold (the file
or option it names). Every case must fail with exit 1 and one line, leave every file as it was and
write nothing.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SAMPLES = Path(__file__).resolve().parent.parent / "sample_stages"


@dataclass(frozen=True)
class Case:
    """One bad run: ``charanim *argv`` must fail with one line containing ``names``."""

    id: str
    argv: tuple
    names: str
    #: run in a child process whose peak memory is measured (tests/test_bad_inputs.py)
    heavy: bool = False


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def huge_png(width: int, height: int) -> bytes:
    """A tiny PNG file whose header claims ``width`` x ``height`` pixels (its pixel data is one row)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    raw = zlib.compress(b"\0" + b"\0" * 3 * min(width, 64))
    return (
        b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", raw) + _png_chunk(b"IEND", b"")
    )


#: a stick figure as horizontal bands ``(top, bottom, [(left, right), ...])`` of ink, in fractions
FIGURE_BANDS = (
    (0.1, 0.2, [(0.45, 0.55)]),
    (0.2, 0.22, [(0.48, 0.52)]),
    (0.22, 0.28, [(0.2, 0.8)]),
    (0.28, 0.5, [(0.2, 0.26), (0.4, 0.6), (0.74, 0.8)]),
    (0.5, 0.55, [(0.4, 0.6)]),
    (0.55, 0.9, [(0.4, 0.48), (0.52, 0.6)]),
)


def banded_png(width: int, height: int, bands=FIGURE_BANDS, block: int = 16) -> bytes:
    """A real ``width`` x ``height`` RGB PNG of dark ink ``bands`` on white paper, a few hundred KB
    for 100 MP: every ``block`` rows of one band compress once (a full flush resets deflate's
    history, so the same rows give the same bytes) and the stream repeats them; the Adler-32 of the
    whole is computed. Deterministic, and ~0.3 s for 100 MP."""
    paper, ink = b"\xff\xff\xff", b"\x1e\x1e\x28"

    def row(spans) -> bytes:
        r = bytearray(paper * width)
        for a, b in spans:
            x0, x1 = int(a * width), int(b * width)
            r[3 * x0 : 3 * x1] = ink * (x1 - x0)
        return b"\0" + bytes(r)

    rows, y = [], 0
    for top, bottom, spans in bands:
        y0, y1 = int(round(top * height)), int(round(bottom * height))
        rows += [((), y0 - y)] if y0 > y else []
        rows.append((spans, y1 - y0))
        y = y1
    rows += [((), height - y)] if height > y else []
    c = zlib.compressobj(6)
    parts, adler = [c.compress(b"") + c.flush(zlib.Z_FULL_FLUSH)], 1  # the zlib header alone
    for spans, n in rows:
        r = row(spans)
        full, rest = divmod(n, block)
        if full:
            data = r * block
            once = c.compress(data) + c.flush(zlib.Z_FULL_FLUSH)
            parts += [once] * full
            for _ in range(full):
                adler = zlib.adler32(data, adler)
        if rest:
            parts.append(c.compress(r * rest) + c.flush(zlib.Z_FULL_FLUSH))
            adler = zlib.adler32(r * rest, adler)
    end = c.flush()  # the final empty block, then the Adler-32 of what this compressor saw
    parts.append(end[:-4] + struct.pack(">I", adler & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = b"".join(parts)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", idat)
        + _png_chunk(b"IEND", b"")
    )


def deep_bvh(depth: int) -> str:
    """A valid-looking BVH whose joints form one chain ``depth`` joints deep."""
    s = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    for i in range(depth):
        s += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    s += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * (depth + 1)
    s += ["MOTION", "Frames: 1", "Frame Time: 0.0333", " ".join(["0"] * 3 * (depth + 1))]
    return "\n".join(s) + "\n"


def _bvh_cases(w: Path, walk: str) -> list:
    bad = w / "bad"
    lines = walk.splitlines()
    motion_at = lines.index("MOTION")
    first_values = lines[motion_at + 3].split()

    def with_line(k: int, text: str) -> str:
        out = list(lines)
        out[k] = text
        return "\n".join(out) + "\n"

    def first_value(token: str) -> str:
        return with_line(motion_at + 3, " ".join([token] + first_values[1:]))

    def replace_once(old: str, new: str) -> str:
        assert old in walk, old
        return walk.replace(old, new, 1)

    texts = {
        "empty": "",
        "spaces": "   \n\n  \n",
        "truncated_5pct": walk[: len(walk) // 20],
        "truncated_20pct": walk[: len(walk) // 5],
        "truncated_at_motion": walk[: walk.index("MOTION")],
        "truncated_after_frames": walk[: walk.index("Frame Time")],
        "truncated_90pct": walk[: int(len(walk) * 0.9)],
        "typo_joint": replace_once("JOINT", "JIONT"),
        "typo_offset": replace_once("OFFSET", "OFSET"),
        "typo_channels": replace_once("CHANNELS", "CHANELS"),
        "typo_motion": replace_once("MOTION", "MOTON"),
        "typo_frames": replace_once("Frames:", "Framez:"),
        "typo_frame_time": replace_once("Frame Time:", "Frame Tim:"),
        "typo_root": replace_once("ROOT", "RUT"),
        "typo_hierarchy": replace_once("HIERARCHY", "HIERARCY"),
        "channels_count_high": replace_once("CHANNELS 3", "CHANNELS 4"),
        "channels_count_low": replace_once("CHANNELS 6", "CHANNELS 2"),
        "unknown_channel": replace_once("Xrotation", "Wrotation"),
        "value_word": first_value("abc"),
        "value_nan": first_value("nan"),
        "value_inf": first_value("inf"),
        "value_1e308": first_value("1e308"),
        "value_1e999": first_value("1e999"),
        "value_hex": first_value("0x10"),
        "value_double_minus": first_value("--1"),
        "value_huge_token": first_value("9" * 200_000),
        "value_nul": first_value("1\x002"),
        "offset_nan": replace_once("OFFSET", "OFFSET nan nan nan #"),
        "offset_word": replace_once("OFFSET", "OFFSET a b c #"),
        "offset_1e400": replace_once("OFFSET", "OFFSET 1e400 0 0 #"),
        "frames_negative": with_line(motion_at + 1, "Frames: -1"),
        "frames_word": with_line(motion_at + 1, "Frames: many"),
        "frames_huge": with_line(motion_at + 1, "Frames: 999999999999999"),
        "frames_float": with_line(motion_at + 1, "Frames: 1e5"),
        "frames_zero": with_line(motion_at + 1, "Frames: 0"),
        "frames_one_more": with_line(motion_at + 1, f"Frames: {len(lines) - motion_at - 3 + 1}"),
        "frames_one_less": with_line(motion_at + 1, f"Frames: {len(lines) - motion_at - 3 - 1}"),
        "frames_10M": with_line(motion_at + 1, "Frames: 10000000"),
        "frame_time_zero": with_line(motion_at + 2, "Frame Time: 0"),
        "frame_time_negative": with_line(motion_at + 2, "Frame Time: -0.1"),
        "frame_time_denormal": with_line(motion_at + 2, "Frame Time: 5e-324"),
        "frame_time_1e-300": with_line(motion_at + 2, "Frame Time: 1e-300"),
        "frame_time_nan": with_line(motion_at + 2, "Frame Time: nan"),
        "frame_time_inf": with_line(motion_at + 2, "Frame Time: inf"),
        "frame_time_word": with_line(motion_at + 2, "Frame Time: fast"),
        "frame_time_1e9": with_line(motion_at + 2, "Frame Time: 1e9"),
        "brace_missing": walk[: walk.index("MOTION")].rstrip().rstrip("}")
        + "\n"
        + walk[walk.index("MOTION") :],
        "brace_extra": walk.replace("MOTION", "}\nMOTION", 1),
        "deep_500": deep_bvh(500),
        "deep_5000": deep_bvh(5000),
        "motion_only": walk[walk.index("MOTION") :],
        "hierarchy_only": walk[: walk.index("MOTION")],
        "short_line": with_line(motion_at + 3, " ".join(first_values[:-1])),
        "long_line": with_line(motion_at + 3, " ".join(first_values + ["0"])),
        "json_instead": json.dumps({"frames": 3}),
        "usda_instead": '#usda 1.0\ndef Xform "A" {}\n',
    }
    cases = []
    for name, text in texts.items():
        path = bad / f"{name}.bvh"
        path.write_bytes(text.encode("utf-8", "surrogateescape"))
        cases.append(Case(f"bvh-{name}", ("bvh2usd", str(path), "-o", str(w / "out" / "m.usda")), path.name))
    binary = bad / "binary.bvh"
    binary.write_bytes(bytes(range(256)) * 40)
    latin = bad / "latin1.bvh"
    latin.write_bytes(first_value("1\xe9").encode("latin-1"))
    for path in (binary, latin):
        cases.append(
            Case(f"bvh-{path.stem}", ("bvh2usd", str(path), "-o", str(w / "out" / "m.usda")), path.name)
        )
    specials = {
        "missing": bad / "missing.bvh",
        "folder": bad / "a_folder.bvh",
        "fifo": bad / "fifo.bvh",
        "device": Path("/dev/zero"),
        "dev_null": Path("/dev/null"),
    }
    specials["folder"].mkdir()
    os.mkfifo(specials["fifo"])
    for name, path in specials.items():
        cases.append(Case(f"bvh-{name}", ("bvh2usd", str(path), "-o", str(w / "out" / "m.usda")), path.name))
    # the same bad motions through the commands that retarget them
    template = str(w / "in" / "template_humanoid.usda")
    for name in ("typo_joint", "frames_huge", "frame_time_denormal", "deep_5000", "value_1e308"):
        path = str(bad / f"{name}.bvh")
        cases.append(
            Case(f"animate-{name}", ("animate", template, path, "-o", str(w / "out" / "a.usda")), name)
        )
        cases.append(Case(f"retarget-map-{name}", ("retarget-map", path, template), name))
    for name in ("fifo", "device"):
        cases.append(
            Case(
                f"animate-{name}",
                ("animate", template, str(specials[name]), "-o", str(w / "out" / "a.usda")),
                specials[name].name,
            )  # fmt: skip
        )
    return cases


def _image_cases(w: Path) -> list:
    bad = w / "bad"
    png = (w / "in" / "character.png").read_bytes()
    files = {
        "empty.png": b"",
        "text.png": b"this is not an image\n",
        "magic_only.png": png[:8],
        "cut_in_header.png": png[:20],
        "cut_after_header.png": png[:33],
        "cut_100.png": png[:100],
        "cut_half.png": png[: len(png) // 2],
        "cut_end.png": png[:-20],
        "flipped_bytes.png": png[:50] + bytes(b ^ 0xFF for b in png[50:400]) + png[400:],
        "huge_20000.png": huge_png(20000, 20000),
        "wide_200M.png": huge_png(200_000_000, 1),
        "tall_1e9.png": huge_png(1, 1_000_000_000),
        "usda.png": b"#usda 1.0\n",
        "tiff_magic.tif": b"II*\0" + b"\0" * 64,
        "jpeg_magic.jpg": b"\xff\xd8\xff\xe0" + b"\0" * 64,
        "exr_magic.exr": b"\x76\x2f\x31\x01" + b"\0" * 64,
        "gif_magic.gif": b"GIF89a" + b"\0" * 16,
    }
    for name, data in files.items():
        (bad / name).write_bytes(data)
    template = str(w / "in" / "template_humanoid.usda")
    image = str(w / "in" / "character.png")
    out = str(w / "out" / "f.usda")
    cases = [Case(f"image-{n}", ("fit", template, str(bad / n), "-o", out), n) for n in files]
    for n in ("empty.png", "text.png", "cut_after_header.png", "huge_20000.png", "tiff_magic.tif"):
        cases.append(Case(f"mask-{n}", ("fit", template, image, "--mask", str(bad / n), "-o", out), n))
    # drawings just under the 100 MP limit: read in bands at the 16 MP working resolution
    (bad / "paper_95MP.png").write_bytes(banded_png(10000, 9500, bands=()))
    (bad / "mask_60MP.png").write_bytes(banded_png(8000, 7500))
    cases.append(Case("image-big-paper_95MP", ("fit", template, str(bad / "paper_95MP.png"), "-o", out),
                      "paper_95MP.png", heavy=True))  # fmt: skip
    cases.append(Case("mask-60MP_other_size", ("fit", template, image, "--mask", str(bad / "mask_60MP.png"), "-o", out),
                      "mask_60MP.png"))  # fmt: skip
    (bad / "img_folder.png").mkdir()
    os.mkfifo(bad / "img_fifo.png")
    for name, path in (("folder", bad / "img_folder.png"), ("fifo", bad / "img_fifo.png"),
                       ("device", Path("/dev/zero")), ("missing", bad / "nope.png")):  # fmt: skip
        cases.append(Case(f"image-{name}", ("fit", template, str(path), "-o", out), path.name))
    return cases


def _override(w: Path, name: str, author) -> Path:
    """A stage that sublayers the bundled template and overrides something with ``author(stage, prims)``."""
    from pxr import Usd, UsdGeom, UsdSkel

    path = w / "bad" / f"{name}.usda"
    template = Usd.Stage.Open(str(w / "in" / "template_humanoid.usda"))
    skel = next(p for p in template.Traverse() if p.IsA(UsdSkel.Skeleton))
    mesh = next(p for p in template.Traverse() if p.IsA(UsdGeom.Mesh))
    stage = Usd.Stage.CreateNew(str(path))
    stage.GetRootLayer().subLayerPaths.append("../in/template_humanoid.usda")
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    author(stage, stage.GetPrimAtPath(skel.GetPath()), stage.GetPrimAtPath(mesh.GetPath()))
    stage.Save()
    return path


def _usd_mutations():
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    def points(stage, skel, mesh, value):
        attr = UsdGeom.Mesh(mesh).GetPointsAttr()
        p = np.array(attr.Get(), dtype=np.float32)
        p[7] = value
        attr.Set(Vt.Vec3fArray.FromNumpy(p))

    def bind(stage, skel, mesh, matrix):
        attr = UsdSkel.Skeleton(skel).GetBindTransformsAttr()
        b = list(attr.Get())
        b[4] = matrix
        attr.Set(Vt.Matrix4dArray(b))

    def primvar(stage, skel, mesh, which, edit):
        api = UsdSkel.BindingAPI(mesh)
        pv = api.GetJointIndicesPrimvar() if which == "indices" else api.GetJointWeightsPrimvar()
        arr = np.array(pv.Get())
        arr = edit(arr)
        pv.Set(
            Vt.IntArray.FromNumpy(arr.astype(np.int32))
            if which == "indices"
            else Vt.FloatArray.FromNumpy(arr.astype(np.float32))
        )

    def topology(stage, skel, mesh, which, edit):
        m = UsdGeom.Mesh(mesh)
        attr = m.GetFaceVertexIndicesAttr() if which == "indices" else m.GetFaceVertexCountsAttr()
        arr = np.array(attr.Get())
        attr.Set(Vt.IntArray.FromNumpy(edit(arr).astype(np.int32)))

    def edit(arr, k, v):
        arr = arr.copy()
        arr[k] = v
        return arr

    nan_matrix = Gf.Matrix4d(1)
    nan_matrix.SetTranslate(Gf.Vec3d(float("nan"), 0, 0))
    return {
        "nan_point": lambda s, k, m: points(s, k, m, np.nan),
        "inf_point": lambda s, k, m: points(s, k, m, np.inf),
        "singular_bind": lambda s, k, m: bind(s, k, m, Gf.Matrix4d(0)),
        "nan_bind": lambda s, k, m: bind(s, k, m, nan_matrix),
        "weights_short": lambda s, k, m: primvar(s, k, m, "weights", lambda a: a[:-5]),
        "indices_short": lambda s, k, m: primvar(s, k, m, "indices", lambda a: a[:-3]),
        "index_negative": lambda s, k, m: primvar(s, k, m, "indices", lambda a: edit(a, 3, -5)),
        "index_past_end": lambda s, k, m: primvar(s, k, m, "indices", lambda a: edit(a, 3, 999)),
        "weight_nan": lambda s, k, m: primvar(s, k, m, "weights", lambda a: edit(a, 2, np.nan)),
        "weights_zero": lambda s, k, m: primvar(s, k, m, "weights", lambda a: a * 0),
        "weight_negative": lambda s, k, m: primvar(s, k, m, "weights", lambda a: edit(a, 0, -1.0)),
        "face_index_past_end": lambda s, k, m: topology(s, k, m, "indices", lambda a: edit(a, 0, 10**7)),
        "face_index_negative": lambda s, k, m: topology(s, k, m, "indices", lambda a: edit(a, 0, -1)),
        "face_counts_off": lambda s, k, m: topology(s, k, m, "counts", lambda a: edit(a, 0, a[0] + 1)),
        "up_axis_x": lambda s, k, m: s.SetMetadata("upAxis", "X"),
        "meters_per_unit_zero": lambda s, k, m: s.SetMetadata("metersPerUnit", 0.0),
        "meters_per_unit_negative": lambda s, k, m: s.SetMetadata("metersPerUnit", -1.0),
        "no_joints": lambda s, k, m: UsdSkel.Skeleton(k).GetJointsAttr().Set([]),
    }


def _usd_cases(w: Path) -> list:
    bad = w / "bad"
    usdc = (w / "in" / "template_humanoid.usdc").read_bytes()
    raw = {
        "empty.usda": b"",
        "garbage.usda": b'#usda 1.0\ndef Xform "A" {\n  float x = \n',
        "not_usd.usda": b"hello\n",
        "binary.usdc": bytes(range(256)) * 16,
        "header_only.usdc": usdc[:88],
        "cut_10pct.usdc": usdc[: len(usdc) // 10],
        "cut_90pct.usdc": usdc[: int(len(usdc) * 0.9)],
        "zeros.usdc": b"PXR-USDC" + b"\0" * 4096,
        "garbage.usdz": b"PK\x03\x04" + b"\0" * 100,
        "text.txt": b"#usda 1.0\n",
        "missing_sublayer.usda": b"#usda 1.0\n(\n    subLayers = [@./nope.usda@]\n)\n",
        "missing_reference.usda": b'#usda 1.0\ndef SkelRoot "R" (references = @./nope.usda@) {}\n',
        "no_skelroot.usda": b'#usda 1.0\n(upAxis = "Y")\ndef Xform "A" {}\n',
        "empty_skelroot.usda": b'#usda 1.0\n(upAxis = "Y")\ndef SkelRoot "A" {}\n',
        "control_chars.usda": b'#usda 1.0\ndef Xform "A\x01\x02" {}\n',
        "not_utf8.usda": b'#usda 1.0\ndef Xform "A" {\n  custom string s = "\xf2\xac"\n  float x = \xf2\n}\n',
    }
    # a crate file whose token table claims 2**31 tokens (USD would allocate tens of GB for it)
    toc = struct.unpack("<Q", usdc[16:24])[0]
    bomb = bytearray(usdc)
    for i in range(struct.unpack("<Q", usdc[toc : toc + 8])[0]):
        off = toc + 8 + 32 * i
        if bytes(usdc[off : off + 16]).rstrip(b"\0") == b"TOKENS":
            start = struct.unpack("<q", usdc[off + 16 : off + 24])[0]
            bomb[start : start + 8] = struct.pack("<Q", 2**31)
    raw["token_bomb.usdc"] = bytes(bomb)
    for name, data in raw.items():
        (bad / name).write_bytes(data)
    out = str(w / "out" / "a.usda")
    bvh = str(w / "in" / "walk.bvh")
    image = str(w / "in" / "character.png")
    cases = []
    for name in raw:
        path = str(bad / name)
        cases.append(Case(f"usd-animate-{name}", ("animate", path, bvh, "-o", out), name))
        # info summarizes whatever opens (a missing sublayer is a warning there)
        opens = ("no_skelroot.usda", "empty_skelroot.usda", "control_chars.usda", "missing_reference.usda")
        if name not in (*opens, "missing_sublayer.usda"):
            cases.append(Case(f"usd-info-{name}", ("info", path), name))
    for name in ("token_bomb.usdc", "cut_10pct.usdc", "empty.usda", "missing_sublayer.usda"):
        cases.append(Case(f"usd-fit-{name}", ("fit", str(bad / name), image, "-o", out), name))
        if name != "missing_sublayer.usda":
            cases.append(Case(f"usd-verify-{name}", ("verify", str(bad / name)), name))
    for name, author in _usd_mutations().items():
        path = _override(w, name, author)
        cases.append(Case(f"usd-animate-{name}", ("animate", str(path), bvh, "-o", out), path.name))
    for name in ("nan_point", "singular_bind", "weights_short", "up_axis_x", "meters_per_unit_zero"):
        path = str(bad / f"{name}.usda")
        cases.append(Case(f"usd-fit-{name}", ("fit", path, image, "-o", out), f"{name}.usda"))
        cases.append(
            Case(f"usd-run-{name}", ("run", path, image, bvh, "-o", str(w / "out" / "run")), f"{name}.usda")
        )
    (bad / "stage_folder.usda").mkdir()
    os.mkfifo(bad / "stage_fifo.usda")
    for name in ("stage_folder.usda", "stage_fifo.usda", "nope.usda"):
        cases.append(Case(f"usd-info-{name}", ("info", str(bad / name)), name))
    return cases


def _manifest(**changes) -> dict:
    doc = {
        "version": 1,
        "defaults": {"resolution": 64},
        "templates": {"humanoid": "../in/template_humanoid.usda"},
        "motions": [{"name": "walk", "file": "../in/walk.bvh"}],
        "characters": [{"name": "hero", "image": "../in/character.png", "template": "humanoid"}],
    }
    doc.update(changes)
    return doc


def _char(**changes) -> list:
    return [{"name": "hero", "image": "../in/character.png", "template": "humanoid", **changes}]


def _manifest_cases(w: Path) -> list:
    bad = w / "bad"
    docs = {
        "not_mapping": [1, 2, 3],
        "version_2": _manifest(version=2),
        "unknown_key": _manifest(extra=1),
        "no_characters": _manifest(characters=[]),
        "characters_not_list": _manifest(characters="hero"),
        "name_newline": _manifest(characters=_char(name="hero\n")),
        "name_dotdot": _manifest(characters=_char(name="..")),
        "name_slash": _manifest(characters=_char(name="a/b")),
        "name_empty": _manifest(characters=_char(name="")),
        "name_number": _manifest(characters=_char(name=12)),
        "name_control": _manifest(characters=_char(name="he\x07ro")),
        "template_name_slash": _manifest(templates={"a/b": "../in/template_humanoid.usda"}),
        "missing_image": _manifest(characters=_char(image="../in/nope.png")),
        "missing_template": _manifest(templates={"humanoid": "../in/nope.usda"}),
        "missing_motion": _manifest(motions=[{"name": "walk", "file": "../in/nope.bvh"}]),
        "unknown_template": _manifest(characters=_char(template="robot")),
        "resolution_huge": _manifest(defaults={"resolution": 1000000}),
        "resolution_word": _manifest(defaults={"resolution": "big"}),
        "fps_huge": _manifest(defaults={"fps": 1e7}),
        "fps_zero": _manifest(defaults={"fps": 0}),
        "verify_frames_huge": _manifest(defaults={"verify_frames": "0:1e12"}),
        "verify_frames_word": _manifest(defaults={"verify_frames": "some"}),
        "frame_range_word": _manifest(defaults={"frame_range": "abc"}),
        "unknown_option": _manifest(defaults={"colour": "red"}),
        "template_up_x": _manifest(templates={"humanoid": "up_axis_x.usda"}),
        "template_nan": _manifest(templates={"humanoid": "nan_point.usda"}),
        "duplicate_names": _manifest(characters=_char() + _char()),
        # found by reading every input before the first fit (layers/preflight.py)
        "motion_malformed": _manifest(motions=[{"name": "walk", "file": "typo_joint.bvh"}]),
        "motion_frames_huge": _manifest(motions=[{"name": "walk", "file": "frames_huge.bvh"}]),
        "motion_deep": _manifest(motions=[{"name": "walk", "file": "deep_5000.bvh"}]),
        "motion_range_past_end": _manifest(
            motions=[{"name": "walk", "file": "../in/walk.bvh", "options": {"frame_range": "5000:6000"}}]
        ),
        "second_motion_malformed": _manifest(
            motions=[{"name": "walk", "file": "../in/walk.bvh"}, {"name": "bad", "file": "value_1e308.bvh"}]
        ),
        "image_text": _manifest(characters=_char(image="text.png")),
        "image_huge": _manifest(characters=_char(image="huge_20000.png")),
        "mask_text": _manifest(characters=_char(mask="text.png")),
        "annotations_bad": _manifest(characters=_char(annotations="syntax.yaml")),
    }
    want = {
        "motion_malformed": "typo_joint.bvh",
        "motion_frames_huge": "frames_huge.bvh",
        "motion_deep": "deep_5000.bvh",
        "motion_range_past_end": "walk.bvh",
        "second_motion_malformed": "value_1e308.bvh",
        "image_text": "text.png",
        "image_huge": "huge_20000.png",
        "mask_text": "text.png",
        "annotations_bad": "syntax.yaml",
    }
    cases = []
    out = str(w / "out" / "batch")
    for name, doc in docs.items():
        for ext in (".yaml", ".json"):
            path = bad / f"m_{name}{ext}"
            path.write_text(json.dumps(doc) if ext == ".json" else _yaml(doc))
            cases.append(
                Case(
                    f"manifest-{name}{ext}",
                    ("batch", str(path), "-o", out, "--workers", "0"),
                    want.get(name, path.name),
                )
            )
    texts = {
        "alias_bomb.yaml": "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
        + "".join(f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdefgh", "bcdefghi")),
        "alias_many.yaml": "a: &a 1\nb: [" + ", ".join(["*a"] * 5000) + "]\n",
        "deep.yaml": "[" * 5000 + "]" * 5000 + "\n",
        "deep_map.yaml": "".join("  " * i + f"k{i}:\n" for i in range(300)) + "  " * 300 + "v\n",
        "deep.json": "[" * 100000 + "]" * 100000,
        "duplicate_key.yaml": _yaml(_manifest()).replace("version: 1\n", "version: 1\nversion: 1\n"),
        "duplicate_character_key.yaml": "version: 1\ncharacters:\n- name: hero\n  name: villain\n",
        "duplicate_key.json": '{"version": 1, "version": 1}',
        "syntax.yaml": "version: 1\ncharacters: [\n",
        "syntax.json": '{"version": 1,',
        "tabs.yaml": "version: 1\n\tcharacters: []\n",
        "binary.yaml": bytes(range(256)).decode("latin-1"),
        "empty.yaml": "",
        "python_tag.yaml": "!!python/object/apply:os.system ['true']\n",
    }
    for name, text in texts.items():
        (bad / name).write_text(text, encoding="utf-8", errors="surrogateescape")
    big = bad / "big.yaml"
    with open(big, "w") as fh:
        fh.write("version: 1\n# " + "x" * (17 * 2**20) + "\n")
    (bad / "manifest_folder.yaml").mkdir()
    os.mkfifo(bad / "manifest_fifo.yaml")
    for name in [*texts, "big.yaml", "manifest_folder.yaml", "manifest_fifo.yaml", "nope.yaml"]:
        cases.append(Case(f"manifest-{name}", ("batch", str(bad / name), "-o", out, "--workers", "0"), name))
    return cases


def _yaml(doc) -> str:
    import yaml

    return yaml.safe_dump(doc, sort_keys=False)


def _cli_cases(w: Path) -> list:
    i = w / "in"
    t, img, bvh = str(i / "template_humanoid.usda"), str(i / "character.png"), str(i / "walk.bvh")
    run = ("run", t, img, bvh, "-o", str(w / "out" / "run"))
    anim = ("animate", t, bvh, "-o", str(w / "out" / "a.usda"))
    fitted, textured = str(i / "fit.usda"), str(i / "textured.usda")
    bad = w / "bad"
    (bad / "map_bomb.yaml").write_text((bad / "alias_bomb.yaml").read_text())
    (bad / "map_dup.json").write_text('{"map": {"Hips": "Hips", "Hips": "Spine"}}')
    (bad / "corr_deep.json").write_text("[" * 100000 + "]" * 100000)
    (bad / "corr_garbage.json").write_text("{not json")
    (bad / "annot_bomb.yaml").write_text((bad / "alias_bomb.yaml").read_text())
    (bad / "annot_dup.yaml").write_text("width: 10\nwidth: 20\nheight: 10\nskeleton: []\n")
    argvs = {
        "run_resolution_small": (*run, "--resolution", "8"),
        "run_resolution_huge": (*run, "--resolution", "1000000"),
        "run_fps_zero": (*run, "--fps", "0"),
        "run_fps_huge": (*run, "--fps", "1e7"),
        "run_fps_nan": (*run, "--fps", "nan"),
        "run_fps_negative": (*run, "--fps", "-5"),
        "run_range_word": (*run, "--range", "abc"),
        "run_range_empty": (*run, "--range", "500:600"),
        "run_range_equal": (*run, "--range", "5:5"),
        "run_verify_word": (*run, "--verify-frames", "abc"),
        "run_verify_huge": (*run, "--verify-frames", "0:1e12"),
        "run_verify_zero": (*run, "--verify-frames", "0"),
        "run_name_dotdot": (*run, "--name", "../template_humanoid"),
        "run_name_newline": (*run, "--name", "a\nb"),
        "run_name_empty": (*run, "--name", ""),
        "run_name_hidden": (*run, "--name", ".hidden"),
        "run_name_slash": (*run, "--name", "a/b"),
        "run_max_memory_word": (*run, "--max-memory", "lots"),
        "run_max_memory_negative": (*run, "--max-memory", "-1"),
        "run_map_bomb": (*run, "--map", str(bad / "map_bomb.yaml")),
        "run_map_dup": (*run, "--map", str(bad / "map_dup.json")),
        "run_map_missing": (*run, "--map", str(bad / "nope.json")),
        "run_mask_fifo": (*run, "--mask", str(bad / "img_fifo.png")),
        "animate_fps_huge": (*anim, "--fps", "1e7"),
        "animate_range_word": (*anim, "--range", "x:y"),
        "animate_map_bomb": (*anim, "--map", str(bad / "map_bomb.yaml")),
        "animate_skel_root": (*anim, "--skel-root", "/Nope"),
        "fit_corr_deep": (
            "fit",
            t,
            img,
            "--correspondences",
            str(bad / "corr_deep.json"),
            "-o",
            str(w / "out" / "f.usda"),
        ),
        "fit_corr_garbage": (
            "fit",
            t,
            img,
            "--correspondences",
            str(bad / "corr_garbage.json"),
            "-o",
            str(w / "out" / "f.usda"),
        ),
        "fit_annot_bomb": (
            "fit",
            t,
            img,
            "--annotations",
            str(bad / "annot_bomb.yaml"),
            "-o",
            str(w / "out" / "f.usda"),
        ),
        "fit_annot_dup": (
            "fit",
            t,
            img,
            "--annotations",
            str(bad / "annot_dup.yaml"),
            "-o",
            str(w / "out" / "f.usda"),
        ),
        "fit_missing_folder": ("fit", t, img, "-o", str(w / "out" / "nope" / "f.usda")),
        "texture_resolution_huge": (
            "texture",
            fitted,
            "-o",
            str(w / "out" / "t.usda"),
            "--resolution",
            "1000000",
        ),
        "texture_resolution_small": ("texture", fitted, "-o", str(w / "out" / "t.usda"), "--resolution", "4"),
        "texture_resolution_8192": (
            "texture",
            fitted,
            "-o",
            str(w / "out" / "t.usda"),
            "--resolution",
            "8192",
        ),
        "run_resolution_8192": (*run, "--resolution", "8192"),
        "verify_frames_huge": ("verify", textured, "--frames", "0:1e12"),
        "validate_unknown_rule": ("validate", textured, "--rules", "nope"),
        "bvh2usd_txt": ("bvh2usd", bvh, "-o", str(w / "out" / "m.txt")),
        "bvh2usd_scale_nan": ("bvh2usd", bvh, "-o", str(w / "out" / "m.usda"), "--scale", "nan"),
        "bvh2usd_scale_huge": ("bvh2usd", bvh, "-o", str(w / "out" / "m.usda"), "--scale", "1e300"),
        "bvh2usd_out_folder": ("bvh2usd", bvh, "-o", str(w / "out")),
    }
    names = {
        "run_map_bomb": "map_bomb.yaml", "run_map_dup": "map_dup.json",
        "run_map_missing": "nope.json", "run_mask_fifo": "img_fifo.png", "animate_map_bomb": "map_bomb.yaml",
        "fit_corr_deep": "corr_deep.json", "fit_corr_garbage": "corr_garbage.json",
        "fit_annot_bomb": "annot_bomb.yaml", "fit_annot_dup": "annot_dup.yaml", "fit_missing_folder": "nope",
        "bvh2usd_txt": "m.txt", "bvh2usd_scale_nan": "--scale", "bvh2usd_scale_huge": "walk.bvh",
        "bvh2usd_out_folder": "out", "animate_skel_root": "/Nope", "validate_unknown_rule": "nope",
        "verify_frames_huge": "--frames", "run_name_dotdot": "--name", "run_name_newline": "--name",
        "run_name_empty": "--name", "run_name_hidden": "--name", "run_name_slash": "--name",
        "run_max_memory_word": "--max-memory", "run_max_memory_negative": "--max-memory",
        "run_range_word": "--range", "run_range_empty": "--range", "run_range_equal": "--range",
        "animate_range_word": "--range", "run_verify_word": "--frames", "run_verify_huge": "--frames",
        "run_verify_zero": "--frames",
    }  # fmt: skip
    default = {"fps": "--fps", "resolution": "--resolution"}
    cases = []
    for name, argv in argvs.items():
        want = names.get(name) or next(v for k, v in default.items() if k in name)
        cases.append(Case(f"cli-{name}", argv, want))
    return cases


def _output_cases(w: Path) -> list:
    i = w / "in"
    t, tc = str(i / "template_humanoid.usda"), str(i / "template_humanoid.usdc")
    img, bvh = str(i / "character.png"), str(i / "walk.bvh")
    fitted, textured = str(i / "fit.usda"), str(i / "textured.usda")
    texture_png = str(i / "textured_texture.png")
    links = w / "links"
    argvs = {
        "fit_o_template": (("fit", t, img, "-o", t), "template_humanoid.usda"),
        "fit_o_composed_layer": (("fit", t, img, "-o", tc), "template_humanoid.usdc"),
        "fit_report_image": (
            ("fit", t, img, "-o", str(w / "out" / "f.usda"), "--report", img),
            "character.png",
        ),
        "fit_report_template": (
            ("fit", t, img, "-o", str(w / "out" / "f.usda"), "--report", tc),
            "template_humanoid.usdc",
        ),
        "fit_report_is_o": (
            ("fit", t, img, "-o", str(w / "out" / "f.usda"), "--report", str(w / "out" / "f.usda")),
            "f.usda",
        ),
        "fit_o_hardlink": (("fit", t, img, "-o", str(links / "hard.usdc")), "hard.usdc"),
        "fit_o_symlink": (("fit", t, img, "-o", str(links / "soft.usda")), "soft.usda"),
        "fit_from_stage_o": (("fit", t, img, "--from-stage", fitted, "-o", fitted), "fit.usda"),
        "texture_o_input": (("texture", fitted, "-o", fitted), "fit.usda"),
        "texture_o_template": (("texture", fitted, "-o", tc), "template_humanoid.usdc"),
        "texture_report_image": (
            ("texture", fitted, "-o", str(w / "out" / "t.usda"), "--report", img),
            "character.png",
        ),
        "animate_o_input": (("animate", textured, bvh, "-o", textured), "textured.usda"),
        "animate_o_sublayer": (("animate", textured, bvh, "-o", fitted), "fit.usda"),
        "animate_o_template_crate": (("animate", textured, bvh, "-o", tc), "template_humanoid.usdc"),
        "animate_o_bvh": (("animate", textured, bvh, "-o", bvh), "walk.bvh"),
        "preview_o_texture": (("preview", textured, "-o", texture_png), "textured_texture.png"),
        "preview_gif_drawing": (
            ("preview", textured, "-o", str(w / "out" / "p.png"), "--gif", img),
            "character.png",
        ),
        "preview_o_is_gif": (
            ("preview", textured, "-o", str(w / "out" / "p.png"), "--gif", str(w / "out" / "p.png")),
            "p.png",
        ),
        "validate_junit_stage": (("validate", textured, "--junit", textured), "textured.usda"),
        "validate_junit_layer": (("validate", textured, "--junit", tc), "template_humanoid.usdc"),
        "validate_junit_bvh": (("validate", bvh, "--junit", bvh), "walk.bvh"),
        "bvh2usd_o_bvh": (("bvh2usd", bvh, "-o", bvh), "walk.bvh"),
        "run_o_inputs_folder": (("run", t, img, bvh, "-o", str(i)), "in"),
        "run_o_ancestor": (("run", t, img, bvh, "-o", str(w)), "template_humanoid"),
        "run_o_file": (("run", t, img, bvh, "-o", img), "character.png"),
        "run_name_template": (
            ("run", t, img, bvh, "-o", str(w / "out" / "run"), "--name", "../in/template_humanoid"),
            "--name",
        ),
    }
    summary = w / "osum" / "batch-summary.json"  # the manifest where the batch writes its summary
    summary.parent.mkdir(exist_ok=True)
    summary.write_text(json.dumps(_manifest()))
    argvs["batch_summary_is_manifest"] = (
        ("batch", str(summary), "-o", str(summary.parent)),
        "batch-summary.json",
    )
    cases = []
    for name, (argv, want) in argvs.items():
        if want is not None:
            cases.append(Case(f"output-{name}", argv, want))
    return cases


def build(w: Path) -> list:
    """Write the corpus into ``w`` (inputs in ``w/in``, bad files in ``w/bad``, outputs aimed at
    ``w/out``) and return its cases. Needs ``w/in/fit.usda`` and ``w/in/textured.usda`` made by the caller."""
    (w / "bad").mkdir(exist_ok=True)
    (w / "out").mkdir(exist_ok=True)
    links = w / "links"
    links.mkdir(exist_ok=True)
    os.link(w / "in" / "template_humanoid.usdc", links / "hard.usdc")
    os.symlink(w / "in" / "template_humanoid.usda", links / "soft.usda")
    from bad_corpus_mutated import mutated_cases

    walk = (w / "in" / "walk.bvh").read_text()
    cases = _bvh_cases(w, walk) + _image_cases(w)
    cases += _usd_cases(w) + _manifest_cases(w) + _cli_cases(w) + _output_cases(w) + mutated_cases(w)
    return cases


def copy_inputs(w: Path) -> None:
    """The bundled sample stages into ``w/in``."""
    (w / "in").mkdir(parents=True, exist_ok=True)
    for name in ("template_humanoid.usda", "template_humanoid.usdc", "character.png", "walk.bvh"):
        shutil.copy(SAMPLES / name, w / "in" / name)
