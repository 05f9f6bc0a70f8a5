"""Posing the template like the drawing (fit/posing.py) and the drawing's 2D pose (fit/pose.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.fit.pose import PoseEstimator
from charanim_usd.fit.posing import FrontPose, solve_front_pose
from charanim_usd.tools.pose_set import FIGURE_PX, PoseCase, draw_pose_case
from charanim_usd.usd.template import read_template

ROOT = Path(__file__).resolve().parents[1]
INK_PX = 3  # the outline drawn round a posed drawing
TEMPLATE = ROOT / "sample_stages" / "template_humanoid.usda"


@pytest.fixture(scope="module")
def tpl():
    t = read_template(TEMPLATE).normalized()
    front, faces, _, ji, jw = template_arrays(t)
    joints = t.to_front(t.joint_positions())
    return t, front, faces, ji, jw, joints, joint_roles(t.joint_names, t.parents)


def test_chain_of_three_by_hand():
    """Two bones along x; 90 degrees at the root puts the tip on +y; a point bound half to each of two
    joints follows the blend of their transforms."""
    joints = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    parents = np.array([-1, 0, 1])
    pose = FrontPose(joints, parents, np.radians([90.0, 0.0, 0.0]))
    np.testing.assert_allclose(pose.joints[:, :2], [[0, 0], [0, 1], [0, 2]], atol=1e-12)
    pts = np.array([[1.5, 0.0, 0.3]])
    out = pose.pose(pts, np.array([[0, 1]]), np.array([[0.5, 0.5]]))
    np.testing.assert_allclose(out, [[0.0, 1.5, 0.3]], atol=1e-12)  # both joints turn the same way
    bent = FrontPose(joints, parents, np.radians([0.0, 90.0, 0.0]))
    out = bent.pose(pts, np.array([[0, 1]]), np.array([[0.5, 0.5]]))
    # joint 0 keeps (1.5, 0); joint 1 takes it to (1, 0.5): the blend is the midpoint
    np.testing.assert_allclose(out[0, :2], [1.25, 0.25], atol=1e-12)


def test_unpose_inverts_pose_on_the_template(tpl):
    t, front, faces, ji, jw, joints, roles = tpl
    angles = np.zeros(len(joints))
    for role, deg in (("left_shoulder", 70), ("left_elbow", -40), ("right_upleg", -25), ("right_knee", 30)):
        angles[roles[role]] = np.radians(deg)
    pose = FrontPose(joints, t.parents, angles)
    posed = pose.pose(front, ji, jw)
    assert np.ptp(posed[:, :2] - front[:, :2]) > 10  # it moved
    np.testing.assert_array_equal(posed[:, 2], front[:, 2])  # about the viewing axis: depth kept
    back, rest_joints = pose.unpose(posed, pose.joints, ji, jw)
    np.testing.assert_allclose(rest_joints, joints, atol=1e-9)
    np.testing.assert_allclose(back, front, atol=1e-6 * t.height())
    # a changed shape (scaled about the pelvis) goes back and comes again to the same points
    scaled = posed.copy()
    scaled[:, :2] *= 1.1
    sj = pose.joints.copy()
    sj[:, :2] *= 1.1
    back, rj = pose.unpose(scaled, sj, ji, jw)
    again = pose.reposed(rj)
    np.testing.assert_allclose(again.joints, sj, atol=1e-9)
    np.testing.assert_allclose(again.pose(back, ji, jw), scaled, atol=1e-6 * t.height())
    # bone lengths of the carried-back skeleton are the posed ones
    par = t.parents
    has = par >= 0
    np.testing.assert_allclose(
        np.linalg.norm(rj[has] - rj[par[has]], axis=1), np.linalg.norm(sj[has] - sj[par[has]], axis=1)
    )


def test_solve_front_pose_hits_directions_within_limits(tpl):
    t, front, faces, ji, jw, joints, roles = tpl
    sh, el, ha = (joints[roles[f"left_{r}"], :2] for r in ("shoulder", "elbow", "hand"))
    up = np.array([np.cos(np.radians(60)), np.sin(np.radians(60))])
    targets = {"left_shoulder": sh, "left_elbow": sh + 10 * up, "left_hand": sh + 10 * up + [0, 7]}
    pose, degrees = solve_front_pose(joints, t.parents, roles, targets)
    d1 = pose.joints[roles["left_elbow"], :2] - pose.joints[roles["left_shoulder"], :2]
    d2 = pose.joints[roles["left_hand"], :2] - pose.joints[roles["left_elbow"], :2]
    assert np.degrees(np.arccos(d1 @ up / np.linalg.norm(d1))) < 0.5
    assert np.degrees(np.arccos(d2[1] / np.linalg.norm(d2))) < 0.5
    assert abs(degrees["left_shoulder"] - 60) < 0.5
    # the elbow turned by the rest: 90 - 60 = 30 degrees
    assert abs(degrees["left_elbow"] - 30) < 0.5
    # beyond the limits: a thigh turned 170 degrees is held at 100
    foot = joints[roles["right_foot"], :2]
    knee = joints[roles["right_knee"], :2]
    hip = joints[roles["right_upleg"], :2]
    flipped = {"right_upleg": hip, "right_knee": 2 * hip - knee, "right_foot": 2 * hip - foot}
    _, deg = solve_front_pose(joints, t.parents, roles, flipped)
    assert abs(abs(deg["right_upleg"]) - 100.0) < 1e-9


@pytest.mark.parametrize(
    "case",
    [
        PoseCase("arms_up", arms=(70, 70), legs=(20, 20)),
        PoseCase("bent", arms=(-40, 30), elbows=(0, 60), legs=(30, 10)),
        PoseCase("stick", arms=(50, -50), legs=(20, 20), stroke=4),
    ],
    ids=lambda c: c.name,
)
def test_drawing_pose_finds_the_true_joints(tpl, case):
    """On drawings made by posing the template, the skeleton-traced joints are within 3 % (silhouettes)
    / 8 % (stick figures, whose hands end at the wrist) of the height of the truth."""
    t, front, faces, ji, jw, joints, roles = tpl
    rgba, truth = draw_pose_case(t, case)
    mask = rgba[..., 3] > 0.5
    est = PoseEstimator(front[:, :2], faces, joints[:, :2], roles)
    box = np.array([front[:, :2].min(axis=0), front[:, :2].max(axis=0)])
    from charanim_usd.fit.contour import similarity_to_bbox, trace_outer_boundary

    outline = trace_outer_boundary(mask.astype(np.float32), mask)
    pose = est.estimate(mask, outline, similarity_to_bbox(outline, box))
    errs = {
        r: np.linalg.norm(pose.joints[r] - truth[r]) / FIGURE_PX
        for r in ("left_elbow", "left_hand", "right_elbow", "right_hand", "left_knee", "right_foot")
    }
    assert max(errs.values()) < 0.03, errs
    assert set(pose.sources.values()) == {"skeleton"}
    # a stroke limb is told from a drawn one by its width: the stick figure's four, none of the others
    expected = {"left_hand", "right_hand", "left_foot", "right_foot"} if case.stroke else set()
    assert set(pose.strokes) == expected
    assert set(pose.stroke_joints()) == (
        {f"{s}_{j}" for s in ("left", "right") for j in ("elbow", "hand", "knee", "foot")}
        if case.stroke
        else set()
    )


def test_stick_figure_fit_puts_the_joints_on_the_strokes(tmp_path):
    """A stick figure fitted from the rest template: the fitted skeleton's elbows, hands, knees and
    feet within 3 % of the height of the true joints (the stroke is the bones: its tip is the hand),
    and every pinned joint's pairs are in the correspondences."""
    from charanim_usd.fit.pipeline import fit_template
    from charanim_usd.io.image import read_image, write_image

    t = read_template(TEMPLATE)
    rgba, truth = draw_pose_case(t, PoseCase("stick", arms=(40, -30), legs=(20, 20), stroke=5))
    write_image(tmp_path / "stick.png", rgba)
    result = fit_template(t, *read_image(tmp_path / "stick.png"))
    roles = joint_roles(t.joint_names, t.parents)
    from charanim_usd.core.raster import to_pixels

    fitted = to_pixels(result.joints_front[:, :2], result.contour.pixel_to_stage)
    errs = {
        r: float(np.linalg.norm(fitted[roles[r]] - truth[r]) / FIGURE_PX)
        for r in (
            "left_elbow",
            "left_hand",
            "right_elbow",
            "right_hand",
            "left_knee",
            "left_foot",
            "right_knee",
            "right_foot",
        )
    }
    assert np.median(list(errs.values())) < 0.03 and max(errs.values()) < 0.05, errs
    names = set(result.correspondences.names)
    assert {"screen_left_elbow_upper", "screen_right_knee_inner"} <= names, names


def test_annotations_outside_are_rejected(tpl):
    t, front, faces, ji, jw, joints, roles = tpl
    rgba, truth = draw_pose_case(t, PoseCase("p", arms=(40, 40)))
    mask = rgba[..., 3] > 0.5
    est = PoseEstimator(front[:, :2], faces, joints[:, :2], roles)
    box = np.array([front[:, :2].min(axis=0), front[:, :2].max(axis=0)])
    from charanim_usd.fit.contour import similarity_to_bbox, trace_outer_boundary

    outline = trace_outer_boundary(mask.astype(np.float32), mask)
    given = {"left_hand": np.array(truth["left_hand"]) + [1.0, 1.0], "right_hand": np.array([2.0, 500.0])}
    pose = est.estimate(mask, outline, similarity_to_bbox(outline, box), given)
    assert pose.sources["left_hand"] == "annotation"
    np.testing.assert_allclose(pose.joints["left_hand"], given["left_hand"])
    assert pose.sources["right_hand"] == "annotationRejected"
    assert "outside the silhouette" in pose.rejected["right_hand"]
    assert np.linalg.norm(pose.joints["right_hand"] - truth["right_hand"]) < 0.03 * FIGURE_PX


def test_posed_fit_round_trip_through_the_stage(tpl, tmp_path):
    """A drawing with the arms down is fitted from the template posed so (given angles: the estimate
    is tested above); the stage keeps the template's T-pose at rest (hands level with the
    shoulders), and its rest meshes skinned into the stored ``poseAngles`` lie on the drawing again."""
    from charanim_usd.fit.pipeline import fit_template, projection_coverage
    from charanim_usd.fit.posing import pose_front
    from charanim_usd.io.image import read_image, write_image
    from charanim_usd.usd.fit_prims import write_fit_stage

    t, front, faces, ji, jw, joints, roles = tpl
    rgba, truth = draw_pose_case(t, PoseCase("down", arms=(-70, -70), legs=(4, 4)))
    rgba[..., :3][ndimage.distance_transform_edt(rgba[..., 3] > 0.5) <= INK_PX] = 0.05  # an outline
    path = tmp_path / "down.png"
    write_image(path, rgba)
    pixels, info = read_image(path)
    result = fit_template(t, pixels, info, pose_angles={"LeftArm": -63.0, "RightArm": 63.0})
    angles = result.parameters["poseAngles"]  # re-solved on the fitted joints: near the given ones
    assert {"LeftArm", "RightArm"} <= set(angles) <= {"LeftArm", "RightArm", "LeftForeArm", "RightForeArm"}
    assert abs(angles["LeftArm"] + 63) < 8 and abs(angles["RightArm"] - 63) < 8, angles
    assert result.iou > 0.98
    out = write_fit_stage(result, tmp_path / "fit.usda")
    fitted = read_template(out).normalized()
    fj = fitted.to_front(fitted.joint_positions())
    fr = joint_roles(fitted.joint_names, fitted.parents)
    for side in ("left", "right"):  # the rest pose is the template's T-pose: arms level
        d = fj[fr[f"{side}_hand"], :2] - fj[fr[f"{side}_shoulder"], :2]
        assert abs(np.degrees(np.arctan2(d[1], abs(d[0])))) < 0.5
    ffront, ffaces, _, fji, fjw = template_arrays(fitted)
    posed = pose_front(fitted, ffront, fji, fjw, angles)
    iou, _ = projection_coverage(posed[:, :2], ffaces, result.contour.mask, result.contour.pixel_to_stage)
    assert iou > result.iou - 0.002
    np.testing.assert_allclose(posed, result.front_points, atol=1e-4 * t.height())
    # the silhouette guide lies where the loop was fitted: on the drawing, in its pose
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out))
    sil = next(p for p in stage.Traverse() if p.GetTypeName() == "CharanimSilhouette")
    xf = np.array(UsdGeom.Xformable(sil).ComputeLocalToWorldTransform(0), dtype=np.float64)
    curve = (
        np.array(UsdGeom.BasisCurves(sil).GetPointsAttr().Get(), dtype=np.float64) @ xf[:3, :3] + xf[3, :3]
    )
    drawn = fitted.to_front(curve)
    np.testing.assert_allclose(drawn, result.front_points[result.silhouette], atol=1e-4 * t.height())
    _the_outline_shell_is_made_at_rest(out, tmp_path, result.contour.pixel_to_stage)


def _the_outline_shell_is_made_at_rest(fit, tmp_path, pixel_to_stage):
    """The outline shell, skinned like its mesh, is inflated around the rest points the stage
    authors (half the drawn line out), not around the drawing's pose the bake projects."""
    from pxr import Usd, UsdGeom

    from charanim_usd.layers.material import texture_character

    result = texture_character(fit, tmp_path / "m.usda", resolution=512, backdrop=False)
    assert len(result.outline_shells) == 1
    stage = Usd.Stage.Open(str(tmp_path / "m.usda"))
    shell = stage.GetPrimAtPath(result.outline_shells[0])
    body = stage.GetPrimAtPath(str(shell.GetPath()).removesuffix("_Outline"))
    a = np.asarray(UsdGeom.Mesh(body).GetPointsAttr().Get(), float)
    b = np.asarray(UsdGeom.Mesh(shell).GetPointsAttr().Get(), float)
    offset = np.linalg.norm(b - a, axis=1)
    pixel = np.sqrt(abs(np.linalg.det(np.asarray(pixel_to_stage)[:2, :2])))
    width = 0.5 * INK_PX * pixel  # the shell adds the half of the line that lies outside
    assert 0.5 * width < np.median(offset) < 2 * width, (np.median(offset), width)
    # the shell stands further out over a wrinkled rim's valleys (measured up to 6x the half line);
    # inflated around the drawing's pose, the arms' points would be 0.3 heights off (120x)
    assert offset.max() < 20 * width, (offset.max(), width)
    _the_view_measure_compares_the_drawn_pose(tmp_path / "m.usda")


def _the_view_measure_compares_the_drawn_pose(textured):
    """The view-quality measure, read off the written stage, compares the front with the drawing
    in the pose the fit stored (the arms down), where the mesh lies on the drawing; at rest (the
    T-pose) the arms fall on the background and the figure is meaningless."""
    from charanim_usd.checks.views import view_quality
    from charanim_usd.layers.view_stage import read_view_stage

    vs = read_view_stage(textured)
    assert vs.drawn is not None and vs.drawn.shape == vs.corners.shape
    args = (vs.corner_st, vs.texture, vs.drawing, vs.mask, vs.pixel_to_stage, [0, 0, 0])
    drawn = view_quality(vs.corners, *args, drawn_corners=vs.drawn, band_px=2 * INK_PX)
    rest = view_quality(vs.corners, *args, band_px=2 * INK_PX)
    # measured: 22,085 pixels against 20,442 (the arms hang where the T-pose leaves background), a
    # mean error of 0.010 against 0.015 (the T-pose's arms over the drawing's shoulders and sides)
    assert drawn.front_pixels > 1.05 * rest.front_pixels, (drawn.front_pixels, rest.front_pixels)
    assert drawn.front_mae.mean() < 0.8 * rest.front_mae.mean(), (drawn.front_mae, rest.front_mae)
