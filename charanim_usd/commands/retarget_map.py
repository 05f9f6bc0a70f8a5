"""``charanim retarget-map``: print the joint map retargeting would use (a starting point for --map)."""

from __future__ import annotations

import argparse
import json

EPILOG = """\
example:
  charanim retarget-map walk.bvh character.usda
  charanim retarget-map walk.bvh character.usda --json > map.json   # edit, then: animate --map map.json

Roles are found separately for the motion and the target, in three passes: a built-in profile
(cmu, mixamo, biovision, cmu_daz, daz, makehuman, cesiumman), then the words of the names (side
markers and limb words in any convention: UpperLeg_L, L_Thigh, thigh.L, LftKnee, leftUpperArm,
mixamorig:LeftArm ...), then the skeleton's shape (legs, arms, neck by structure, left and right by
side). Each line says which pass found the source and the target joint. A map file is JSON or YAML:
  {"map": {"TargetJoint": "SourceJoint", "OtherTarget": null}}
keys are target joint names (or full UsdSkel joint paths), values BVH joint names; null unmaps.
Its entries override and extend the automatic map. Unmapped target joints keep their rest pose.
"""


def add_parser(subparsers, parents=()):
    """Register ``retarget-map`` on ``subparsers``; sets ``func`` to :func:`run`."""
    p = subparsers.add_parser(
        "retarget-map",
        parents=list(parents),
        help="print the joint map used to retarget a BVH motion onto a character",
        description="Print the target joint -> source joint map (and detected profiles, unmapped joints).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("bvh", metavar="MOTION.bvh", help="the motion")
    p.add_argument("target", metavar="TARGET.usd", help="the character stage (UsdSkel)")
    p.add_argument("--map", dest="map_file", metavar="FILE", help="user joint map (JSON or YAML)")
    p.add_argument("--skel-root", metavar="PATH", help="SkelRoot prim path when the stage has several")
    p.add_argument("--json", action="store_true", help="print JSON (its 'map' entry is a valid map file)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Entry point of ``charanim retarget-map``; returns 0."""
    from charanim_usd.layers.animation import joint_map_for

    jm = joint_map_for(args.bvh, args.target, args.map_file, args.skel_root)
    d = jm.as_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    for side, names, how, prof in (
        ("source", jm.source_names, jm.source_how, d["source_profile"]),
        ("target", jm.target_names, jm.target_how, d["target_profile"]),
    ):
        counts = {k: sum(1 for v in how.values() if v == k) for k in ("profile", "names", "structure")}
        found = ", ".join(f"{n} by {k}" for k, n in counts.items() if n)
        print(f"{side}: {len(names)} joints, profile {prof or 'none'}; roles: {found or 'none'}")
    width = max((len(t) for t in d["map"]), default=0)
    for t, s in d["map"].items():
        if s is None:
            continue
        role = d["roles"].get(t) or "-"
        if d["origin"][t] == "user":
            how = "user map"
        else:
            by = d["by"][t]
            how = f"{d['origin'][t]}: source by {by['source']}, target by {by['target']}"
        print(f"  {t:<{width}}  <- {s}  ({role}; {how})")
    if d["unmapped"]:
        print(f"unmapped target joints (rest pose): {', '.join(d['unmapped'])}")
    else:
        print("unmapped target joints: none")
    return 0
