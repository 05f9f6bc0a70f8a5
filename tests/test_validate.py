"""charanim validate: every rule on a stage built to break it, clean stages, real rigs, the CLI.

The good stage (built with pxr in tmp_path) is a small skinned character with the charanim fit prims
(contour, silhouette, correspondences, CharanimFitAPI), a texture asset and consistent time metadata;
it must produce no finding at all. Each test breaks one thing and checks that the rule meant to catch
it reports it (and, for charanim's own rules, that nothing else does where that is expected).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

import charanim_usd  # noqa: F401  (registers the charanim schemas)
from charanim_usd.cli import main
from charanim_usd.errors import StageReadError, ValidationError
from charanim_usd.checks.validate import (
    RULES,
    Finding,
    loop_self_intersections,
    loop_signed_area,
    rule_names,
    validate_stage,
)

N_RIM = 12
N_CONTOUR = 40
PX_SCALE = 0.02  # stage units per pixel
PIXEL_TO_STAGE = np.array([[PX_SCALE, 0, 0], [0, -PX_SCALE, 0], [-1.0, 2.0, 1.0]])  # y down -> y up


def _circle(n, r, cx=0.0, cy=0.0, phase=0.0):
    t = phase + 2 * np.pi * np.arange(n) / n
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]  # counter-clockwise, y up


def _set_curve(prim, pts3):
    curves = UsdGeom.BasisCurves(prim)
    curves.CreateTypeAttr().Set(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr().Set(UsdGeom.Tokens.periodic)
    curves.CreateCurveVertexCountsAttr().Set(Vt.IntArray([len(pts3)]))
    curves.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(pts3, np.float32)))
    curves.CreateWidthsAttr().Set(Vt.FloatArray([0.01]))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curves.CreateExtentAttr().Set(UsdGeom.Boundable.ComputeExtentFromPlugins(curves, Usd.TimeCode.Default()))


def _set_contour(prim, front_xy):
    """Contour prim from front-view (N, 2) positions (stage space = front view: Y-up, facing +Z)."""
    _set_curve(prim, np.c_[front_xy, np.zeros(len(front_xy))])
    inv = np.linalg.inv(PIXEL_TO_STAGE)
    px = (np.c_[front_xy, np.ones(len(front_xy))] @ inv)[:, :2]
    prim.GetAttribute("charanim:pointsPx").Set(Vt.Vec2fArray.FromNumpy(px.astype(np.float32)))
    seg = np.linalg.norm(np.roll(front_xy, -1, axis=0) - front_xy, axis=1)
    u = np.r_[0.0, np.cumsum(seg)[:-1]] / seg.sum()
    prim.GetAttribute("charanim:arcLength").Set(Vt.FloatArray.FromNumpy(u.astype(np.float32)))
    prim.GetAttribute("charanim:pixelToStage").Set(Gf.Matrix3d(*PIXEL_TO_STAGE.ravel()))


def build_good(tmp_path, name="good.usda"):
    """A clean skinned character with charanim fit prims; returns the path of the saved stage."""
    (tmp_path / "texture.png").write_bytes(b"\x89PNG\r\n\x1a\n")  # only resolved, never decoded
    (tmp_path / "template.usda").write_text("#usda 1.0\n")
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(4)
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())

    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    joints = ["hip", "hip/spine"]
    rest = np.array([np.eye(4), np.eye(4)])
    rest[1, 3, 1] = 1.0
    bind = rest.copy()
    skel.CreateJointsAttr(joints)
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind))
    anim = UsdSkel.Animation.Define(stage, "/Char/Anim")
    anim.CreateJointsAttr(joints)
    for f in range(5):
        a = 0.1 * f
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(0, 1, 0)]), f)
        anim.CreateRotationsAttr().Set(
            Vt.QuatfArray([Gf.Quatf(1, 0, 0, 0), Gf.Quatf(math.cos(a), 0, 0, math.sin(a))]), f
        )
        anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 2), f)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    body = UsdGeom.Mesh.Define(stage, "/Char/Body")
    rim = _circle(N_RIM, 0.5, cy=1.0)
    pts = np.r_[[[0.0, 1.0, 0.0]], np.c_[rim, np.zeros(N_RIM)]]
    body.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    body.CreateFaceVertexCountsAttr([3] * N_RIM)
    body.CreateFaceVertexIndicesAttr([v for k in range(N_RIM) for v in (0, 1 + k, 1 + (k + 1) % N_RIM)])
    body.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(body, Usd.TimeCode.Default()))
    b = UsdSkel.BindingAPI.Apply(body.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    w1 = np.clip(pts[:, 1] - 0.5, 0, 1)  # spine weight grows with height
    idx = np.tile([0, 1], (len(pts), 1))
    w = np.c_[1 - w1, w1]
    b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray(idx.ravel().tolist()))
    b.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray(w.ravel().tolist()))
    b.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    UsdGeom.ModelAPI(root.GetPrim()).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(-2, -1, -2), Gf.Vec3f(2, 3, 2)]))

    scope = UsdGeom.Scope.Define(stage, "/Char/CharanimFit")
    contour = stage.DefinePrim(scope.GetPath().AppendChild("Contour"), "CharanimContour")
    _set_contour(contour, _circle(N_CONTOUR, 0.5, cy=1.0))
    contour.GetAttribute("charanim:image").Set(Sdf.AssetPath("./texture.png"))
    contour.GetAttribute("charanim:imageResolution").Set(Gf.Vec2i(100, 100))
    sil = stage.DefinePrim(scope.GetPath().AppendChild("Silhouette"), "CharanimSilhouette")
    _set_curve(sil, pts[1:])
    sil.GetAttribute("charanim:vertexIndices").Set(Vt.IntArray(list(range(1, N_RIM + 1))))
    sil.GetAttribute("charanim:meshPointOffsets").Set(Vt.IntArray([0]))
    sil.GetRelationship("charanim:meshes").SetTargets([body.GetPath()])
    corr = stage.DefinePrim(scope.GetPath().AppendChild("Correspondences"), "CharanimCorrespondences")
    corr.GetAttribute("charanim:silhouettePositions").Set(Vt.IntArray([0, 3, 6, 9]))
    corr.GetAttribute("charanim:contourParameters").Set(Vt.FloatArray([0.0, 0.25, 0.5, 0.75]))
    corr.GetAttribute("charanim:contourIndices").Set(Vt.IntArray([0, 10, 20, 30]))
    corr.GetAttribute("charanim:sources").Set(Vt.TokenArray(["auto"] * 4))
    corr.GetAttribute("charanim:names").Set(Vt.StringArray(["", "", "", ""]))
    corr.GetRelationship("charanim:contour").SetTargets([contour.GetPath()])
    corr.GetRelationship("charanim:silhouette").SetTargets([sil.GetPath()])

    rp = root.GetPrim()
    rp.ApplyAPI("CharanimFitAPI")
    rp.GetAttribute("charanim:fit:template").Set(Sdf.AssetPath("./template.usda"))
    rp.GetAttribute("charanim:fit:image").Set(Sdf.AssetPath("./texture.png"))
    rp.GetAttribute("charanim:fit:parameters").Set("{}")
    rp.GetAttribute("charanim:fit:version").Set("0.1.0")
    rp.GetAttribute("charanim:fit:silhouetteIoU").Set(0.95)
    rp.GetAttribute("charanim:fit:joints").Set(Vt.TokenArray(joints))
    rp.GetAttribute("charanim:fit:thicknessRatios").Set(Vt.FloatArray([1.0, 1.2]))
    stage.GetRootLayer().Save()
    return path


def _edit(path, fn):
    """Open the stage at ``path``, apply ``fn(stage)`` and save."""
    stage = Usd.Stage.Open(str(path))
    fn(stage)
    stage.GetRootLayer().Save()
    return path


def _of(report, rule, severity="error"):
    return [f for f in report.findings if f.rule == rule and f.severity == severity]


def _own_errors(report):
    """Errors of charanim's rules (not pxr's validators)."""
    ours = set(rule_names()) - {"usd-validators"}
    return [f for f in report.errors if f.rule in ours]


@pytest.fixture
def good(tmp_path):
    return build_good(tmp_path)


# ------------------------------------------------------------------ geometry helpers


def _brute_intersections(p):
    """Reference: every pair of non-adjacent segments that properly cross (python loops)."""
    n = len(p)
    out = set()
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue
            a, b, c, d = p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]

            def o(p0, p1, q):
                return (p1[0] - p0[0]) * (q[1] - p0[1]) - (p1[1] - p0[1]) * (q[0] - p0[0])

            if o(a, b, c) * o(a, b, d) < 0 and o(c, d, a) * o(c, d, b) < 0:
                out.add((i, j))
    return out


def test_signed_area_hand_computed():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    assert loop_signed_area(square) == pytest.approx(4.0)
    assert loop_signed_area(square[::-1]) == pytest.approx(-4.0)


def test_self_intersections_bowtie_and_square():
    bowtie = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)  # segments 0 and 2 cross at (0.5, 0.5)
    crossings, touchings = loop_self_intersections(bowtie)
    assert crossings == [(0, 2)] and touchings == []
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert loop_self_intersections(square) == ([], [])
    pinch = np.array([[0, 0], [1, 0], [1, 1], [0.5, 0], [0, 1]], float)  # vertex 3 lies on segment 0
    crossings, touchings = loop_self_intersections(pinch)
    assert crossings == [] and (0, 2) in touchings and (0, 3) in touchings


@pytest.mark.parametrize("seed", range(6))
def test_self_intersections_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    p = rng.random((25, 2))
    crossings, _ = loop_self_intersections(p, limit=10_000, max_pairs=37)  # tiny chunks on purpose
    assert set(crossings) == _brute_intersections(p)


def test_self_intersections_large_loop():
    p = _circle(5000, 1.0) * np.c_[1 + 0.1 * np.sin(7 * np.linspace(0, 2 * np.pi, 5000, endpoint=False))]
    assert loop_self_intersections(p) == ([], [])
    q = p.copy()
    q[[1000, 3000]] = q[[3000, 1000]]  # two far vertices swapped: their 4 segments cross the loop
    crossings, _ = loop_self_intersections(q, limit=100)
    assert crossings and all({i, j} & {999, 1000, 2999, 3000} for i, j in crossings)


# ------------------------------------------------------------------ clean stages


def test_rules_registered_with_names_and_docs():
    names = rule_names()
    assert len(names) == len(set(names)) == len(RULES) >= 15
    assert all(r.doc and r.func.__doc__ for r in RULES)


def test_good_stage_has_no_finding(good):
    report = validate_stage(good)
    # its template file is empty: the fit-quality rule notes what it could not measure without it
    notes = [f for f in report.findings if f.severity == "info"]
    assert [f for f in report.findings if f.severity != "info"] == [], report.format()
    assert [(f.rule, "template does not resolve" in f.message) for f in notes] == [("fit-quality", True)]
    assert report.rules_run == rule_names()
    assert len(report.validators_run) >= 20 and report.ok(strict=True)


def test_open_stage_and_rule_selection(good):
    stage = Usd.Stage.Open(str(good))
    report = validate_stage(stage, rules="skin-weights,extents")
    assert report.rules_run == ["skin-weights", "extents"] and report.validators_run == []
    with pytest.raises(ValidationError, match="nope"):
        validate_stage(stage, rules=["nope"])
    with pytest.raises(StageReadError, match="missing.usda"):
        validate_stage(good.parent / "missing.usda")


def test_stage_without_charanim_or_skel_prims(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "plain.usda"))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    cube = UsdGeom.Cube.Define(stage, "/Cube")
    stage.SetDefaultPrim(cube.GetPrim())
    cube.CreateExtentAttr([(-1, -1, -1), (1, 1, 1)])
    stage.GetRootLayer().Save()
    report = validate_stage(tmp_path / "plain.usda")
    assert report.findings == [] and report.rules_run == rule_names()


# ------------------------------------------------------------------ charanim schema prims


def test_clockwise_contour(good):
    def flip(stage):
        _set_contour(stage.GetPrimAtPath("/Char/CharanimFit/Contour"), _circle(N_CONTOUR, 0.55, cy=1.0)[::-1])

    report = validate_stage(_edit(good, flip), rules="charanim-loops-ccw")
    msgs = [f.message for f in _of(report, "charanim-loops-ccw")]
    assert any("charanim:pointsPx is clockwise" in m for m in msgs)
    assert all(f.prim == "/Char/CharanimFit/Contour" for f in report.findings)


def test_clockwise_silhouette(good):
    def flip(stage):
        sil = stage.GetPrimAtPath("/Char/CharanimFit/Silhouette")
        pts = np.asarray(UsdGeom.BasisCurves(sil).GetPointsAttr().Get())
        UsdGeom.BasisCurves(sil).GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts[::-1].copy()))

    report = validate_stage(_edit(good, flip), rules="charanim-loops-ccw")
    (f,) = _of(report, "charanim-loops-ccw")
    assert (
        f.prim == "/Char/CharanimFit/Silhouette" and "clockwise" in f.message and "front view of" in f.message
    )


def test_ccw_without_contour_uses_stage_convention(good):
    def drop_contour(stage):
        stage.RemovePrim("/Char/CharanimFit/Contour")
        sil = stage.GetPrimAtPath("/Char/CharanimFit/Silhouette")
        pts = np.asarray(UsdGeom.BasisCurves(sil).GetPointsAttr().Get())
        UsdGeom.BasisCurves(sil).GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts[::-1].copy()))

    report = validate_stage(_edit(good, drop_contour), rules="charanim-loops-ccw")
    (f,) = report.findings
    assert f.severity == "error" and "plane of best fit" in f.message


def test_self_intersecting_contour(good):
    def cross(stage):
        c = _circle(N_CONTOUR, 0.55, cy=1.0)
        c[[5, 25]] = c[[25, 5]]
        _set_contour(stage.GetPrimAtPath("/Char/CharanimFit/Contour"), c)

    report = validate_stage(_edit(good, cross), rules="charanim-loops-simple")
    (f,) = _of(report, "charanim-loops-simple")
    assert f.prim == "/Char/CharanimFit/Contour" and "crosses itself" in f.message


def test_open_loop(good):
    def open_it(stage):
        curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Char/CharanimFit/Contour"))
        curves.GetWrapAttr().Set(UsdGeom.Tokens.nonperiodic)
        curves.GetCurveVertexCountsAttr().Set(Vt.IntArray([N_CONTOUR - 1]))

    report = validate_stage(_edit(good, open_it))
    msgs = [f.message for f in _of(report, "charanim-loops-closed")]
    assert len(msgs) == 2 and any("wrap is 'nonperiodic'" in m for m in msgs)
    assert any(f"expected [{N_CONTOUR}]" in m for m in msgs)


def test_contour_arrays(good):
    def break_arrays(stage):
        c = stage.GetPrimAtPath("/Char/CharanimFit/Contour")
        c.GetAttribute("charanim:arcLength").Set(Vt.FloatArray([0.0, 0.5]))
        pts = np.array(UsdGeom.BasisCurves(c).GetPointsAttr().Get())
        pts[5, 0] += 0.2  # one point moved without its pixel (a rotation or reflection would still fit)
        UsdGeom.BasisCurves(c).GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts))

    report = validate_stage(_edit(good, break_arrays), rules="charanim-contour-arrays")
    msgs = [f.message for f in _of(report, "charanim-contour-arrays")]
    assert any(f"2 entries for {N_CONTOUR} points" in m for m in msgs)
    assert any("not charanim:pointsPx mapped by charanim:pixelToStage" in m for m in msgs)


def test_silhouette_index_out_of_range(good):
    def bad_index(stage):
        sil = stage.GetPrimAtPath("/Char/CharanimFit/Silhouette")
        idx = list(range(1, N_RIM + 1))
        idx[4] = 999
        sil.GetAttribute("charanim:vertexIndices").Set(Vt.IntArray(idx))
        sil.GetAttribute("charanim:meshPointOffsets").Set(Vt.IntArray([3]))

    report = validate_stage(_edit(good, bad_index), rules="charanim-silhouette-indices")
    msgs = [f.message for f in _of(report, "charanim-silhouette-indices")]
    assert any(f"out of range [0, {N_RIM + 1})" in m and "position 4 has 999" in m for m in msgs)
    assert any("meshPointOffsets is [3], expected [0]" in m for m in msgs)


def test_silhouette_target_not_a_mesh(good):
    _edit(
        good,
        lambda s: (
            s.GetPrimAtPath("/Char/CharanimFit/Silhouette")
            .GetRelationship("charanim:meshes")
            .SetTargets([Sdf.Path("/Char/Skel")])
        ),
    )
    (f,) = validate_stage(good, rules="charanim-silhouette-indices").findings
    assert "a Skeleton, not a Mesh" in f.message


def test_correspondences_not_cyclic(good):
    _edit(
        good,
        lambda s: (
            s.GetPrimAtPath("/Char/CharanimFit/Correspondences")
            .GetAttribute("charanim:silhouettePositions")
            .Set(Vt.IntArray([0, 6, 3, 9]))
        ),
    )
    (f,) = validate_stage(good, rules="charanim-correspondences").findings
    assert f.severity == "error" and "Correspondences" in f.prim and f"of {N_RIM} vertices" in f.message


def test_correspondences_relationships_and_lengths(good):
    def bad(stage):
        k = stage.GetPrimAtPath("/Char/CharanimFit/Correspondences")
        k.GetRelationship("charanim:contour").SetTargets([Sdf.Path("/Char/CharanimFit/Silhouette")])
        k.GetAttribute("charanim:names").Set(Vt.StringArray(["a"]))

    report = validate_stage(_edit(good, bad), rules="charanim-correspondences")
    msgs = [f.message for f in report.findings]
    assert any("a CharanimSilhouette prim, not a CharanimContour" in m for m in msgs)
    assert any("charanim:names has 1 entries for 4" in m for m in msgs)


def test_fit_api(good):
    def bad(stage):
        r = stage.GetPrimAtPath("/Char")
        r.GetAttribute("charanim:fit:silhouetteIoU").Set(1.5)
        r.GetAttribute("charanim:fit:thicknessRatios").Set(Vt.FloatArray([0.0, float("nan"), 1.0]))
        r.GetAttribute("charanim:fit:parameters").Set("[1, 2")

    report = validate_stage(_edit(good, bad), rules="charanim-fit-api")
    msgs = " | ".join(f.message for f in _of(report, "charanim-fit-api"))
    assert "silhouetteIoU is 1.5" in msgs and "2 value(s) not finite and positive" in msgs
    assert "3 values for 2 charanim:fit:joints" in msgs and "not a JSON object" in msgs
    _edit(
        good,
        lambda s: s.GetPrimAtPath("/Char").GetAttribute("charanim:fit:joints").Set(Vt.TokenArray(["hip"])),
    )
    msgs = [f.message for f in validate_stage(good, rules="charanim-fit-api").errors]
    assert any("charanim:fit:joints has 1 joints, the skeleton has 2" in m for m in msgs)


# ------------------------------------------------------------------ skinning


def _set_weights(stage, fn):
    b = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Body"))
    w = np.asarray(b.GetJointWeightsPrimvar().Get(), dtype=np.float64).reshape(-1, 2)
    fn(w)
    b.GetJointWeightsPrimvar().Set(Vt.FloatArray(w.ravel().tolist()))


def test_weights_summing_to_07(good):
    def scale(w):
        w[3] *= 0.7

    _edit(good, lambda s: _set_weights(s, scale))
    report = validate_stage(good)
    (f,) = _of(report, "skin-weights")
    assert f.prim == "/Char/Body" and "1 of 13 point(s)" in f.message and "point 3: sum 0.7" in f.message
    assert _own_errors(report) == [f]  # UsdSkel does not renormalize either: the LBS comparison agrees


def test_negative_and_nan_weights(good):
    def neg(w):
        w[2] = [1.2, -0.2]

    _edit(good, lambda s: _set_weights(s, neg))
    (f,) = validate_stage(good, rules="skin-weights").findings
    assert "1 jointWeights are negative (index 5: -0.2)" in f.message

    def nan(w):
        w[1, 0] = np.nan

    _edit(good, lambda s: _set_weights(s, nan))
    msgs = [f.message for f in validate_stage(good, rules="skin-weights").findings]
    assert any("are not finite" in m for m in msgs) and any("not summing to 1" in m for m in msgs)


def test_joint_index_out_of_range(good):
    def bad(stage):
        b = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Body"))
        idx = list(b.GetJointIndicesPrimvar().Get())
        idx[7] = 5
        b.GetJointIndicesPrimvar().Set(Vt.IntArray(idx))

    report = validate_stage(_edit(good, bad))
    (f,) = _of(report, "skin-joint-indices")
    assert "1 jointIndices out of range [0, 2)" in f.message and "index 7: 5" in f.message
    assert _of(report, "lbs-vs-usdskel")  # the reference reader refuses it too


def test_element_size_and_skel_joints(good):
    def bad(stage):
        b = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Body"))
        b.GetJointWeightsPrimvar().SetElementSize(1)
        b.CreateJointsAttr(["hip", "hip/tail"])

    report = validate_stage(_edit(good, bad), rules="skin-influences,skin-joint-indices")
    msgs = [f.message for f in report.errors]
    assert any("elementSize of jointIndices (2) and jointWeights (1) differ" in m for m in msgs)
    assert any("does not have: hip/tail" in m for m in msgs)


def test_skeleton_and_animation(good):
    def bad(stage):
        skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Char/Skel"))
        m = np.array([np.eye(4), np.eye(4)])
        m[1, :3, :3] = 0.0
        skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray.FromNumpy(m))
        skel.GetRestTransformsAttr().Set(Vt.Matrix4dArray.FromNumpy(m[:1]))
        UsdSkel.Animation(stage.GetPrimAtPath("/Char/Anim")).GetJointsAttr().Set(["hip", "tail"])

    report = validate_stage(_edit(good, bad), rules="skel-joints")
    msgs = " | ".join(f.message for f in report.findings)
    assert "1 bindTransforms are not invertible (joint 'hip/spine')" in msgs
    assert "restTransforms has 1 matrices for 2 joints" in msgs
    assert any(f.severity == "warning" and "are ignored: tail" in f.message for f in report.findings)


def test_lbs_disagreement(good):
    # a time-sampled geomBindTransform: UsdSkel uses each time's, the reference reads the earliest
    def bad(stage):
        attr = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Body")).GetGeomBindTransformAttr()
        attr.Set(Gf.Matrix4d(1.0), 0)
        attr.Set(Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(0.3, 0, 0)), 4)

    report = validate_stage(_edit(good, bad), rules="lbs-vs-usdskel", frames=5)
    (f,) = report.findings
    assert f.severity == "error" and f.prim == "/Char/Body" and "of the height at time" in f.message
    rel = float(f.message.split("differ by ")[1].split(" ")[0])
    assert rel > 1e-2


def test_usd_validator_missing_skel_binding_api(good):
    def bad(stage):
        mesh = UsdGeom.Mesh.Define(stage, "/Char/Prop")
        mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
        mesh.CreateFaceVertexCountsAttr([3])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
        mesh.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "skel:jointIndices", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex, 1
        )
        pv.Set([0, 0, 0])
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "skel:jointWeights", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex, 1
        )
        pv.Set([1, 1, 1])

    report = validate_stage(_edit(good, bad))
    (f,) = [f for f in report.errors if f.rule == "usdSkelValidators:SkelBindingApiAppliedValidator"]
    assert f.prim == "/Char/Prop" and "MissingSkelBindingAPI" in f.message
    assert any(w.rule == "skin-influences" and w.prim == "/Char/Prop" for w in report.warnings)


# ------------------------------------------------------------------ assets, extents, time


def test_missing_texture(good):
    def bad(stage):
        shader = UsdShade.Shader.Define(stage, "/Char/Looks/Tex")
        shader.CreateIdAttr("UsdUVTexture")
        shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./nothere.png"))

    report = validate_stage(_edit(good, bad), rules="asset-paths")
    (f,) = report.findings
    assert f.prim == "/Char/Looks/Tex.inputs:file" and "@./nothere.png@ does not resolve" in f.message


def test_missing_sublayer_and_reference(good):
    def bad(stage):
        stage.GetRootLayer().subLayerPaths.append("./gone.usda")
        stage.DefinePrim("/Char/Ref").GetReferences().AddReference("./absent.usda", "/X")

    report = validate_stage(_edit(good, bad))
    msgs = {f.prim: f.message for f in _of(report, "asset-paths")}
    assert "sublayer @./gone.usda@ does not resolve" in msgs[str(good)]
    assert "reference @./absent.usda@ does not resolve" in msgs["/Char/Ref"]
    assert _of(report, "usdValidation:CompositionErrorTest")


def test_mesh_without_extent_and_stale_extent(good):
    def bad(stage):
        UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Body")).GetExtentAttr().Clear()
        prop = UsdGeom.Mesh.Define(stage, "/Prop")
        prop.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
        prop.CreateFaceVertexCountsAttr([3])
        prop.CreateFaceVertexIndicesAttr([0, 1, 2])
        curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Char/CharanimFit/Contour"))
        curves.GetExtentAttr().Set([(0, 0, 0), (0.1, 0.1, 0.1)])

    report = validate_stage(_edit(good, bad), rules="extents")
    errors = {f.prim: f.message for f in report.errors}
    assert "Mesh has no authored extent" in errors["/Prop"]
    assert "does not contain" in errors["/Char/CharanimFit/Contour"]
    (w,) = report.warnings  # the skinned body: a warning
    assert w.prim == "/Char/Body" and "skinned Mesh has no authored extent" in w.message


def test_time_range_not_covering_samples(good):
    def bad(stage):
        stage.SetEndTimeCode(2)
        stage.SetFramesPerSecond(30)

    report = validate_stage(_edit(good, bad), rules="time-range")
    (e,) = report.errors
    assert "span 0..4" in e.message and "time range 0..2" in e.message
    (w,) = report.warnings
    assert "framesPerSecond 30 differs from timeCodesPerSecond 24" in w.message


def test_time_codes_per_second_missing_is_a_warning(good):
    _edit(good, lambda s: s.GetRootLayer().ClearTimeCodesPerSecond())
    report = validate_stage(good, rules="time-range")
    assert report.errors == [] and len(report.warnings) == 1 and report.ok() and not report.ok(strict=True)


def test_finding_rejects_unknown_severity():
    with pytest.raises(ValueError):
        Finding("r", "fatal", "/", "m")


# ------------------------------------------------------------------ real data


@pytest.fixture(scope="module")
def fitted(realdata, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "fitted.usda"
    img = realdata / "images" / "char1"
    code = main(
        [
            "fit",
            "-q",
            str(realdata / "rigs" / "CesiumMan.usdz"),
            str(img / "texture.png"),
            "--mask",
            str(img / "mask.png"),
            "-o",
            str(out),
        ]
    )
    assert code == 0
    return out


def test_cesiumman_reports_its_real_defects(realdata):
    report = validate_stage(realdata / "rigs" / "CesiumMan.usdz")
    assert report.rules_run == rule_names()
    assert [(f.rule, f.prim) for f in report.errors] == [
        (
            "usdShadeValidators:ShaderSdrCompliance",
            "/CesiumMan/Materials/Cesium_Man_effect/uvReader_st.inputs:varname",
        )
    ]
    # its skinned mesh authors no extent (reported, not hidden), nothing else from charanim's rules
    assert [(f.rule, f.prim.rsplit("/", 1)[-1]) for f in report.warnings] == [("extents", "Cesium_Man_2")]


def test_fitted_cesiumman_is_clean(fitted, realdata):
    report = validate_stage(fitted)
    assert _own_errors(report) == [] and report.warnings == [], report.format()
    template = validate_stage(realdata / "rigs" / "CesiumMan.usdz", rules="usd-validators")
    assert {(f.rule, f.prim) for f in report.errors} == {(f.rule, f.prim) for f in template.errors}
    assert {"charanim-loops-ccw", "charanim-correspondences", "lbs-vs-usdskel"} <= set(report.rules_run)


def test_fitted_cesiumman_broken_contour(fitted, tmp_path):
    out = tmp_path / "broken.usda"
    stage = Usd.Stage.Open(str(fitted))
    stage.GetRootLayer().Export(str(out))
    stage = Usd.Stage.Open(str(out))
    contour = next(p for p in stage.Traverse() if p.GetTypeName() == "CharanimContour")
    UsdGeom.BasisCurves(contour).GetWrapAttr().Set(UsdGeom.Tokens.nonperiodic)
    stage.GetRootLayer().Save()
    report = validate_stage(out, rules="charanim-loops-closed")
    (f,) = report.findings
    assert f.prim == str(contour.GetPath())


# ------------------------------------------------------------------ command line


def test_cli_exit_codes(good, tmp_path, capsys):
    assert main(["validate", str(good)]) == 0
    out = capsys.readouterr().out
    assert "0 error(s), 0 warning(s)" in out and "summary: 1 stage(s), 0 failing" in out
    broken = build_good(tmp_path, "broken.usda")
    _edit(broken, lambda s: _set_weights(s, lambda w: w.__imul__(0.7)))
    assert main(["validate", str(good), str(broken)]) == 1
    out = capsys.readouterr().out
    assert "error   skin-weights  /Char/Body" in out
    assert main(["validate", str(good), str(tmp_path / "nope.usda")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.usda" in err[0]
    assert main(["validate", str(good), "--rules", "nope"]) == 1
    assert "unknown rule(s) nope" in capsys.readouterr().err


def test_cli_strict(good, capsys):
    _edit(good, lambda s: s.GetRootLayer().ClearTimeCodesPerSecond())
    assert main(["validate", str(good)]) == 0
    assert main(["validate", str(good), "--strict"]) == 1
    capsys.readouterr()


def test_cli_json(good, tmp_path, capsys):
    broken = build_good(tmp_path, "broken.usda")
    _edit(broken, lambda s: s.SetEndTimeCode(1))
    assert main(["validate", str(good), str(broken), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["exit_code"] == 1 and doc["errors"] == 1 and len(doc["stages"]) == 2
    (finding,) = [f for f in doc["stages"][1]["findings"] if f["severity"] != "info"]
    assert finding["rule"] == "time-range" and finding["severity"] == "error"
    assert [f for f in doc["stages"][0]["findings"] if f["severity"] != "info"] == []
    assert doc["stages"][0]["rules_run"] == rule_names()


def test_cli_junit(good, tmp_path, capsys):
    broken = build_good(tmp_path, "broken.usda")

    def bad(stage):
        _set_weights(stage, lambda w: w.__imul__(0.7))  # one error (skin-weights)
        stage.SetEndTimeCode(1)  # one error (time-range)
        stage.GetRootLayer().ClearTimeCodesPerSecond()  # one warning

    _edit(broken, bad)
    xml = tmp_path / "reports.xml"
    for strict, failures in ((False, 2), (True, 3)):
        args = ["validate", str(good), str(broken), "--junit", str(xml)] + (["--strict"] if strict else [])
        assert main(args) == 1
        root = ET.parse(xml).getroot()
        suites = root.findall("testsuite")
        assert [s.get("name") for s in suites] == [str(good), str(broken)]
        assert len(suites[1].findall(".//failure")) == int(suites[1].get("failures")) == failures
        assert suites[0].findall(".//failure") == [] and int(root.get("failures")) == failures
        names = [c.get("name") for c in suites[1].findall("testcase")]
        assert len(names) == len(set(names)) == int(suites[1].get("tests"))
        assert set(rule_names()) - {"usd-validators"} <= set(names)
        failing = {c.get("name") for c in suites[1].findall("testcase") if c.find("failure") is not None}
        assert failing == {"skin-weights", "time-range"}
    assert not list(tmp_path.glob(".reports.*"))  # no temporary file left behind
    assert main(["validate", str(good), "--junit", str(tmp_path / "nofolder" / "r.xml")]) == 1
    capsys.readouterr()


def test_cli_help_has_example_and_rules(capsys):
    assert main(["validate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "example" in out and all(name in out for name in rule_names())
