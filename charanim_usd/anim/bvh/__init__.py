"""BVH (Biovision Hierarchy) motion capture: reader, forward kinematics, stage space (numpy only).

The reader follows the BVH format as written by the common exporters (Biovision, CMU/cgspeed,
MotionBuilder, Blender, Mixamo, MakeHuman): a ``HIERARCHY`` block of ``ROOT``/``JOINT``/``End Site``
nodes with ``OFFSET`` and ``CHANNELS``, then a ``MOTION`` block with ``Frames:``, ``Frame Time:`` and
one line of channel values per frame.

Modules
-------
* :mod:`.model`: :class:`BVHMotion`, the parsed file, with its local and world transforms.
* :mod:`.parser`: :func:`read_bvh`, :func:`parse_bvh` and the line-by-line reference parser.
* :mod:`.fast`, :mod:`.decimals`: the fast path for usual files (same results as the reference).
* :mod:`.positions`: whether position channels replace ``OFFSET`` or add to it.
* :mod:`.stage_space`: :func:`to_stage_space`, the motion scaled and turned Y up for UsdSkel.

Conventions
-----------
* Euler rotation channels compose in the order listed (:func:`charanim_usd.core.rotations.euler_to_quat`):
  for ``Zrotation Xrotation Yrotation`` the local rotation is ``qz * qx * qy``, the column-vector
  ``Rz @ Rx @ Ry``. Angles are degrees. Several orders in one file are supported (joint by joint).
* Quaternions are ``(w, x, y, z)`` and matrices follow USD's row-vector convention
  (:mod:`charanim_usd.core.rotations`): ``[x, y, z, 1] @ M``, translation in ``M[3, :3]``,
  ``world_child = local_child @ world_parent``.
* Position channels: on the root (and any other joint) they are read either as the whole local
  translation replacing ``OFFSET`` (``"replace"``: Blender, Bandai Namco dataset, usdBVHAnim) or as a
  delta added to ``OFFSET`` (``"delta"``: MakeHuman). ``position_mode="auto"`` decides joint by joint
  from the data (:func:`detect_position_modes`).
"""

from charanim_usd.anim.bvh.model import POSITION_MODES, BVHMotion, frames_per_second
from charanim_usd.anim.bvh.parser import parse_bvh, read_bvh
from charanim_usd.anim.bvh.positions import detect_position_modes
from charanim_usd.anim.bvh.stage_space import SkelSpaceMotion, to_stage_space, up_axis_rotation

__all__ = [
    "BVHMotion",
    "frames_per_second",
    "read_bvh",
    "parse_bvh",
    "detect_position_modes",
    "POSITION_MODES",
    "SkelSpaceMotion",
    "to_stage_space",
    "up_axis_rotation",
]
