"""Author UsdSkel skeletons and animations from arrays.

Arrays in (numpy), USD out (stages are saved with :func:`charanim_usd.usd.stage.save_layer`). Conventions:

* 4x4 matrices are USD row-vector matrices: translation in ``M[3, :3]``.
* Rotations are unit quaternions, ``(w, x, y, z)`` by default (``quat_layout="wxyz"``, the layout of
  :mod:`charanim_usd.anim.bvh`); pass ``quat_layout="xyzw"`` for scipy-style ``(x, y, z, w)``. A
  quaternion ``q`` is the column-vector rotation ``R(q)``; UsdSkel composes a joint's local transform as
  ``scale * rotate * translate`` (row vectors), i.e. ``M[:3, :3] = R(q).T * s``, ``M[3, :3] = t``.
* Animation samples are authored straight into the edit target's layer with ``Sdf.Layer.SetTimeSample``
  inside one ``Sdf.ChangeBlock``, rather than one ``Usd.Attribute.Set`` per sample, at the attributes'
  stage paths (so the edit target must not be a variant's).
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Tf, UsdSkel, Vt


__all__ = [
    "JOINT_NAMES_ATTR",
    "POSITION_MODES_ATTR",
    "SOURCE_BVH_KEY",
    "FPS_KEY",
    "SOURCE_PROFILE_KEY",
    "HIP_RATIO_KEY",
    "make_joint_paths",
    "write_skeleton",
    "write_animation",
    "bind_animation",
    "set_stage_timing",
]

#: Custom attribute (string[]) on the Skeleton holding the original (e.g. BVH) joint names.
JOINT_NAMES_ATTR = "charanim:bvhJointNames"
#: Custom attribute (string[]) on a converted motion's Skeleton: the position mode used for each joint
#: ("" for a joint without position channels).
POSITION_MODES_ATTR = "charanim:bvhPositionModes"
#: customData keys of the prims made from a BVH file (charanim's own, outside the schema): the file,
#: and on a retargeted SkelAnimation its frame rate, the source's naming profile and the hip ratio.
SOURCE_BVH_KEY = "charanim:sourceBvh"
FPS_KEY = "charanim:fps"
SOURCE_PROFILE_KEY = "charanim:sourceProfile"
HIP_RATIO_KEY = "charanim:hipRatio"


def make_joint_paths(names, parents) -> list:
    """UsdSkel joint paths (``"Hips/Spine/Neck"``) from joint names and parents.

    Each name is made a valid USD identifier (``Tf.MakeValidIdentifier``: ``mixamorig:Hips`` ->
    ``mixamorig_Hips``) and made unique among its siblings by a ``_1``, ``_2``... suffix.

    Parameters
    ----------
    names : sequence of str, length J
    parents : array-like, shape (J,), int
        Parent index, -1 for roots; parents precede children.

    Returns
    -------
    list of str, length J
        Unique joint paths, in the given order.
    """
    parents = np.asarray(parents, dtype=int)
    paths: list = []
    used: set = set()
    for j, name in enumerate(names):
        token = Tf.MakeValidIdentifier(str(name)) if str(name) else "joint"
        prefix = paths[parents[j]] + "/" if parents[j] >= 0 else ""
        cand, k = prefix + token, 0
        while cand in used:
            k += 1
            cand = f"{prefix}{token}_{k}"
        used.add(cand)
        paths.append(cand)
    return paths


def _matrix_array(m, what: str, count: int) -> Vt.Matrix4dArray:
    m = np.ascontiguousarray(m, dtype=np.float64)
    if m.shape != (count, 4, 4):
        raise ValueError(f"{what} must have shape ({count}, 4, 4), got {m.shape}")
    return Vt.Matrix4dArray.FromNumpy(m)


def write_skeleton(stage, path, joints, bind, rest, joint_names=None) -> UsdSkel.Skeleton:
    """Define a UsdSkel Skeleton.

    Parameters
    ----------
    stage : Usd.Stage
    path : str or Sdf.Path
        Prim path of the Skeleton (normally under a SkelRoot).
    joints : sequence of str, length J
        Joint paths (see :func:`make_joint_paths`).
    bind : ndarray, shape (J, 4, 4)
        Bind transforms, skeleton space (joint-to-skeleton), row-vector convention.
    rest : ndarray, shape (J, 4, 4)
        Rest transforms, joint-local (joint-to-parent).
    joint_names : sequence of str, optional
        Original joint names, recorded in the custom ``string[]`` attribute :data:`JOINT_NAMES_ATTR`.

    Returns
    -------
    UsdSkel.Skeleton

    Raises
    ------
    ValueError
        Array shapes do not match the joint count.
    """
    joints = [str(j) for j in joints]
    J = len(joints)
    skel = UsdSkel.Skeleton.Define(stage, Sdf.Path(str(path)))
    skel.CreateJointsAttr(Vt.TokenArray(joints))
    skel.CreateJointNamesAttr(Vt.TokenArray([j.rsplit("/", 1)[-1] for j in joints]))
    skel.CreateBindTransformsAttr(_matrix_array(bind, "bind", J))
    skel.CreateRestTransformsAttr(_matrix_array(rest, "rest", J))
    if joint_names is not None:
        if len(joint_names) != J:
            raise ValueError(f"joint_names has {len(joint_names)} names for {J} joints")
        attr = skel.GetPrim().CreateAttribute(JOINT_NAMES_ATTR, Sdf.ValueTypeNames.StringArray, custom=True)
        attr.Set(Vt.StringArray([str(n) for n in joint_names]))
    return skel


def write_animation(
    stage,
    path,
    joints,
    translations,
    rotations,
    scales=None,
    time_codes=None,
    quat_layout: str = "wxyz",
) -> UsdSkel.Animation:
    """Define a SkelAnimation with one time sample per frame.

    Parameters
    ----------
    stage : Usd.Stage
    path : str or Sdf.Path
        Prim path of the SkelAnimation.
    joints : sequence of str, length J
        Joint paths, in the order of the arrays (usually the Skeleton's order).
    translations : ndarray, shape (F, J, 3)
        Joint-local translations (written as float3[]).
    rotations : ndarray, shape (F, J, 4)
        Joint-local unit quaternions in ``quat_layout`` (written as quatf[]).
    scales : ndarray, shape (F, J, 3) or (J, 3), optional
        Joint-local scales (half3[]); (J, 3) or None (all ones) is written once as a default value.
    time_codes : array-like, shape (F,), optional
        Time code of each frame; ``0 .. F-1`` when None.
    quat_layout : {"wxyz", "xyzw"}
        Component order of ``rotations``.

    Returns
    -------
    UsdSkel.Animation

    Raises
    ------
    ValueError
        Shapes disagree or ``quat_layout`` is unknown.
    """
    joints = [str(j) for j in joints]
    J = len(joints)
    t = np.asarray(translations, dtype=np.float32)
    q = np.asarray(rotations, dtype=np.float32)
    if t.ndim != 3 or t.shape[1:] != (J, 3):
        raise ValueError(f"translations must have shape (F, {J}, 3), got {t.shape}")
    F = t.shape[0]
    if q.shape != (F, J, 4):
        raise ValueError(f"rotations must have shape ({F}, {J}, 4), got {q.shape}")
    if quat_layout == "wxyz":
        q = q[..., [1, 2, 3, 0]]
    elif quat_layout != "xyzw":
        raise ValueError(f"quat_layout must be 'wxyz' or 'xyzw', got {quat_layout!r}")
    q = np.ascontiguousarray(q)  # Vt.QuatfArray.FromNumpy takes (x, y, z, w)
    t = np.ascontiguousarray(t)
    times = np.arange(F, dtype=np.float64) if time_codes is None else np.asarray(time_codes, dtype=np.float64)
    if times.shape != (F,):
        raise ValueError(f"time_codes must have shape ({F},), got {times.shape}")
    s = None if scales is None else np.asarray(scales, dtype=np.float16)
    if s is not None and s.shape not in ((J, 3), (F, J, 3)):
        raise ValueError(f"scales must have shape ({J}, 3) or ({F}, {J}, 3), got {s.shape}")

    anim = UsdSkel.Animation.Define(stage, Sdf.Path(str(path)))
    anim.CreateJointsAttr(Vt.TokenArray(joints))
    t_attr = anim.CreateTranslationsAttr()
    r_attr = anim.CreateRotationsAttr()
    s_attr = anim.CreateScalesAttr()
    if s is None:
        s_attr.Set(Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16)))
    elif s.ndim == 2:
        s_attr.Set(Vt.Vec3hArray.FromNumpy(np.ascontiguousarray(s)))
    layer = stage.GetEditTarget().GetLayer()
    t_path, r_path, s_path = t_attr.GetPath(), r_attr.GetPath(), s_attr.GetPath()
    from_t, from_q, from_s = Vt.Vec3fArray.FromNumpy, Vt.QuatfArray.FromNumpy, Vt.Vec3hArray.FromNumpy
    with Sdf.ChangeBlock():
        for f in range(F):
            tc = float(times[f])
            layer.SetTimeSample(t_path, tc, from_t(t[f]))
            layer.SetTimeSample(r_path, tc, from_q(q[f]))
            if s is not None and s.ndim == 3:
                layer.SetTimeSample(s_path, tc, from_s(np.ascontiguousarray(s[f])))
    return anim


def bind_animation(skeleton, animation_path) -> None:
    """Bind a SkelAnimation to a Skeleton with ``skel:animationSource`` (applies SkelBindingAPI).

    Parameters
    ----------
    skeleton : UsdSkel.Skeleton or Usd.Prim
    animation_path : str or Sdf.Path
    """
    prim = skeleton.GetPrim() if hasattr(skeleton, "GetPrim") else skeleton
    binding = UsdSkel.BindingAPI.Apply(prim)
    binding.CreateAnimationSourceRel().SetTargets([Sdf.Path(str(animation_path))])


def set_stage_timing(stage, fps: float, start: float, end: float) -> None:
    """Set ``timeCodesPerSecond``, ``framesPerSecond``, ``startTimeCode`` and ``endTimeCode``."""
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    stage.SetStartTimeCode(float(start))
    stage.SetEndTimeCode(float(end))
