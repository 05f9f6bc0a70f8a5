"""Which source joint drives each target joint: name matching through profiles, user map files (no pxr).

Both skeletons' profiles are detected from their joint names (:mod:`charanim_usd.anim.profiles`);
target and source joints of the same role are paired, then a user map (a JSON or YAML file,
:func:`read_map_file`) overrides and extends the pairs (:func:`build_joint_map`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from charanim_usd.anim.profiles import detect_profile, name_candidates
from charanim_usd.errors import RetargetError

__all__ = ["JointMap", "read_map_file", "build_joint_map"]


@dataclass
class JointMap:
    """Which source joint drives each target joint.

    Attributes
    ----------
    source_names, target_names : list of str
        Joint names of the source (BVH) and the target (last token of the UsdSkel joint path).
    pairs : dict of int to int
        Target joint index -> source joint index.
    source_profile, target_profile : str or None
        Names of the detected profiles (:mod:`charanim_usd.anim.profiles`).
    source_roles, target_roles : dict of int to str
        Joint index -> role under those profiles.
    origin : dict of int to str
        Target joint index -> ``"profile"`` or ``"user"`` (from the map file).
    """

    source_names: list
    target_names: list
    pairs: dict
    source_profile: str | None = None
    target_profile: str | None = None
    source_roles: dict = field(default_factory=dict)
    target_roles: dict = field(default_factory=dict)
    origin: dict = field(default_factory=dict)

    @property
    def unmapped_target(self) -> list:
        """Names of the target joints no source joint drives (they keep their rest pose)."""
        return [n for i, n in enumerate(self.target_names) if i not in self.pairs]

    def as_dict(self) -> dict:
        """JSON-ready description; its ``"map"`` entry is a valid map file (:func:`read_map_file`).

        ``"map"`` lists every target joint, unmapped ones as None, so that reading it back as a user
        map reproduces this map exactly.
        """
        return {
            "source_profile": self.source_profile,
            "target_profile": self.target_profile,
            "map": {
                n: (self.source_names[self.pairs[t]] if t in self.pairs else None)
                for t, n in enumerate(self.target_names)
            },
            "roles": {self.target_names[t]: self.target_roles.get(t) for t in sorted(self.pairs)},
            "origin": {self.target_names[t]: self.origin.get(t, "profile") for t in sorted(self.pairs)},
            "unmapped": self.unmapped_target,
        }


def read_map_file(path) -> dict:
    """Read a user joint map file.

    The file is JSON or YAML (by extension ``.json``, ``.yaml``/``.yml``; other extensions are
    tried as JSON then YAML) holding ``{"map": {"TargetJoint": "SourceJoint", ...}}``: target joint
    names (or full UsdSkel joint paths) to BVH joint names. A ``null`` value unmaps a target joint.
    Entries override the automatic map and extend it.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    dict of str to (str or None)

    Raises
    ------
    RetargetError
        Unreadable file, bad syntax, or not of the form above (the message names the file).
    """
    from charanim_usd.io.safeload import loads_json, loads_yaml, read_text

    p = Path(path)
    text = read_text(p, RetargetError, "joint map")
    data = None
    errors = []
    kinds = {".json": ["json"], ".yaml": ["yaml"], ".yml": ["yaml"]}.get(p.suffix.lower(), ["json", "yaml"])
    for kind in kinds:
        try:
            data = (loads_json if kind == "json" else loads_yaml)(text, str(p), RetargetError)
            break
        except RetargetError as exc:
            errors.append(f"{kind}: {' '.join(str(exc).split())[:200]}")
    else:
        raise RetargetError(f"{p}: not a valid joint map file ({'; '.join(errors)})")
    if not isinstance(data, dict) or not isinstance(data.get("map"), dict):
        raise RetargetError(
            f'{p}: a joint map file must hold {{"map": {{"TargetJoint": "SourceJoint", ...}}}}'
        )
    out = {}
    for key, value in data["map"].items():
        if value is not None and not isinstance(value, str):
            raise RetargetError(
                f"{p}: map entry {key!r}: expected a source joint name or null, got {value!r}"
            )
        out[str(key)] = value
    return out


def build_joint_map(
    source_names, target_names, user_map=None, target_paths=None, map_path=None, source_path=None
) -> JointMap:
    """Map target joints to source joints through the detected profiles, then apply a user map.

    Parameters
    ----------
    source_names : sequence of str
        Source (BVH) joint names.
    target_names : sequence of str
        Target joint names (last token of each UsdSkel joint path).
    user_map : dict of str to (str or None), optional
        Target joint name or path -> source joint name (None unmaps); see :func:`read_map_file`.
    target_paths : sequence of str, optional
        Full UsdSkel joint paths of the target, so user map keys may be paths.
    map_path : str, optional
        Names the map file in error messages.
    source_path : str, optional
        Names the motion file in error messages.

    Returns
    -------
    JointMap

    Raises
    ------
    RetargetError
        A user map names a joint that does not exist, or no target joint ends up mapped.
    """
    source_names = [str(n) for n in source_names]
    target_names = [str(n) for n in target_names]
    sprof, sroles = detect_profile(source_names)
    tprof, troles = detect_profile(target_names)
    by_role = {}
    for i, role in sroles.items():
        by_role.setdefault(role, i)
    pairs = {t: by_role[role] for t, role in troles.items() if role in by_role}
    origin = {t: "profile" for t in pairs}
    where = map_path or "joint map"
    if user_map:
        tindex = {n: i for i, n in enumerate(target_names)}
        if target_paths is not None:
            tindex.update({str(p): i for i, p in enumerate(target_paths)})
        sindex = {n: i for i, n in enumerate(source_names)}
        for i, n in enumerate(source_names):
            for cand in name_candidates(n)[1:]:
                sindex.setdefault(cand, i)
        for key, value in user_map.items():
            if key not in tindex:
                raise RetargetError(f"{where}: target joint {key!r} is not in the target skeleton")
            t = tindex[key]
            if value is None:
                pairs.pop(t, None)
                origin.pop(t, None)
                continue
            if value not in sindex:
                raise RetargetError(f"{where}: source joint {value!r} (for {key!r}) is not in the motion")
            pairs[t] = sindex[value]
            origin[t] = "user"
    if not pairs:
        raise RetargetError(
            f"{source_path or 'motion'}: no common joints with the target: source profile "
            f"{sprof.name if sprof else 'none'} ({len(source_names)} joints), target profile "
            f"{tprof.name if tprof else 'none'} ({len(target_names)} joints); give a joint map file (--map)"
        )
    return JointMap(
        source_names=source_names,
        target_names=target_names,
        pairs=dict(sorted(pairs.items())),
        source_profile=sprof.name if sprof else None,
        target_profile=tprof.name if tprof else None,
        source_roles=sroles,
        target_roles=troles,
        origin=origin,
    )
