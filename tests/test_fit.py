"""The whole fit: quality figures on real drawings, the written stage, the edit loop, refusals."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from charanim_usd.cli import main
from charanim_usd.errors import CharanimError, ContourError, CorrespondenceError, ImageError
from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.fit.annotations import annotation_roles
from charanim_usd.io.annotations import read_annotations
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.layers.fit import fit_character
from charanim_usd.usd.template import read_template

ROLES = [
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_hand",
    "right_hand",
    "left_upleg",
    "right_upleg",
    "left_knee",
    "right_knee",
    "left_foot",
    "right_foot",
    "neck",
]


@pytest.fixture(scope="module")
def cesium(realdata):
    return read_template(realdata / "rigs" / "CesiumMan.usdz")


@pytest.fixture(scope="module")
def fitted_char1(realdata, cesium, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "char1.usda"
    d = realdata / "images" / "char1"
    result = fit_character(
        cesium, d / "texture.png", out, mask=d / "mask.png", report=out.with_suffix(".json")
    )
    return result, out


def independent_iou(front_xy, faces, contour) -> float:
    """IoU by sampling every pixel centre against every triangle with skimage's polygon test."""
    from skimage.draw import polygon

    width, height = contour.resolution
    px = transform_points_2d(front_xy, np.linalg.inv(contour.pixel_to_stage))
    covered = np.zeros((height, width), dtype=bool)
    for tri in px[faces]:
        # skimage samples integer coordinates; pixel (c, r) has its centre at (c + 0.5, r + 0.5)
        rr, cc = polygon(tri[:, 1] - 0.5, tri[:, 0] - 0.5, shape=covered.shape)
        covered[rr, cc] = True
    mask = contour.mask
    return np.count_nonzero(covered & mask) / np.count_nonzero(covered | mask)


@pytest.mark.parametrize("char", ["char1", "char2"])
def test_iou_and_skeleton_on_real_drawings(realdata, cesium, char):
    d = realdata / "images" / char
    result = fit_character(cesium, d / "texture.png", mask=d / "mask.png")
    _, faces, *_ = template_arrays(cesium)
    assert np.all(np.isfinite(result.front_points))
    iou = independent_iou(result.front_points[:, :2], faces, result.contour)
    assert iou == pytest.approx(result.iou, abs=0.01)
    assert iou >= 0.93, f"{char}: silhouette IoU {iou:.4f}"
    # skeleton placement against the drawing's own joint annotations
    ann = annotation_roles(
        read_annotations(d / "char_cfg.yaml"),
        lambda px: transform_points_2d(px, result.contour.pixel_to_stage),
    )
    roles = joint_roles(cesium.joint_names, cesium.parents)
    height = np.ptp(result.contour.points[:, 1])
    errors = [
        np.linalg.norm(result.joints_front[roles[r], :2] - ann[r]) / height
        for r in ROLES
        if r in roles and r in ann
    ]
    assert len(errors) >= 10
    assert np.median(errors) <= 0.06, f"{char}: median joint error {np.median(errors):.3f} of the height"


def test_silhouette_lands_on_contour(fitted_char1):
    result, _ = fitted_char1
    sil_xy = result.front_points[result.silhouette, :2]
    height = np.ptp(result.contour.points[:, 1])
    if result.parameters.get("poseAngles"):
        # a posed fit's points are those its stage gives back: float32 rest points skinned into the
        # pose, the soles lifted onto the ground at rest (a leg turned back can take them below)
        off = np.linalg.norm(sil_xy - result.targets, axis=1)
        assert np.median(off) < 1e-4 * height and off.max() < 0.02 * height
        return
    np.testing.assert_allclose(sil_xy, result.targets, atol=1e-6 * height)
    # the correspondences are exactly where they were asked to be
    from charanim_usd.fit.arclength import point_at

    corr = result.correspondences
    np.testing.assert_allclose(
        sil_xy[corr.sil_pos], point_at(result.contour.points, corr.contour_u), atol=1e-6
    )


def stage_front_triangles(path, template, pose_angles=None):
    """Every skinned mesh's triangles in front view, read from a stage with pxr: (t, 3, 2); with
    ``pose_angles`` (a posed fit's), skinned into that pose about the stage's own joints."""
    from pxr import Usd, UsdGeom

    from charanim_usd.fit.posing import pose_front

    stage = Usd.Stage.Open(str(path))
    own = read_template(path) if pose_angles else None
    tris = []
    for mesh in template.meshes:
        prim = stage.GetPrimAtPath(mesh.path)
        points = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float64)
        world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
        front = (np.c_[points, np.ones(len(points))] @ world @ template.world_to_front)[:, :3]
        if pose_angles:
            front = pose_front(own, front, mesh.joint_indices, mesh.joint_weights, pose_angles)
        tris.append(front[:, :2][mesh.faces])
    return np.concatenate(tris)


def tri_areas(t):
    return 0.5 * (
        (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
        - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1])
    )


@pytest.mark.parametrize(
    "rig, char",
    [
        ("bundled", "character"),
        ("bundled", "char1"),
        ("bundled", "char2"),
        ("cesium", "char1"),
        ("cesium", "char2"),
    ],
)
def test_no_front_facing_triangle_is_turned_over(realdata, samples, tmp_path, rig, char):
    """Counted from the written stage against the template's own stage, both read with pxr, in the
    pose the fit was made in (a posed fit's ``poseAngles``: on the drawing; the template in the pose
    it started from, ``poseStartAngles``); carried back to the
    rest pose, a posed fit turns over at most a few triangles where the blend of two joints' turns
    squeezes the mesh (the inverse of each vertex's blended transform)."""
    template_path = (
        samples / "template_humanoid.usda" if rig == "bundled" else realdata / "rigs" / "CesiumMan.usdz"
    )
    template = read_template(template_path)
    if char == "character":
        image, mask = samples / "character.png", None
    else:
        image, mask = realdata / "images" / char / "texture.png", realdata / "images" / char / "mask.png"
    out = tmp_path / "fit.usdc"
    result = fit_character(template, image, out, mask=mask)
    angles = result.parameters.get("poseAngles")
    # the template in the pose the fit started from (``poseStartAngles``, as the quality rule takes
    # it); the fitted rest skinned into the stored ``poseAngles``, re-solved on the fitted joints
    # (char1's legs: 37 and 25 degrees to start, 52 and 41 stored), lies on the drawing
    start = result.parameters.get("poseStartAngles", angles)
    rest = tri_areas(stage_front_triangles(template_path, template, start))
    fitted = tri_areas(stage_front_triangles(out, template, angles))
    assert np.all(np.isfinite(fitted))
    front_facing = rest > 1e-6 * np.abs(rest).max()
    turned = np.count_nonzero(front_facing & (fitted < 0))
    assert turned == 0 == result.flipped, f"{rig} + {char}: {turned} front-facing triangles turned over"
    rest = tri_areas(stage_front_triangles(template_path, template))
    fitted = tri_areas(stage_front_triangles(out, template))
    front_facing = rest > 1e-6 * np.abs(rest).max()
    assert np.count_nonzero(front_facing & (fitted < 0)) <= 0.001 * np.count_nonzero(front_facing)
    assert result.iou >= (0.97 if char == "character" else 0.93)


def test_written_stage_skins_back_to_the_fitted_points(fitted_char1):
    """UsdSkel, skinning the written stage at its rest pose, gives the fitted points back."""
    from pxr import Usd, UsdSkel, Vt

    result, out = fitted_char1
    stage = Usd.Stage.Open(str(out))
    t = result.template
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(t.skel_root_path))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(t.skeleton_path))
    query = cache.GetSkelQuery(skel)
    rest_skel = np.array(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))
    bind = np.array(skel.GetBindTransformsAttr().Get())
    np.testing.assert_allclose(rest_skel, bind, atol=1e-9)  # rest pose == bind pose
    xforms = Vt.Matrix4dArray.FromNumpy(np.linalg.inv(bind) @ rest_skel)
    height = t.height()
    for mesh, expected in zip(t.meshes, result.points_bind):
        sq = cache.GetSkinningQuery(stage.GetPrimAtPath(mesh.path))
        pts = stage.GetPrimAtPath(mesh.path).GetAttribute("points").Get()
        assert sq.ComputeSkinnedPoints(xforms, pts, Usd.TimeCode.Default())
        assert np.abs(np.array(pts) - expected).max() <= 1e-5 * height


def test_written_stage_holds_the_fit_data(fitted_char1, realdata):
    from pxr import Usd, UsdGeom

    result, out = fitted_char1
    stage = Usd.Stage.Open(str(out))
    root = stage.GetPrimAtPath(result.template.skel_root_path)
    assert root.HasAPI("CharanimFitAPI")
    assert root.GetAttribute("charanim:fit:silhouetteIoU").Get() == pytest.approx(result.iou, abs=1e-6)
    ratios = np.array(root.GetAttribute("charanim:fit:thicknessRatios").Get())
    assert ratios.shape == (19,) and np.all(np.isfinite(ratios)) and np.all(ratios > 0)
    contour = stage.GetPrimAtPath(root.GetPath().AppendPath("CharanimFit/Contour"))
    assert contour.GetTypeName() == "CharanimContour"
    assert UsdGeom.BasisCurves(contour).GetWrapAttr().Get() == "periodic"
    px = np.array(contour.GetAttribute("charanim:pointsPx").Get())
    np.testing.assert_allclose(px, result.contour.points_px, atol=1e-3)
    assert contour.GetAttribute("charanim:maskSource").Get() == "mask"
    # relative asset paths that resolve from where the output is
    image = contour.GetAttribute("charanim:image").Get()
    assert not image.path.startswith("/") and image.resolvedPath.endswith("char1/texture.png")
    sub = stage.GetRootLayer().subLayerPaths[0]
    assert not sub.startswith("/") and sub.endswith("CesiumMan.usdz")
    # the template itself is untouched: it is only sublayered
    assert stage.GetRootLayer().identifier == str(out)
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["silhouetteIoU"] == pytest.approx(result.iou, abs=1e-5)
    assert len(report["correspondences"]) == len(result.correspondences.sil_pos)


def test_from_stage_round_trip_and_edit(fitted_char1, realdata, tmp_path):
    """Fitting again from the written stage reproduces the fit; moving a correspondence moves its vertex."""
    from pxr import Sdf, Usd, Vt

    result, out = fitted_char1
    d = realdata / "images" / "char1"
    again = fit_character(result.template, d / "texture.png", mask=d / "mask.png", from_stage=out)
    # a posed fit's points are its stored float32 rest points skinned into the pose: one float32
    # rounding step (1.2e-7 at CesiumMan's height) apart at most
    tol = 1e-6 if result.parameters.get("poseAngles") else 1e-9
    np.testing.assert_allclose(again.front_points, result.front_points, atol=tol)
    assert set(again.correspondences.source) == set(result.correspondences.source)
    # the artist's edit, done through the stage: shift pair 3 along the contour
    edited = tmp_path / "edited.usda"
    shutil.copy(out, edited)
    stage = Usd.Stage.Open(str(edited))
    kprim = next(p for p in stage.Traverse() if p.GetTypeName() == "CharanimCorrespondences")
    u = np.array(kprim.GetAttribute("charanim:contourParameters").Get(), dtype=float)
    u[3] = (u[3] + 0.4 * ((u[4] - u[3]) % 1.0)) % 1.0
    kprim.GetAttribute("charanim:contourParameters").Set(Vt.FloatArray(list(u)))
    src = list(kprim.GetAttribute("charanim:sources").Get())
    src[3] = "user"
    kprim.GetAttribute("charanim:sources").Set(src)
    stage.GetRootLayer().Save()
    refit = fit_character(result.template, d / "texture.png", mask=d / "mask.png", from_stage=edited)
    from charanim_usd.fit.arclength import point_at

    k = int(refit.correspondences.sil_pos[3])
    np.testing.assert_allclose(
        refit.front_points[refit.silhouette[k], :2], point_at(result.contour.points, [u[3]])[0], atol=1e-4
    )
    assert list(refit.correspondences.source)[3] == "user"
    del Sdf


def test_correspondence_json_file(fitted_char1, realdata, tmp_path):
    result, _ = fitted_char1
    d = realdata / "images" / "char1"
    pairs = [
        {"silhouette": int(s), "contour": float(u), "name": str(n)}
        for s, u, n in zip(
            result.correspondences.sil_pos, result.correspondences.contour_u, result.correspondences.names
        )
    ]
    path = tmp_path / "pairs.json"
    path.write_text(json.dumps({"version": 1, "pairs": pairs}))
    again = fit_character(result.template, d / "texture.png", mask=d / "mask.png", correspondences=path)
    np.testing.assert_allclose(again.front_points, result.front_points, atol=1e-5)
    assert set(again.correspondences.source) == {"user"}
    # not cyclically increasing: two pairs swapped on the contour
    bad = [dict(p) for p in pairs]
    bad[2]["contour"], bad[3]["contour"] = bad[3]["contour"], bad[2]["contour"]
    path.write_text(json.dumps({"version": 1, "pairs": bad}))
    with pytest.raises(CorrespondenceError, match="pairs.json"):
        fit_character(result.template, d / "texture.png", mask=d / "mask.png", correspondences=path)
    # an index past the loop
    bad = [dict(p) for p in pairs]
    bad[-1]["silhouette"] = 10_000
    path.write_text(json.dumps({"version": 1, "pairs": bad}))
    with pytest.raises(CorrespondenceError, match="pairs.json"):
        fit_character(result.template, d / "texture.png", mask=d / "mask.png", correspondences=path)


def test_annotations_drive_the_correspondences(realdata, cesium):
    d = realdata / "images" / "char1"
    result = fit_character(cesium, d / "texture.png", mask=d / "mask.png", annotations=d / "char_cfg.yaml")
    assert "annotation" in set(result.correspondences.source)
    assert result.iou >= 0.93


def _write_png(path, array):
    from charanim_usd.io.image import write_image

    write_image(path, array)
    return path


@pytest.mark.parametrize("case", ["empty_mask", "full_mask", "zero_bytes", "not_an_image"])
def test_bad_images_are_refused_with_no_output(realdata, tmp_path, case, capsys):
    template = realdata / "rigs" / "CesiumMan.usdz"
    image = realdata / "images" / "char1" / "texture.png"
    args = ["fit", str(template), str(image), "-o", str(tmp_path / "out.usda")]
    if case == "empty_mask":
        args += ["--mask", str(_write_png(tmp_path / "m.png", np.zeros((602, 508))))]
        expected = ContourError
    elif case == "full_mask":
        args += ["--mask", str(_write_png(tmp_path / "m.png", np.ones((602, 508))))]
        expected = ContourError
    elif case == "zero_bytes":
        (tmp_path / "z.png").write_bytes(b"")
        args[2] = str(tmp_path / "z.png")
        expected = ImageError
    else:
        (tmp_path / "t.png").write_text("hello, not a picture\n")
        args[2] = str(tmp_path / "t.png")
        expected = ImageError
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("charanim: error: ")
    assert not (tmp_path / "out.usda").exists()
    assert issubclass(expected, CharanimError)


@pytest.mark.parametrize(
    "rig, needle",
    [
        ("edge_cases/usdskel-001.usda", "SkelBindingAPI"),
        ("edge_cases/fail-case_usdskel-002.usda", "no joints"),
    ],
)
def test_bad_templates_are_refused(realdata, tmp_path, rig, needle, capsys):
    out = tmp_path / "out.usda"
    code = main(
        [
            "fit",
            str(realdata / "rigs" / rig),
            str(realdata / "images" / "char1" / "texture.png"),
            "--mask",
            str(realdata / "images" / "char1" / "mask.png"),
            "-o",
            str(out),
        ]
    )
    assert code == 1 and not out.exists()
    assert needle in capsys.readouterr().err


def test_refuses_to_overwrite_an_input(realdata, tmp_path):
    image = tmp_path / "c.png"
    shutil.copy(realdata / "images" / "char1" / "texture.png", image)
    before = image.read_bytes()
    with pytest.raises(CharanimError, match="refusing to overwrite"):
        fit_character(realdata / "rigs" / "CesiumMan.usdz", image, image.with_suffix(".png"))
    assert image.read_bytes() == before


def test_default_contour_spacing_follows_the_image_size(realdata, tmp_path):
    from charanim_usd.layers.fit import default_contour_spacing

    assert default_contour_spacing(realdata / "images" / "char1" / "texture.png") == 1.0  # 508 x 602
    assert default_contour_spacing(realdata / "images" / "garlic_nomask.png") == pytest.approx(4032 / 1024)
    big = _write_png(tmp_path / "big.png", np.zeros((3000, 10)))
    assert default_contour_spacing(big) == pytest.approx(3000 / 1024)
    (tmp_path / "d").mkdir()
    with pytest.raises(ImageError, match="is a folder"):
        default_contour_spacing(tmp_path / "d")
