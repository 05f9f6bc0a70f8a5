"""The check of NVIDIA's ExtentsChecker, for the tests: authored animated bounds equal what USD computes."""

from __future__ import annotations

import numpy as np


def check_animated_extents(stage, root_path, skeleton_path) -> list:
    """Assert that, for the selected motion, the bounds are what USD computes at every sample.

    At every joint-transform time sample of the Skeleton's bound animation: the authored ``extent`` of
    the Skeleton and of the SkelRoot equal ``UsdGeom.Boundable.ComputeExtentFromPlugins`` (to 1e-10,
    the checker's tolerance), and the SkelRoot's ``extentsHint`` equals ``ModelAPI.ComputeExtentsHint``.

    Returns
    -------
    list of numpy.ndarray
        The SkelRoot's authored extent, (2, 3), at each of those time codes.
    """
    from pxr import Usd, UsdGeom, UsdSkel

    root = stage.GetPrimAtPath(str(root_path))
    skel = stage.GetPrimAtPath(str(skeleton_path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(root), Usd.PrimAllPrimsPredicate)
    times = cache.GetSkelQuery(UsdSkel.Skeleton(skel)).GetAnimQuery().GetJointTransformTimeSamples()
    assert len(times) > 1
    model = UsdGeom.ModelAPI(root)
    found = []
    for t in times:
        code = Usd.TimeCode(t)
        for prim in (skel, root):
            b = UsdGeom.Boundable(prim)
            authored = np.array(b.GetExtentAttr().Get(code))
            computed = np.array(UsdGeom.Boundable.ComputeExtentFromPlugins(b, code))
            np.testing.assert_allclose(
                authored, computed, rtol=0, atol=1e-10, err_msg=f"{prim.GetPath()} @ {t}"
            )
        bbox = UsdGeom.BBoxCache(code, UsdGeom.Imageable.GetOrderedPurposeTokens(), useExtentsHint=False)
        np.testing.assert_array_equal(
            np.array(model.GetExtentsHint(code)), np.array(model.ComputeExtentsHint(bbox))
        )
        found.append(np.array(UsdGeom.Boundable(root).GetExtentAttr().Get(code)))
    return found
