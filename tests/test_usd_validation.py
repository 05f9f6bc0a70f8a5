"""charanim's rules as pxr.UsdValidation validators, run by plain UsdValidation clients.

A stage is broken on purpose three ways (correspondences that do not increase cyclically, skin
weights summing to 2, a missing image asset); fresh Python processes that only use
``pxr.UsdValidation`` must get charanim's errors back with the prims named, and the same findings
``validate_stage`` reports.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from pxr import Sdf, Vt
from test_validate import _edit, _set_weights, build_good

from charanim_usd.checks.usd_plugin import (
    KEYWORD,
    PLUGIN_NAME,
    is_charanim_validator,
    plugin_info,
    plugin_path,
    validator_name,
)
from charanim_usd.checks.validate import RULES, validate_stage
from charanim_usd.schemas import plugin_path as schemas_plugin_path

CORRESPONDENCES = "/Char/CharanimFit/Correspondences"
BODY = "/Char/Body"
IMAGE_ATTR = "/Char/CharanimFit/Contour.charanim:image"

# Run by a fresh interpreter: plain pxr.UsdValidation code. Prints one JSON document.
CLIENT = """
import json, sys
from pxr import Usd, UsdValidation

def sites(e):
    out = []
    for s in e.GetSites():
        if s.IsProperty():
            out.append(str(s.GetProperty().GetPath()))
        elif s.IsPrim():
            out.append(str(s.GetPrim().GetPath()))
        elif s.GetLayer():
            out.append(s.GetLayer().identifier)
    return out

def rows(errors):
    return [
        [e.GetValidator().GetMetadata().name, e.GetName(), str(e.GetType()).rsplit(".", 1)[-1], sites(e),
         e.GetMessage()]
        for e in errors if not e.HasNoError()
    ]

mode = sys.argv[2]
registry = UsdValidation.ValidationRegistry()
if mode == "register":  # the registry built (every plugin validator loaded) before charanim_usd registers
    registry.GetOrLoadAllValidators()
    assert not [m for m in registry.GetAllValidatorMetadata() if str(m.name).startswith("charanim_usd:")]
    import charanim_usd  # registers the validators with the metadata of plugInfo.json
    assert [m for m in registry.GetAllValidatorMetadata() if str(m.name).startswith("charanim_usd:")]
    charanim_usd.checks.usd_plugin.register()  # idempotent
declared = sorted(str(m.name) for m in registry.GetValidatorMetadataForKeyword("charanim"))
imported_before = "charanim_usd" in sys.modules
stage = Usd.Stage.Open(sys.argv[1])
by_keyword = UsdValidation.ValidationContext(keywords=["charanim"]).Validate(stage)
by_name = UsdValidation.ValidationContext(
    registry.GetOrLoadValidatorsByName(["charanim_usd:SkinWeights"])
).Validate(stage)
print(json.dumps({
    "declared": declared,
    "imported_before": imported_before,
    "imported_after": "charanim_usd" in sys.modules,
    "by_keyword": rows(by_keyword),
    "by_name": rows(by_name),
}))
"""


def _broken(tmp_path):
    def bad(stage):
        corr = stage.GetPrimAtPath(CORRESPONDENCES)
        corr.GetAttribute("charanim:silhouettePositions").Set(Vt.IntArray([0, 6, 3, 9]))
        _set_weights(stage, lambda w: w.__imul__(2.0))
        contour = stage.GetPrimAtPath("/Char/CharanimFit/Contour")
        contour.GetAttribute("charanim:image").Set(Sdf.AssetPath("./missing.png"))

    return _edit(build_good(tmp_path), bad)


def _client(stage_path, plugin_folder, mode="plain") -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PXR_")}
    env["PXR_PLUGINPATH_NAME"] = str(plugin_folder)
    args = [sys.executable, "-W", "error", "-c", CLIENT, str(stage_path), mode]
    out = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _expected(stage_path) -> list:
    """What ``validate_stage`` finds with charanim's rules, as the client's rows."""
    kinds = {"error": "Error", "warning": "Warn", "info": "Info"}
    ours = {r.name for r in RULES} - {"usd-validators"}
    report = validate_stage(stage_path)
    return sorted(
        [validator_name(f.rule), f.rule, kinds[f.severity], [f.prim], f.message]
        for f in report.findings
        if f.rule in ours
    )


def test_plugin_info_json_matches_the_rules():
    on_disk = json.loads((plugin_path() / "plugInfo.json").read_text(encoding="utf-8"))
    assert on_disk == plugin_info(RULES)
    validators = on_disk["Plugins"][0]["Info"]["Validators"]
    assert on_disk["Plugins"][0]["Name"] == PLUGIN_NAME and validators["keywords"] == [KEYWORD]
    names = sorted(f"{PLUGIN_NAME}:{k}" for k in validators if k != "keywords")
    assert names == sorted(validator_name(r.name) for r in RULES if r.name != "usd-validators")
    assert len(set(names)) == len(RULES) - 1


def test_plugin_path_alone_lets_a_client_that_never_imports_charanim_run_its_validators(tmp_path):
    broken = _broken(tmp_path)
    got = _client(broken, plugin_path())
    assert got["declared"] == sorted(validator_name(r.name) for r in RULES if r.name != "usd-validators")
    assert not got["imported_before"], "the metadata must come from plugInfo.json alone"
    assert got["imported_after"], "Plug loads the python plugin (import charanim_usd) on first use"
    rows = sorted(got["by_keyword"])
    wanted = {
        ("charanim_usd:Correspondences", "charanim-correspondences", "Error", CORRESPONDENCES),
        ("charanim_usd:SkinWeights", "skin-weights", "Error", BODY),
        ("charanim_usd:AssetPaths", "asset-paths", "Error", IMAGE_ATTR),
    }
    assert wanted <= {(r[0], r[1], r[2], r[3][0]) for r in rows}
    assert any("cyclic" in r[4] or "increas" in r[4] for r in rows if r[1] == "charanim-correspondences")
    assert any("missing.png" in r[4] for r in rows if r[1] == "asset-paths")
    assert rows == _expected(broken)
    (by_name,) = got["by_name"]
    assert by_name[:4] == ["charanim_usd:SkinWeights", "skin-weights", "Error", [BODY]]
    assert "sum" in by_name[4]


def test_register_in_a_process_that_imports_charanim(tmp_path):
    """Importing charanim_usd adds no validator; register() adds them, explicitly here.

    Only the schemas' folder is on the plugin path and the registry is built first: it never reads
    the validators' plugInfo.json, so register() gives the metadata itself.
    """
    broken = _broken(tmp_path)
    got = _client(broken, schemas_plugin_path(), mode="register")
    assert got["imported_before"]
    assert got["declared"] == sorted(validator_name(r.name) for r in RULES if r.name != "usd-validators")
    assert sorted(got["by_keyword"]) == _expected(broken)
    assert [r[:4] for r in got["by_name"]] == [["charanim_usd:SkinWeights", "skin-weights", "Error", [BODY]]]


def test_validate_stage_does_not_run_charanim_validators_twice(tmp_path):
    report = validate_stage(_broken(tmp_path))
    assert report.validators_run and not any(is_charanim_validator(v) for v in report.validators_run)
    assert not any(is_charanim_validator(f.rule) for f in report.findings)
    weights = [f for f in report.findings if f.rule == "skin-weights"]
    assert len(weights) == 1 and weights[0].prim == BODY
