"""Rules on what every reader of a stage relies on: its units, mesh topology, finite numbers.

A stage whose upAxis is neither Y nor Z, whose metersPerUnit is not a positive number, whose mesh
indexes points it does not have or whose face counts do not add up, or that holds NaN or infinite
coordinates, breaks renderers and UsdSkel in ways that surface far from the cause; these rules name
the prim and the value.
"""

from __future__ import annotations

import math

import numpy as np

from charanim_usd.checks.findings import Finding, Rule

__all__ = ["RULES", "rule_stage_units", "rule_mesh_topology", "rule_finite_values"]

#: attributes whose values must be finite numbers, wherever they are authored
_FLOAT_TYPES = ("float", "double", "half", "point", "vector", "normal", "color", "matrix", "quat", "texCoord")


def rule_stage_units(ctx) -> list:
    """The stage's upAxis is Y or Z and its metersPerUnit a positive finite number (when authored)."""
    from pxr import UsdGeom

    out = []
    up = str(UsdGeom.GetStageUpAxis(ctx.stage))
    if up not in ("Y", "Z"):
        out.append(Finding("stage-units", "error", "/", f"upAxis is {up[:20]!r}; USD allows only Y or Z"))
    mpu = float(UsdGeom.GetStageMetersPerUnit(ctx.stage))
    if not (math.isfinite(mpu) and mpu > 0):
        out.append(
            Finding("stage-units", "error", "/", f"metersPerUnit is {mpu:g}; it must be a positive number")
        )
    return out


def rule_mesh_topology(ctx) -> list:
    """Every Mesh's faceVertexCounts are >= 3 and add up to len(faceVertexIndices), and every index
    is a point of the mesh (0 <= index < len(points))."""
    from pxr import UsdGeom

    out = []
    for prim in ctx.prims:
        if not prim.IsA(UsdGeom.Mesh):
            continue
        where = str(prim.GetPath())
        counts = np.asarray(ctx.get(prim, "faceVertexCounts", []) or [], dtype=np.int64)
        indices = np.asarray(ctx.get(prim, "faceVertexIndices", []) or [], dtype=np.int64)
        n_points = len(ctx.get(prim, "points", []) or [])
        if len(counts) and counts.min() < 3:
            k = int(np.argmin(counts))
            out.append(
                Finding("mesh-topology", "error", where, f"face {k} has {counts[k]} vertices (at least 3)")
            )
        if int(counts.sum()) != len(indices):
            out.append(
                Finding(
                    "mesh-topology",
                    "error",
                    where,
                    f"faceVertexCounts add up to {int(counts.sum())} but faceVertexIndices has {len(indices)} entries",
                )
            )
        if len(indices):
            bad = np.flatnonzero((indices < 0) | (indices >= n_points))
            if len(bad):
                k = int(bad[0])
                out.append(
                    Finding(
                        "mesh-topology",
                        "error",
                        where,
                        f"{len(bad)} faceVertexIndices out of range [0, {n_points}) (entry {k}: {indices[k]})",
                    )
                )
    return out


def _non_finite(value) -> int | None:
    """Index of the first non-finite number of an attribute value, or None."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if arr.size == 0:
        return None
    rows = arr.reshape(len(arr), -1) if arr.ndim else arr.reshape(1, 1)
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
    return int(bad[0]) if len(bad) else None


def rule_finite_values(ctx) -> list:
    """Every authored floating-point attribute (points, normals, extents, transforms, weights,
    primvars...) holds finite numbers at the earliest time."""
    out = []
    for prim in ctx.prims:
        for attr in prim.GetAttributes():
            if not attr.HasAuthoredValue():
                continue
            type_name = str(attr.GetTypeName().scalarType)
            if not type_name.lower().startswith(_FLOAT_TYPES):
                continue
            value = attr.Get(ctx.earliest)
            if value is None:
                continue
            k = _non_finite(value if attr.GetTypeName().isArray else [value])
            if k is not None:
                where = f"element {k}" if attr.GetTypeName().isArray else "its value"
                out.append(
                    Finding(
                        "finite-values",
                        "error",
                        str(attr.GetPath()),
                        f"{attr.GetName()} holds a NaN or infinite number ({where})",
                    )
                )
    return out


RULES = [
    Rule("stage-units", rule_stage_units),
    Rule("mesh-topology", rule_mesh_topology),
    Rule("finite-values", rule_finite_values),
]
