"""The bundled sample stages: reproducible from tools/generate_samples.py, and usable as pipeline input."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

import charanim_usd  # noqa: F401  (registers its USD schemas before pxr's schema registry is built)
from conftest import SAMPLES

TEMPLATE = SAMPLES / "template_humanoid.usda"
IMAGE = SAMPLES / "character.png"
BVH = SAMPLES / "walk.bvh"
TEMPLATE_DATA = SAMPLES / "template_humanoid.usdc"
FILES = ("template_humanoid.usda", "template_humanoid.usdc", "character.png", "walk.bvh")


def _load_generator():
    spec = importlib.util.spec_from_file_location(
        "charanim_sample_generate", SAMPLES.parent / "tools" / "generate_samples.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def gen():
    return _load_generator()


@pytest.fixture(scope="module")
def stage():
    from pxr import Usd

    return Usd.Stage.Open(str(TEMPLATE))


@pytest.fixture(scope="module")
def mesh_arrays(stage):
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Humanoid/Body"))
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    return mesh, points, counts, faces


@pytest.fixture(scope="module")
def skeleton_arrays(stage):
    from pxr import UsdSkel

    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Humanoid/Skeleton"))
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    parents = np.array(UsdSkel.Topology(skel.GetJointsAttr().Get()).GetParentIndices())
    bind = np.array(skel.GetBindTransformsAttr().Get())
    rest = np.array(skel.GetRestTransformsAttr().Get())
    return joints, parents, bind, rest


# ------------------------------------------------------------------------------------- reproducibility


@pytest.mark.slow
def test_regeneration_gives_the_committed_bytes(gen, tmp_path):
    gen.generate(tmp_path)
    for name in FILES:
        assert (tmp_path / name).read_bytes() == (SAMPLES / name).read_bytes(), name


def test_drawing_and_walk_are_reproducible(gen):
    """The cheap parts, also when slow tests are deselected."""
    assert gen.png_bytes(gen.draw_character()) == IMAGE.read_bytes()
    assert gen.walk_bvh_text(gen.build_skeleton()).encode() == BVH.read_bytes()


# ------------------------------------------------------------------------------------------ template


def test_stage_metadata_and_default_prim(stage):
    from pxr import UsdGeom, UsdSkel

    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    default = stage.GetDefaultPrim()
    assert default.GetPath() == "/Humanoid"
    assert default.IsA(UsdSkel.Root)


def test_mesh_size_and_topology(mesh_arrays):
    import pymeshlab

    _mesh, points, counts, faces = mesh_arrays
    assert 10_000 <= len(points) <= 30_000
    assert np.all(counts == 3)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(points, faces.astype(np.int32)))
    topo = ms.get_topological_measures()
    assert topo["boundary_edges"] == 0
    assert topo["non_two_manifold_edges"] == 0
    assert topo["non_two_manifold_vertices"] == 0
    assert topo["genus"] == 0
    assert topo["connected_components_number"] == 1
    ms.compute_selection_by_self_intersections_per_face()
    assert ms.current_mesh().selected_face_number() == 0
    # Outward, counter-clockwise faces (orientation rightHanded): positive enclosed volume.
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 > 0


def _triangle_shape(points, faces):
    """(m,) radius ratio R / (2 r) (1 for an equilateral triangle) and (m,) smallest angle, degrees."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    la, lb, lc = np.linalg.norm(b - c, axis=1), np.linalg.norm(c - a, axis=1), np.linalg.norm(a - b, axis=1)
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    ratio = (la * lb * lc / (4.0 * area)) / (2.0 * area / (0.5 * (la + lb + lc)))
    lengths = np.stack([la, lb, lc], axis=1)
    shortest = lengths.min(axis=1)
    others = np.sort(lengths, axis=1)[:, 1:]
    cos = (others[:, 0] ** 2 + others[:, 1] ** 2 - shortest**2) / (2.0 * others[:, 0] * others[:, 1])
    return ratio, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_triangle_shape_measure_on_hand_computed_triangles():
    points = np.array([[0, 0, 0], [2, 0, 0], [1, np.sqrt(3), 0], [0, 1, 0]], dtype=np.float64)
    ratio, min_angle = _triangle_shape(points, np.array([[0, 1, 2], [0, 1, 3]]))
    np.testing.assert_allclose(ratio[0], 1.0)
    np.testing.assert_allclose(min_angle, [60.0, np.degrees(np.arctan(0.5))])
    # right triangle with legs 2 and 1: R = sqrt(5) / 2, r = (2 + 1 - sqrt(5)) / 2
    np.testing.assert_allclose(ratio[1], (np.sqrt(5) / 2) / (3 - np.sqrt(5)))


def test_mesh_triangles_are_well_shaped(mesh_arrays):
    # Decimation alone left slivers (99th percentile ratio 10.4, smallest angle 0.35 degrees), which
    # fold when the fit moves the template; the tangential relaxation evens them out.
    _mesh, points, _counts, faces = mesh_arrays
    ratio, min_angle = _triangle_shape(points, faces)
    assert np.percentile(ratio, 99) < 2.0
    assert ratio.max() < 4.0
    assert min_angle.min() > 15.0
    assert np.median(min_angle) > 40.0


def _sphere_grid(radius=1.0, spacing=0.05):
    axis = np.arange(-1.5, 1.5 + spacing / 2, spacing)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    return np.sqrt(x**2 + y**2 + z**2) - radius, np.full(3, axis[0]), spacing


def test_projection_lands_on_a_sphere(gen):
    field, origin, spacing = _sphere_grid()
    points = np.array([[0.5, 0.0, 0.0], [0.0, 1.3, 0.0], [0.4, -0.4, 0.8], [-0.9, 0.3, -0.6]])
    out = gen.project_to_isosurface(points, field, origin, spacing, iterations=3)
    # moved along the radius (to the accuracy of the interpolated gradient), onto the sphere
    # (trilinear interpolation of |p| - 1 is off by < h^2 / (8 r) = 3e-4)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-3)
    np.testing.assert_allclose(
        out / np.linalg.norm(out, axis=1, keepdims=True),
        points / np.linalg.norm(points, axis=1, keepdims=True),
        atol=1e-4,
    )


def test_tangential_relaxation_evens_out_a_random_sphere_mesh(gen):
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(7)
    points = rng.normal(size=(400, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    faces = ConvexHull(points).simplices
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) < 0
    faces[flip] = faces[flip][:, ::-1]
    field, origin, spacing = _sphere_grid()
    out = gen.tangential_relaxation(points, faces, field, origin, spacing, iterations=10, step=0.5)
    assert out.shape == points.shape
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-3)
    before, before_angle = _triangle_shape(points, faces)
    after, after_angle = _triangle_shape(out, faces)
    assert np.percentile(after, 99) < 0.6 * np.percentile(before, 99)
    assert after_angle.min() > 2.0 * before_angle.min()
    # still outward: no triangle turned over
    a, b, c = out[faces[:, 0]], out[faces[:, 1]], out[faces[:, 2]]
    assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) > 0)
    # the same numbers every call
    again = gen.tangential_relaxation(points, faces, field, origin, spacing, iterations=10, step=0.5)
    assert np.array_equal(out, again)


def test_mesh_placement_and_pose(mesh_arrays, skeleton_arrays):
    _mesh, p, _counts, _faces = mesh_arrays
    joints, _parents, bind, _rest = skeleton_arrays
    x, y, z = p.T
    assert abs(y.min()) < 1e-3  # standing on y = 0
    assert 160 <= y.max() <= 180  # ~170 cm with metersPerUnit 0.01
    assert abs(x.max() + x.min()) < 1.0 and abs(z.mean()) < 3.0
    # Faces +Z: the feet point forward.
    feet = y < 8
    assert z[feet].max() > 2.0 * abs(z[feet].min())
    # T-pose: everything far from the centre line is arm or hand, at shoulder height.
    assert np.all(y[np.abs(x) > 35] > 125)
    # The legs are apart: no surface on the centre line at shin and thigh height.
    assert not np.any((np.abs(x) < 2.0) & (y > 10) & (y < 75))
    names = [j.split("/")[-1] for j in joints]
    hand = bind[names.index("LeftHand"), 3, :3]
    assert hand[0] > 50 and abs(hand[1] - bind[names.index("LeftArm"), 3, 1]) < 1e-9


def test_text_layer_is_small_and_sublayers_the_crate_data():
    """NVIDIA's UsdAsciiPerformanceChecker flags text layers with arrays of more than 64 elements."""
    from pxr import Sdf

    text = Sdf.Layer.FindOrOpen(str(TEMPLATE))
    assert text.GetFileFormat().formatId == "usda"
    assert list(text.subLayerPaths) == ["./template_humanoid.usdc"]
    assert TEMPLATE_DATA.read_bytes()[:8] == b"PXR-USDC"
    longest = []

    def visit(path):
        spec = text.GetAttributeAtPath(path) if path.IsPropertyPath() else None
        if isinstance(spec, Sdf.AttributeSpec) and spec.typeName.isArray and spec.default is not None:
            longest.append(len(spec.default))

    text.Traverse(Sdf.Path.absoluteRootPath, visit)
    assert 0 < max(longest) <= 64  # the skeleton's 25-joint arrays stay readable in the text
    data = Sdf.Layer.FindOrOpen(str(TEMPLATE_DATA))
    body = data.GetPrimAtPath("/Humanoid/Body")
    assert (
        body.specifier == Sdf.SpecifierOver and data.GetPrimAtPath("/Humanoid").specifier == Sdf.SpecifierOver
    )
    assert sorted(body.attributes.keys()) == sorted(
        [
            "faceVertexCounts",
            "faceVertexIndices",
            "normals",
            "points",
            "primvars:skel:jointIndices",
            "primvars:skel:jointWeights",
            "primvars:st",
            "primvars:st:indices",
        ]
    )
    # nothing is in both layers
    assert not set(body.attributes.keys()) & set(text.GetPrimAtPath("/Humanoid/Body").attributes.keys())


def test_normals_are_outward_area_weighted(mesh_arrays):
    import pymeshlab
    from pxr import UsdGeom

    mesh, points, _counts, faces = mesh_arrays
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    normals = np.array(mesh.GetNormalsAttr().Get(), dtype=np.float64)
    assert normals.shape == points.shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=2e-5)  # rounded to 1e-5
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(points, faces.astype(np.int32)))
    ms.compute_normal_per_vertex(weightmode="By Area")
    ref = ms.current_mesh().vertex_normal_matrix()
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", normals, ref).min() > 1 - 1e-4
    # outward: the sum of n . (p - centroid) over the closed surface is positive
    assert np.einsum("ij,ij->i", normals, points - points.mean(axis=0)).mean() > 0


def test_extents_are_what_usd_computes(stage):
    """NVIDIA's ExtentsChecker compares extent with ComputeExtentFromPlugins to 1e-10."""
    from pxr import Usd, UsdGeom

    for prim in Usd.PrimRange(stage.GetDefaultPrim()):
        b = UsdGeom.Boundable(prim)
        if b:
            computed = UsdGeom.Boundable.ComputeExtentFromPlugins(b, Usd.TimeCode.Default())
            np.testing.assert_allclose(
                np.array(b.GetExtentAttr().Get()),
                np.array(computed),
                rtol=0,
                atol=1e-10,
                err_msg=str(prim.GetPath()),
            )


def test_extents_authored(stage, mesh_arrays):
    from pxr import UsdGeom

    mesh, points, _counts, _faces = mesh_arrays
    extent = np.array(mesh.GetExtentAttr().Get())
    np.testing.assert_allclose(extent, [points.min(axis=0), points.max(axis=0)], atol=1e-4)
    # the SkelRoot's (UsdSkel's conservative bound: joints padded by the rest extent) contains the mesh
    root_extent = np.array(UsdGeom.Boundable(stage.GetDefaultPrim()).GetExtentAttr().Get())
    assert np.all(root_extent[0] <= extent[0]) and np.all(root_extent[1] >= extent[1])


def test_skeleton_hierarchy_and_transforms(skeleton_arrays):
    joints, parents, bind, rest = skeleton_arrays
    assert 20 <= len(joints) <= 30
    assert joints[0] == "Hips" and parents[0] == -1 and np.all(parents[1:] >= 0)
    names = [j.split("/")[-1] for j in joints]
    for name in (
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftToeBase",
        "RightToeBase",
        "Spine",
        "Spine1",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "RightHand",
    ):
        assert name in names
    assert "Hips/LowerBack/Spine/Spine1/Neck/Neck1/Head" in joints
    # Bind: rotations (orthonormal, right-handed) whose local +Y points at the joint's only child
    # (a leaf: its end site beyond it; several children: up); rest local = bind_j @ inv(bind_parent).
    rot = bind[:, :3, :3]
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-11
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-11)
    for j in range(len(joints)):
        children = np.flatnonzero(parents == j)
        if len(children) == 1 and np.linalg.norm(bind[children[0], 3, :3] - bind[j, 3, :3]) > 1e-9:
            to_child = bind[children[0], 3, :3] - bind[j, 3, :3]
            np.testing.assert_allclose(rot[j, 1], to_child / np.linalg.norm(to_child), atol=1e-11)
        elif len(children) > 1:
            np.testing.assert_allclose(rot[j, 1], [0.0, 1.0, 0.0], atol=1e-12)
        # roll: local +Z forward (+Z) or, for the feet, up (+Y), whichever is further from the bone
        assert max(rot[j, 2, 2], rot[j, 2, 1]) > 0.4
    for j, p in enumerate(parents):
        expected = bind[j] if p < 0 else bind[j] @ np.linalg.inv(bind[p])
        np.testing.assert_allclose(rest[j], expected, atol=1e-9)


def test_skin_weights(mesh_arrays, skeleton_arrays):
    from pxr import UsdGeom, UsdSkel

    mesh, points, _counts, faces = mesh_arrays
    joints, _parents, _bind, _rest = skeleton_arrays
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    ji, jw = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    assert ji.GetElementSize() == 4 and jw.GetElementSize() == 4
    assert ji.GetInterpolation() == UsdGeom.Tokens.vertex == jw.GetInterpolation()
    idx = np.array(ji.Get()).reshape(-1, 4)
    w = np.array(jw.Get(), dtype=np.float64).reshape(-1, 4)
    assert len(idx) == len(points) == len(w)
    assert np.all((idx >= 0) & (idx < len(joints)))
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5)
    # Smooth: dense per-joint weights differ little across any mesh edge.
    dense = np.zeros((len(points), len(joints)))
    np.add.at(dense, (np.repeat(np.arange(len(points)), 4), idx.ravel()), w.ravel())
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    assert np.abs(dense[edges[:, 0]] - dense[edges[:, 1]]).max() < 0.3
    # Meaningful: the hands and feet follow their own joints.
    names = [j.split("/")[-1] for j in joints]
    dominant = np.array(names)[idx[np.arange(len(idx)), np.argmax(w, axis=1)]]
    assert set(dominant[points[:, 0] > 72]) == {"LeftHand"}
    assert set(dominant[points[:, 0] < -72]) == {"RightHand"}
    assert set(dominant[(points[:, 1] < 4) & (points[:, 0] > 0)]) <= {"LeftFoot", "LeftToeBase"}


def test_uvs_are_indexed_face_varying(mesh_arrays):
    from pxr import UsdGeom

    mesh, _points, _counts, faces = mesh_arrays
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert st.GetTypeName() == "texCoord2f[]"
    assert st.IsIndexed()
    uv = np.array(st.Get())
    indices = np.array(st.GetIndices())
    assert len(indices) == faces.size and indices.min() >= 0 and indices.max() < len(uv)
    assert uv.min() >= 0.0 and uv.max() <= 1.0


def test_all_usd_validators_pass(stage):
    """pxr's validators find nothing at all; charanim's (registered on import) no error or warning."""
    from pxr import UsdValidation

    from charanim_usd.checks.usd_plugin import is_charanim_validator, pxr_validators

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    ours = [v for v in validators if is_charanim_validator(v.GetMetadata().name)]
    theirs = pxr_validators()
    assert len(theirs) > 10 and len(ours) > 10 and len(ours) + len(theirs) == len(validators)
    found = [(e.GetName(), e.GetMessage()) for e in UsdValidation.ValidationContext(theirs).Validate(stage)]
    assert found == []  # not even warnings
    serious = (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    errors = UsdValidation.ValidationContext(ours).Validate(stage)
    assert [(e.GetName(), e.GetMessage()) for e in errors if e.GetType() in serious] == []


def test_usdskel_resolves_skinning_and_rest_is_identity(stage, mesh_arrays):
    from pxr import Usd, UsdSkel, Vt

    _mesh, points, _counts, _faces = mesh_arrays
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    bindings = cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies())
    assert len(bindings) == 1
    (query,) = bindings[0].GetSkinningTargets()
    assert query and query.GetPrim().GetPath() == "/Humanoid/Body"
    assert query.HasJointInfluences() and query.GetNumInfluencesPerComponent() == 4
    skel_query = cache.GetSkelQuery(bindings[0].GetSkeleton())
    xforms = skel_query.ComputeSkinningTransforms(Usd.TimeCode.Default())
    skinned = Vt.Vec3fArray.FromNumpy(points.astype(np.float32))
    assert query.ComputeSkinnedPoints(xforms, skinned, Usd.TimeCode.Default())
    np.testing.assert_allclose(np.array(skinned), points, atol=1e-4)


def test_bending_an_arm_moves_only_that_arm(stage, mesh_arrays, skeleton_arrays):
    """Linear blend skinning with the authored weights, one joint rotated (pxr does the LBS)."""
    from pxr import Gf, UsdSkel, Vt

    _mesh, points, _counts, _faces = mesh_arrays
    joints, parents, bind, rest = skeleton_arrays
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Humanoid/Body"))
    idx = Vt.IntArray(binding.GetJointIndicesPrimvar().Get())
    w = Vt.FloatArray(binding.GetJointWeightsPrimvar().Get())
    names = [j.split("/")[-1] for j in joints]
    local = rest.copy()
    elbow = names.index("LeftForeArm")
    local[elbow] = np.array(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), -90.0))) @ rest[elbow]
    world = np.zeros_like(local)
    for j, p in enumerate(parents):
        world[j] = local[j] if p < 0 else local[j] @ world[p]
    skinning = np.stack([np.linalg.inv(bind[j]) @ world[j] for j in range(len(joints))])
    out = Vt.Vec3fArray.FromNumpy(points.astype(np.float32))
    assert UsdSkel.SkinPointsLBS(Gf.Matrix4d(1.0), Vt.Matrix4dArray.FromNumpy(skinning), idx, w, 4, out)
    moved = np.linalg.norm(np.array(out) - points, axis=1)
    assert moved[points[:, 0] > 75].min() > 20.0  # the left hand swings down
    assert moved[points[:, 0] < 0].max() < 1e-4  # the right side does not move
    assert moved[points[:, 1] < 100].max() < 1e-4  # nor do the legs


def test_the_project_template_reader_accepts_it(skeleton_arrays, mesh_arrays):
    from charanim_usd.usd.template import read_template

    template = read_template(TEMPLATE)
    joints, parents, bind, _rest = skeleton_arrays
    _mesh, points, _counts, faces = mesh_arrays
    assert template.joints == joints and np.array_equal(template.parents, parents)
    np.testing.assert_allclose(template.bind_transforms, bind)
    assert template.up_axis == "Y" and template.meters_per_unit == pytest.approx(0.01)
    assert template.facing.startswith("+Z")
    np.testing.assert_allclose(template.front, np.eye(4), atol=1e-12)
    (skinned,) = template.meshes
    np.testing.assert_allclose(skinned.points_bind, points, atol=1e-4)
    assert np.array_equal(skinned.faces, faces)


# ------------------------------------------------------------------------------------------- drawing


def test_drawing_alpha_is_one_silhouette():
    import OpenImageIO as oiio
    from skimage.measure import label

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    buf = oiio.ImageBuf(str(IMAGE), 0, 0, config)
    spec = buf.spec()
    assert (spec.nchannels, spec.format, spec.alpha_channel) == (4, oiio.TypeDesc("uint8"), 3)
    rgba = buf.get_pixels(oiio.UINT8)
    alpha = rgba[..., 3]
    inside = alpha > 0
    assert 0.15 < inside.mean() < 0.7  # not the whole image
    assert label(inside, connectivity=2).max() == 1
    assert alpha[0, 0] == alpha[-1, -1] == 0
    assert np.mean(alpha == 255) > 0.95 * inside.mean()  # opaque inside, thin anti-aliased edge
    opaque = rgba[alpha == 255][:, :3]
    assert len(np.unique(opaque, axis=0)) >= 10  # stripes, dots, face, shoes


def test_drawing_has_cartoon_proportions_and_arms_out():
    import OpenImageIO as oiio

    alpha = oiio.ImageBuf(str(IMAGE)).get_pixels(oiio.UINT8)[..., 3] > 127
    rows = np.flatnonzero(alpha.any(axis=1))
    top, bottom = rows[0], rows[-1]
    height = bottom - top + 1
    centre = alpha.shape[1] // 2
    # The gap between the legs (transparent centre column under the body) is short: short legs.
    gap = np.flatnonzero(~alpha[top : bottom + 1, centre])
    assert 0.05 * height < len(gap) < 0.35 * height
    # The head is big: the silhouette's top 30 % is nearly as wide as the body below the arms (the
    # template's head is about half its chest width).
    width = alpha.sum(axis=1)
    assert width[top : top + int(0.3 * height)].max() > 0.75 * width[top + int(0.6 * height)]
    # Arms out: the widest row spans most of the image, above the middle of the figure.
    widest = np.argmax(np.ptp(np.where(alpha, np.arange(alpha.shape[1]), centre), axis=1))
    assert widest < top + 0.55 * height


# ---------------------------------------------------------------------------------------------- walk


def test_walk_bvh_channels_per_frame():
    text = BVH.read_text()
    header, motion = text.split("MOTION\n")
    channels = sum(
        int(line.split()[1]) for line in header.splitlines() if line.strip().startswith("CHANNELS")
    )
    lines = motion.splitlines()
    assert lines[0] == "Frames: 72" and lines[1] == "Frame Time: 0.033333"
    frames = lines[2:]
    assert len(frames) == 72
    assert channels == 6 + 3 * 24
    assert all(len(f.split()) == channels for f in frames)


def test_walk_bvh_matches_template_and_walks(skeleton_arrays):
    from charanim_usd.anim.bvh import read_bvh

    motion = read_bvh(BVH)
    joints, _parents, bind, _rest = skeleton_arrays
    assert motion.joint_names == [j.split("/")[-1] for j in joints]
    assert motion.channels[0] == [
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Yrotation",
        "Xrotation",
    ]
    assert all(c == ["Zrotation", "Yrotation", "Xrotation"] for c in motion.channels[1:])
    assert motion.num_frames == 72 and motion.fps == pytest.approx(30.0, rel=1e-4)
    # Rest pose = the template's bind pose (T-pose, cm), root offset 0 as in CMU files.
    rest = motion.rest_world_transforms()[:, 3, :3]
    np.testing.assert_allclose(rest + bind[0, 3, :3], bind[:, 3, :3], atol=1e-6)

    pos = motion.world_positions()
    names = motion.joint_names
    hips = pos[:, 0]
    assert hips[-1, 2] - hips[0, 2] > 150  # forward along +Z
    assert 1.0 < np.ptp(hips[:, 1]) < 8.0  # a small vertical bob
    assert np.ptp(hips[:, 0]) < 2.0
    for side in ("Left", "Right"):
        toe = names.index(side + "ToeBase")
        rest_y = bind[toe, 3, 1]
        assert abs(pos[:, toe, 1].min() - rest_y) < 1.0  # contact: the foot comes down to the ground
        assert pos[:, toe, 1].max() - rest_y > 8.0  # and lifts in the swing
    rot = motion.local_rotations()
    angle = np.degrees(np.arccos(np.clip((np.trace(rot, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert np.ptp(angle[:, names.index("LeftLeg")]) > 30  # knees bend
    assert np.ptp(angle[:, names.index("LeftUpLeg")]) > 10  # legs swing
    # Arms swing opposite to the leg of the same side.
    hand_z = pos[:, names.index("LeftHand"), 2] - hips[:, 2]
    foot_z = pos[:, names.index("LeftFoot"), 2] - hips[:, 2]
    assert np.corrcoef(hand_z, foot_z)[0, 1] < -0.5
