"""The codeless schemas: committed files match usdGenSchema, registration on import and via PXR_PLUGINPATH_NAME."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import charanim_usd
from charanim_usd.schemas import SCHEMA_TYPES, plugin_path
from charanim_usd.schemas.generate import GENERATED, generate


def test_committed_files_are_what_usdgenschema_produces(tmp_path):
    pytest.importorskip("jinja2")
    generate(tmp_path)
    for name in GENERATED:
        committed = (plugin_path() / name).read_text()
        regenerated = (tmp_path / name).read_text()
        assert committed == regenerated, (
            f"{name} differs from usdGenSchema's output: run python -m charanim_usd.schemas.generate"
        )


def test_types_known_after_import():
    from pxr import Usd

    registry = Usd.SchemaRegistry()
    for name in ("CharanimContour", "CharanimSilhouette", "CharanimCorrespondences"):
        definition = registry.FindConcretePrimDefinition(name)
        assert definition is not None, name
        props = [p for p in definition.GetPropertyNames() if p.startswith("charanim:")]
        assert props, f"{name} has no charanim: properties"
        for prop in props:
            doc = definition.GetPropertyDefinition(prop).GetDocumentation()
            assert doc.strip(), f"{name}.{prop} has no doc string"
    fit = registry.FindAppliedAPIPrimDefinition("CharanimFitAPI")
    assert fit is not None
    assert {"charanim:fit:silhouetteIoU", "charanim:fit:thicknessRatios"} <= set(fit.GetPropertyNames())


def test_contour_and_silhouette_are_basis_curves():
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    for name in ("CharanimContour", "CharanimSilhouette"):
        prim = stage.DefinePrim(f"/{name}", name)
        assert prim.IsA(UsdGeom.BasisCurves)
        assert prim.IsA(UsdGeom.Imageable)
    corr = stage.DefinePrim("/Corr", "CharanimCorrespondences")
    assert corr.HasRelationship("charanim:contour") and corr.HasRelationship("charanim:silhouette")
    root = stage.DefinePrim("/Root", "SkelRoot")
    assert root.ApplyAPI("CharanimFitAPI")
    assert root.HasAPI("CharanimFitAPI")
    assert root.GetAttribute("charanim:fit:silhouetteIoU").IsValid()


def _run_python(code: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PXR_")}
    return env


def test_plugin_path_alone_teaches_a_fresh_process_the_types():
    """A process that never imports charanim_usd knows the types from PXR_PLUGINPATH_NAME only."""
    out = subprocess.run(
        [sys.executable, "-m", "charanim_usd", "plugin-path"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    folder = out.stdout.strip()
    assert os.path.isfile(os.path.join(folder, "plugInfo.json"))
    code = (
        "import sys\n"
        "from pxr import Usd\n"
        "assert 'charanim_usd' not in sys.modules\n"
        "r = Usd.SchemaRegistry()\n"
        f"names = {list(SCHEMA_TYPES)!r}\n"
        "found = [n for n in names[:3] if r.FindConcretePrimDefinition(n)]\n"
        "found += [n for n in names[3:] if r.FindAppliedAPIPrimDefinition(n)]\n"
        "print(','.join(found))\n"
    )
    env = _clean_env()
    without = _run_python(code, env)
    assert without.returncode == 0, without.stderr
    assert without.stdout.strip() == "", "types must not be known without the plugin path"
    env["PXR_PLUGINPATH_NAME"] = folder
    with_path = _run_python(code, env)
    assert with_path.returncode == 0, with_path.stderr
    assert with_path.stdout.strip().split(",") == list(SCHEMA_TYPES)


def test_registry_built_too_early_gives_a_clear_error():
    code = (
        "from pxr import Usd\n"
        "Usd.SchemaRegistry().FindConcretePrimDefinition('Mesh')\n"
        "try:\n"
        "    import charanim_usd\n"
        "except Exception as exc:\n"
        "    from charanim_usd.errors import CharanimError\n"
        "    print(type(exc).__name__, isinstance(exc, CharanimError))\n"
        "    print(exc)\n"
    )
    out = _run_python(code, _clean_env())
    assert out.returncode == 0, out.stderr
    first, message = out.stdout.split("\n", 1)
    assert first == "SchemaRegistrationError True"
    assert "PXR_PLUGINPATH_NAME" in message and str(plugin_path()) in message


def test_register_is_idempotent():
    """Registering again (as a second import path would) adds no second plugin and keeps every type."""
    from pxr import Plug, Usd

    charanim_usd.schemas.register()
    charanim_usd.schemas.register()
    plugins = [p for p in Plug.Registry().GetAllPlugins() if p.name == "charanim"]
    assert len(plugins) == 1
    assert os.path.realpath(plugins[0].path) == os.path.realpath(str(plugin_path()))
    registry = Usd.SchemaRegistry()
    for name in SCHEMA_TYPES[:3]:
        assert registry.FindConcretePrimDefinition(name) is not None
    assert registry.FindAppliedAPIPrimDefinition(SCHEMA_TYPES[3]) is not None


def test_token_constants_match_the_generated_schema():
    """Every property of the generated schema has a token constant, and every constant names one."""
    from pxr import Sdf

    from charanim_usd.schemas import tokens

    layer = Sdf.Layer.FindOrOpen(str(plugin_path() / "generatedSchema.usda"))
    names = set()
    types = set()
    for prim in layer.rootPrims:
        if prim.name in ("GLOBAL",):
            continue
        types.add(prim.name)
        names.update(prop.name for prop in prim.properties if prop.name.startswith("charanim:"))
    assert types == set(tokens.SCHEMA_TYPES)
    assert names == set(tokens.PROPERTY_NAMES)
    mask_source = layer.GetAttributeAtPath(f"/{tokens.CONTOUR}.{tokens.MASK_SOURCE}")
    assert tuple(mask_source.allowedTokens) == tokens.MASK_SOURCES
