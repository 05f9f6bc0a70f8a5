"""The asset-path rule: every asset path a stage uses resolves."""

from __future__ import annotations

from charanim_usd.checks.findings import Finding, Rule

__all__ = ["RULES", "rule_asset_paths"]


def _resolves(layer, asset_path: str) -> bool:
    from pxr import Ar, Sdf

    if not asset_path:
        return True
    anchored = Sdf.ComputeAssetPathRelativeToLayer(layer, asset_path) if layer is not None else asset_path
    return bool(str(Ar.GetResolver().Resolve(anchored)))


def _authoring_layer(attr, time=None):
    for spec in attr.GetPropertyStack(_time_code(time)):
        if spec.HasDefaultValue() or spec.layer.GetNumTimeSamplesForPath(spec.path):
            return spec.layer
    return None


def _time_code(time):
    from pxr import Usd

    return Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)


def _prim_spec_paths(layer) -> list:
    """Paths of the prim specs of a layer (``Sdf.Layer.Traverse`` order)."""
    from pxr import Sdf

    paths = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: paths.append(p) if p.IsPrimPath() else None)
    return paths


def rule_asset_paths(ctx) -> list:
    """Every asset path resolves: asset attributes, sublayers, references and payloads.

    Asset / asset[] attribute values (default and every time sample) are resolved as USD does,
    anchored to the layer that authors them; a value USD leaves unresolved is tried again with
    ``Sdf.ComputeAssetPathRelativeToLayer`` + ``Ar.GetResolver().Resolve``. Sublayers, references
    and payloads of every layer the stage uses resolve relative to that layer. UDIM paths
    (``<UDIM>``) are not checked (info).
    """
    from pxr import Ar, Sdf

    out = []
    name = "asset-paths"
    binder = Ar.ResolverContextBinder(ctx.stage.GetPathResolverContext())
    try:
        asset_types = (Sdf.ValueTypeNames.Asset, Sdf.ValueTypeNames.AssetArray)
        for prim in ctx.prims:
            for attr in prim.GetAttributes():
                if attr.GetTypeName() not in asset_types or not attr.HasAuthoredValue():
                    continue
                times = [None] + list(attr.GetTimeSamples())
                seen = set()
                for t in times:
                    value = attr.Get() if t is None else attr.Get(t)
                    if value is None:
                        continue
                    values = [value] if isinstance(value, Sdf.AssetPath) else list(value)
                    for v in values:
                        raw = v.path
                        if not raw or raw in seen or v.resolvedPath:
                            continue
                        seen.add(raw)
                        if "<UDIM>" in raw:
                            out.append(
                                Finding(name, "info", str(attr.GetPath()), f"UDIM path @{raw}@ not checked")
                            )
                            continue
                        if _resolves(_authoring_layer(attr, t), raw):
                            continue
                        when = "" if t is None else f" at time {t:g}"
                        out.append(
                            Finding(
                                name,
                                "error",
                                str(attr.GetPath()),
                                f"asset path @{raw}@{when} does not resolve",
                            )
                        )
        for layer in ctx.stage.GetUsedLayers():
            if layer.anonymous and not layer.subLayerPaths and not layer.rootPrims:
                continue
            for sub in layer.subLayerPaths:
                if not _resolves(layer, sub):
                    out.append(
                        Finding(
                            name,
                            "error",
                            layer.identifier,
                            f"sublayer @{sub}@ does not resolve (relative to {layer.identifier})",
                        )
                    )
            for path in _prim_spec_paths(layer):
                spec = layer.GetPrimAtPath(path)
                if spec is None:
                    continue
                for kind, listop in (("reference", spec.referenceList), ("payload", spec.payloadList)):
                    items = set()
                    for attr in ("explicitItems", "prependedItems", "appendedItems", "addedItems"):
                        items.update(getattr(listop, attr))
                    for item in items:
                        if item.assetPath and not _resolves(layer, item.assetPath):
                            out.append(
                                Finding(
                                    name,
                                    "error",
                                    str(path),
                                    f"{kind} @{item.assetPath}@ does not resolve (in {layer.identifier})",
                                )
                            )
    finally:
        del binder
    return out


RULES = [Rule("asset-paths", rule_asset_paths)]
