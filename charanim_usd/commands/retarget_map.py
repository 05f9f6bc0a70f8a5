"""``charanim retarget-map``: print the joint map retargeting would use (a starting point for --map)."""

from __future__ import annotations

import argparse
import json

EPILOG = """\
example:
  charanim retarget-map walk.bvh character.usda
  charanim retarget-map walk.bvh character.usda --json > map.json   # edit, then: animate --map map.json

Profiles are detected separately for the motion and the target (the one naming the most joints:
cmu, mixamo, biovision, cmu_daz, daz, makehuman, cesiumman). A map file is JSON or YAML:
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
    print(f"source profile: {d['source_profile'] or 'none'} ({len(jm.source_names)} joints)")
    print(f"target profile: {d['target_profile'] or 'none'} ({len(jm.target_names)} joints)")
    width = max((len(t) for t in d["map"]), default=0)
    for t, s in d["map"].items():
        if s is None:
            continue
        role = d["roles"].get(t) or "-"
        print(f"  {t:<{width}}  <- {s}  ({role}, {d['origin'][t]})")
    if d["unmapped"]:
        print(f"unmapped target joints (rest pose): {', '.join(d['unmapped'])}")
    else:
        print("unmapped target joints: none")
    return 0
