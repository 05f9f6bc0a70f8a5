"""Which source joint drives each target joint: roles from names and shape, user map files (no pxr).

Each skeleton's joints get roles (:func:`assign_roles`) in three passes, each filling only the roles
and joints the previous ones left:

1. ``profile``: the built-in naming convention matching the most names (:mod:`charanim_usd.anim.profiles`),
   unless the words of the names give more joints a role (a profile that matches a few generic
   names such as ``Spine1`` is then not the skeleton's convention, and is not used);
2. ``names``: the words of the names, any convention (:mod:`charanim_usd.anim.names`);
3. ``structure``: the skeleton's shape in a standing pose, when given
   (:mod:`charanim_usd.anim.structure`).

Target and source joints of the same role are paired, then a user map (a JSON or YAML file,
:func:`read_map_file`) overrides and extends the pairs (:func:`build_joint_map`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from charanim_usd.anim.names import roles_from_names
from charanim_usd.anim.profiles import detect_profile, name_candidates
from charanim_usd.anim.structure import roles_from_structure
from charanim_usd.errors import RetargetError

__all__ = ["JointMap", "read_map_file", "build_joint_map", "assign_roles"]


def assign_roles(names, parents=None, positions=None, ends=()):
    """Roles of a skeleton's joints by profile, then by the words of the names, then by shape.

    Parameters
    ----------
    names : sequence of str, length J
    parents : sequence of int, length J, optional
        Parent indices (parents precede children); needed for the ``structure`` pass.
    positions : ndarray, shape (J, 3), optional
        Joint positions of a standing pose; needed for the ``structure`` pass.
    ends : collection of int
        Leaf joints that are End Sites in all but name, for the ``structure`` pass
        (:func:`~charanim_usd.anim.structure.roles_from_structure`).

    Returns
    -------
    profile : Profile or None
        The detected profile.
    roles : dict of int to str
        Joint index -> role.
    how : dict of int to str
        Joint index -> ``"profile"``, ``"names"`` or ``"structure"``: the pass that gave its role.
    """
    names = [str(n) for n in names]
    profile, roles = detect_profile(names)
    words = roles_from_names(names, parents)
    passes = [("names", lambda: words)]
    if len(words) > len(roles):  # a profile matching a few names is not the skeleton's convention
        profile, roles = None, {}
    roles = dict(roles)
    how = {i: "profile" for i in roles}
    if parents is not None and positions is not None and len(names) == len(positions):
        passes.append(("structure", lambda: roles_from_structure(parents, positions, ends)))
    for label, compute in passes:
        taken = set(roles.values())
        for i, role in sorted(compute().items()):
            if i not in roles and role not in taken:
                roles[i] = role
                how[i] = label
                taken.add(role)
    return profile, roles, how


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
        Target joint index -> ``"user"`` (from the map file), else how the pair's roles were found:
        ``"structure"`` when either joint's role came from the skeleton's shape, else ``"names"``
        (a profile or the words of the names).
    source_how, target_how : dict of int to str
        Joint index -> ``"profile"``, ``"names"`` or ``"structure"`` (:func:`assign_roles`).
    """

    source_names: list
    target_names: list
    pairs: dict
    source_profile: str | None = None
    target_profile: str | None = None
    source_roles: dict = field(default_factory=dict)
    target_roles: dict = field(default_factory=dict)
    origin: dict = field(default_factory=dict)
    source_how: dict = field(default_factory=dict)
    target_how: dict = field(default_factory=dict)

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
            "origin": {self.target_names[t]: self.origin.get(t, "names") for t in sorted(self.pairs)},
            "by": {
                self.target_names[t]: {
                    "target": self.target_how.get(t),
                    "source": self.source_how.get(s),
                }
                for t, s in sorted(self.pairs.items())
            },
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
    source_names,
    target_names,
    user_map=None,
    target_paths=None,
    map_path=None,
    source_path=None,
    source_skeleton=None,
    target_skeleton=None,
) -> JointMap:
    """Map target joints to source joints through their roles (:func:`assign_roles`), then apply a user map.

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
    source_skeleton, target_skeleton : tuple (parents (J,), positions (J, 3)[, ends]), optional
        Hierarchy and a standing pose of each skeleton, and optionally the leaf joints that are End
        Sites in all but name, for the ``structure`` pass.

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
    sprof, sroles, show = assign_roles(source_names, *(source_skeleton or (None, None)))
    tprof, troles, thow = assign_roles(target_names, *(target_skeleton or (None, None)))
    by_role = {}
    for i, role in sroles.items():
        by_role.setdefault(role, i)
    pairs = {t: by_role[role] for t, role in troles.items() if role in by_role}
    origin = {
        t: "structure" if "structure" in (thow.get(t), show.get(s)) else "names" for t, s in pairs.items()
    }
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
        source_how=show,
        target_how=thow,
    )
