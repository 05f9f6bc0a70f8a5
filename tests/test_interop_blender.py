"""Blender as a client of charanim's outputs: the demo, a run with two motions (each per-motion stage)
and the usdz, moved away from where they were written, imported into Blender headless (``bpy``, the
``interop`` extra) and compared with what pxr and UsdSkel make of the same files.

Blender runs in its own process (``tests/blender_probe.py``): ``bpy`` carries its own USD libraries,
which are kept out of the process that uses pxr, and its own environment (``.venv-blender``, which
``.ci/run`` makes; ``bpy`` pins numpy 1.26). The tests skip, saying why, where no Python with ``bpy`` is
found (``bpy`` is published for one CPython minor version at a time: 3.11 for 4.5 LTS).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import charanim_usd  # noqa: F401  (registers the schemas before pxr's registry is built)

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).with_name("blender_probe.py")
FRAMES = (0, 19, 45)
TOLERANCE = 1e-5  # of the character's height, the tolerance of charanim verify


def _blender_python() -> str | None:
    """A Python that can import bpy: ``$CHARANIM_BLENDER_PYTHON``, else the repository's
    ``.venv-blender`` (``.ci/run`` makes it), else this one when bpy is installed here."""
    given = os.environ.get("CHARANIM_BLENDER_PYTHON")
    if given:
        return given
    own = ROOT / ".venv-blender" / "bin" / "python"
    if own.is_file():
        return str(own)
    return sys.executable if importlib.util.find_spec("bpy") is not None else None


def _imports_bpy(python: str) -> bool:
    try:
        proc = subprocess.run([python, "-c", "import bpy"], capture_output=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return proc.returncode == 0


@pytest.fixture(scope="module")
def blender():
    python = _blender_python()
    if python is not None and not _imports_bpy(python):
        pytest.skip(f"{python} cannot import bpy (a half-made .venv-blender, or another Python)")
    if python is None:
        pytest.skip(
            "no Python with bpy: make .venv-blender (python3 -m venv .venv-blender && "
            ".venv-blender/bin/pip install '.[interop]'; bpy 4.5 is published for CPython 3.11 only) "
            "or set CHARANIM_BLENDER_PYTHON"
        )
    return python


def _probe(blender: str, stage: Path, tmp: Path, frames=FRAMES) -> tuple:
    """Import ``stage`` into Blender in a subprocess: (report dict, {(mesh, frame): points})."""
    out = tmp / f"{stage.name}.probe.npz"
    proc = subprocess.run(
        [blender, str(PROBE), str(stage), str(out), *map(str, frames)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = np.load(out)
    points = {}
    for key in data.files:
        if key.startswith("points_"):
            _, i, f = key.split("_")
            points[(int(i), int(f))] = data[key]
    return json.loads(str(data["report"])), points


def _run(tmp: Path, motions, fmt="usda") -> Path:
    from charanim_usd.cli import main

    out = tmp / "written"
    args = ["run", str(SAMPLES / "template_humanoid.usda"), str(SAMPLES / "character.png")]
    args += [str(m) for m in motions]
    args += ["-o", str(out), "-q", "--resolution", "256", "--no-preview", "--format", fmt]
    assert main(args) == 0
    return out


def _moved(folder: Path, to: Path) -> Path:
    """``folder`` moved to ``to`` (a different parent, another depth): nothing is left where it was."""
    to.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(folder), str(to))
    assert not folder.exists()
    return to


SAMPLES = ROOT / "sample_stages"


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    """``charanim demo`` (texture 256, no preview), then its folder moved two levels deeper elsewhere."""
    from charanim_usd.cli import main

    tmp = tmp_path_factory.mktemp("blender_demo")
    out = tmp / "charanim-demo"
    assert main(["demo", "-o", str(out), "-q", "--resolution", "256", "--no-preview"]) == 0
    return _moved(out, tmp / "elsewhere" / "deeper" / "demo")


@pytest.fixture(scope="module")
def two_motions(tmp_path_factory) -> Path:
    """A run with the bundled walk and its first 20 frames, moved."""
    tmp = tmp_path_factory.mktemp("blender_two")
    header, motion = (SAMPLES / "walk.bvh").read_text().split("MOTION\n")
    lines = motion.splitlines()
    short = tmp / "short.bvh"
    short.write_text(header + "MOTION\nFrames: 20\n" + lines[1] + "\n" + "\n".join(lines[2:22]) + "\n")
    out = _run(tmp, [SAMPLES / "walk.bvh", short])
    return _moved(out, tmp / "moved" / "two")


def _expected(stage_path: Path, frames) -> dict:
    """What pxr says: joints, weighted joints, time range, images, UsdSkel's skinned points."""
    from pxr import Usd, UsdShade

    from charanim_usd.usd.skinning import UsdSkelEvaluator, read_skinning

    stage = Usd.Stage.Open(str(stage_path))
    skinning = read_skinning(stage)
    (character,) = skinning.characters
    (skel,) = character.skeletons
    (mesh,) = skel.meshes
    evaluator = UsdSkelEvaluator(stage, character.path)
    transforms = evaluator.skinning_transforms(skel.path, frames)
    world = skel.skel_to_world
    points = {
        f: evaluator.skinned_points(mesh.path, mesh.points, xf, f) @ world[:3, :3] + world[3, :3]
        for f, xf in zip(frames, transforms)
    }
    weighted = sorted({skel.joints[j] for j in np.unique(mesh.joint_indices[mesh.joint_weights > 0])})
    images = sorted(
        p.GetAttribute("inputs:file").Get().resolvedPath
        for p in stage.Traverse()
        if p.IsA(UsdShade.Shader) and p.GetAttribute("inputs:file").Get() is not None
    )
    rest = mesh.points @ world[:3, :3] + world[3, :3]
    return {
        "joints": skel.joints,
        "parents": skel.parents,
        "weighted": [j.split("/")[-1] for j in weighted],
        "range": (stage.GetStartTimeCode(), stage.GetEndTimeCode()),
        "fps": stage.GetFramesPerSecond(),
        "images": images,
        "points": points,
        "height": float(np.ptp(rest[:, 1])),
    }


def _check_import(report: dict, points: dict, expected: dict, folder: Path) -> None:
    """Every joint a bone, every weighted joint a vertex group, the action over the stage's range,
    the texture loaded from inside ``folder``, Blender's skinning equal to UsdSkel's."""
    assert report["result"] == ["FINISHED"]
    (arm,) = report["armatures"]
    assert [b["name"] for b in arm["bones"]] == [j.split("/")[-1] for j in expected["joints"]]
    (mesh,) = report["meshes"]
    assert mesh["modifiers"] == ["ARMATURE"]
    assert set(expected["weighted"]) <= set(mesh["vertex_groups"])
    assert tuple(arm["action_range"]) == expected["range"]
    assert (report["frame_start"], report["frame_end"]) == expected["range"]
    assert mesh["images"], "no image texture in the imported material"
    for image in mesh["images"]:
        assert image["has_data"] and image["size"][0] > 0, image
        assert image["packed"] or Path(image["file"]).resolve().is_relative_to(folder.resolve()), image
    assert all(Path(p.split("[")[0]).resolve().is_relative_to(folder.resolve()) for p in expected["images"])
    for f, ours in expected["points"].items():
        err = np.abs(points[(0, f)] - ours).max() / expected["height"]
        assert err < TOLERANCE, f"frame {f}: Blender's skinning is {err:.2e} of the height off UsdSkel's"


def _bone_angles(report: dict, parents) -> list:
    """Degrees between each single-child joint's bone (head to tail) and the way to its child."""
    bones = report["armatures"][0]["bones"]
    children = {i: [c for c, p in enumerate(parents) if p == i] for i in range(len(bones))}
    angles = []
    for i, kids in children.items():
        if len(kids) != 1:
            continue
        head, tail = np.array(bones[i]["head"]), np.array(bones[i]["tail"])
        to_child = np.array(bones[kids[0]]["head"]) - head
        if np.linalg.norm(to_child) < 1e-9:
            continue
        bone = tail - head
        cos = bone @ to_child / (np.linalg.norm(bone) * np.linalg.norm(to_child))
        angles.append(float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return angles


def test_moved_demo_imports_whole(blender, demo, tmp_path):
    from charanim_usd.usd.localize import dependencies_outside

    assert dependencies_outside(demo / "character.usda", demo) == []
    report, points = _probe(blender, demo / "character.usda", tmp_path)
    expected = _expected(demo / "character.usda", FRAMES)
    _check_import(report, points, expected, demo)
    assert len(report["armatures"][0]["bones"]) == 25


def test_bones_point_at_their_child(blender, demo, tmp_path):
    """Blender aims each bone along its joint's local +Y. The bundled template: every one of its 18
    single-child bones points at its child (0.1 degrees); the demo's fitted rig (the template's
    orientations, aimed bones turned with their moved child): at least 16 of 18 within 10 degrees."""
    template = SAMPLES / "template_humanoid.usda"
    report, _ = _probe(blender, template, tmp_path, frames=())
    angles = _bone_angles(report, _expected(template, ())["parents"])
    assert len(angles) == 18 and max(angles) < 0.1, sorted(round(a, 2) for a in angles)
    report, _ = _probe(blender, demo / "character.usda", tmp_path, frames=())
    angles = _bone_angles(report, _expected(demo / "character.usda", ())["parents"])
    assert len(angles) == 18
    assert sum(a <= 10.0 for a in angles) >= 16, sorted(round(a, 1) for a in angles)


def test_frame_rate_metadata_and_what_blender_does(blender, demo, tmp_path):
    """The stage says 30 frames per second (timeCodesPerSecond and framesPerSecond); Blender's
    importer (4.5, 5.0) takes the stage's frame range but not its rate: the scene stays at Blender's
    24 fps, which the README documents (set the scene's frame rate to the stage's)."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(demo / "character.usda"))
    layer = stage.GetRootLayer()
    assert layer.HasTimeCodesPerSecond() and layer.HasFramesPerSecond()
    assert stage.GetTimeCodesPerSecond() == stage.GetFramesPerSecond() == 30.0
    report, _ = _probe(blender, demo / "character.usda", tmp_path, frames=())
    assert (report["frame_start"], report["frame_end"]) == (0, 71)
    assert report["fps"] in (24.0, 30.0)  # 24 in Blender 4.5 and 5.0: a Blender that reads the rate passes


def test_every_motion_imports_through_its_own_stage(blender, two_motions, tmp_path):
    """character.walk.usda and character.short.usda: each motion's action and range in Blender."""
    from charanim_usd.usd.localize import dependencies_outside

    ranges = {}
    for name in ("walk", "short"):
        stage = two_motions / f"character.{name}.usda"
        assert dependencies_outside(stage, two_motions) == []
        frames = (0, 10, 19)
        report, points = _probe(blender, stage, tmp_path, frames)
        expected = _expected(stage, frames)
        _check_import(report, points, expected, two_motions)
        ranges[name] = expected["range"]
    assert ranges == {"walk": (0.0, 71.0), "short": (0.0, 19.0)}


def test_moved_usdz_imports_whole(blender, tmp_path):
    out = _run(tmp_path, [SAMPLES / "walk.bvh"], fmt="usdz")
    package = tmp_path / "alone" / "character.usdz"
    package.parent.mkdir()
    shutil.move(str(out / "character.usdz"), str(package))
    shutil.rmtree(out)
    report, points = _probe(blender, package, tmp_path)
    expected = _expected(package, FRAMES)
    (mesh,) = report["meshes"]
    # Blender unpacks a usdz's textures beside it (its default textures mode)
    _check_import(report, points, expected, package.parent)
    assert len(report["armatures"][0]["bones"]) == 25


def test_photographed_drawings_backdrop_is_emissive_in_blender(blender, realdata, tmp_path):
    """A photographed drawing's backdrop card (char1: a mask, the paper around the figure) imports
    into Blender as an emissive card: the plate image feeds the Principled BSDF's Emission Color at
    strength 1 over a black base, as ``charanim preview`` draws it (unlit, not black); the character
    takes its texture as Base Color."""
    from charanim_usd.layers.fit import fit_character
    from charanim_usd.layers.material import texture_character

    drawing = realdata / "images" / "char1"
    fit = tmp_path / "fit.usdc"
    fit_character(SAMPLES / "template_humanoid.usda", drawing / "texture.png", fit, mask=drawing / "mask.png")
    result = texture_character(fit, tmp_path / "m.usda", resolution=128)
    assert result.backdrop_prim is not None
    report, _ = _probe(blender, tmp_path / "m.usda", tmp_path, frames=(0,))
    meshes = {m["name"]: m for m in report["meshes"]}
    card = meshes[result.backdrop_prim.rsplit("/", 1)[-1]]
    (image,) = card["images"]
    assert Path(image["file"]).name == result.backdrop_path.name and image["has_data"]
    assert image["feeds"] == ["Emission Color"], image
    (bsdf,) = card["base_colours"]
    assert bsdf["emission_strength"] == 1.0 and bsdf["base"] == [0.0, 0.0, 0.0], bsdf
    body = next(m for m in report["meshes"] if m is not card and m["images"])
    assert [i["feeds"] for i in body["images"]] == [["Base Color"]]
