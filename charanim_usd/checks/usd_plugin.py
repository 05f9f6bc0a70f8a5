"""charanim's validation rules as ``pxr.UsdValidation`` validators, in a Python USD plugin.

``plugInfo.json`` (beside this module) declares a plugin of ``Type`` ``python`` named
``charanim_usd``: one stage validator per rule of :mod:`charanim_usd.checks.validate` but
``usd-validators`` (which runs pxr's own), named after the rule (``skin-weights`` is
``charanim_usd:SkinWeights``, see :func:`validator_name`), with the rule's doc, the keyword ``charanim`` and the rule's name as
keywords. Any UsdValidation client then runs them: ``ValidationRegistry().GetOrLoadValidatorsByName``,
``GetOrLoadAllValidators``, ``ValidationContext(keywords=["charanim"])``. Each finding of a rule
becomes one ``ValidationError`` named after the rule, of the finding's severity (error: ``Error``,
warning: ``Warn``, info: ``Info``), its site the finding's prim or property (or layer), its message
the finding's message.

Two ways a process gets the validators:

- ``PXR_PLUGINPATH_NAME`` holding :func:`plugin_path` (what ``charanim plugin-path`` prints; its
  ``plugInfo.json`` includes the schemas' one): the registry knows the validators from the start
  and, when a client first asks for one, Plug loads the plugin with ``import charanim_usd``, whose
  import registers the task functions. The client never imports charanim_usd itself;
  ``charanim_usd`` must be importable (installed, or on ``PYTHONPATH``).
- ``import charanim_usd`` in any process: the import runs :func:`register`, which registers the
  folder with Plug and the task functions with the registry (explicitly, with the metadata of
  ``plugInfo.json``, when the registry was built before the folder was registered).

From then on ``GetOrLoadAllValidators`` includes charanim's validators; code that means pxr's own
(the material layer's check of unbound materials) asks for :func:`pxr_validators`.

The task functions import the rules when they first run, so importing charanim_usd stays light.
"""

from __future__ import annotations

import json
from pathlib import Path

from charanim_usd.errors import ValidationError

__all__ = [
    "PLUGIN_NAME",
    "KEYWORD",
    "plugin_path",
    "validator_name",
    "is_charanim_validator",
    "plugin_info",
    "to_validation_errors",
    "register",
    "pxr_validators",
]

#: The plugin's name: the module Plug imports to load it, and the prefix of the validators' names.
PLUGIN_NAME = "charanim_usd"

#: The keyword every charanim validator has.
KEYWORD = "charanim"

_state = {"registered": False}


def plugin_path() -> Path:
    """The folder holding the validators' ``plugInfo.json``: a value for ``PXR_PLUGINPATH_NAME``."""
    return Path(__file__).resolve().parent


def validator_name(rule_name: str) -> str:
    """The UsdValidation name of a rule: ``skin-weights`` -> ``charanim_usd:SkinWeights``.

    The ``charanim-`` of the rules on charanim's prims is dropped (``charanim-loops-closed`` ->
    ``charanim_usd:LoopsClosed``): the plugin's name says it.
    """
    parts = rule_name.split("-")
    if parts[0] == KEYWORD and len(parts) > 1:
        parts = parts[1:]
    return f"{PLUGIN_NAME}:" + "".join(part[:1].upper() + part[1:] for part in parts)


def is_charanim_validator(name: str) -> bool:
    """Whether a UsdValidation validator name is one of charanim's."""
    return str(name).startswith(f"{PLUGIN_NAME}:")


def plugin_info(rules) -> dict:
    """The content of ``plugInfo.json`` for these rules (``usd-validators`` left out).

    Parameters
    ----------
    rules : sequence of charanim_usd.checks.findings.Rule

    Returns
    -------
    dict
        What ``plugInfo.json`` holds; ``tests/test_usd_validation.py`` checks the file against it.
    """
    validators = {"keywords": [KEYWORD]}
    for rule in rules:
        if rule.name == "usd-validators":
            continue
        short = validator_name(rule.name).split(":", 1)[1]
        validators[short] = {"doc": rule.doc, "keywords": [rule.name]}
    return {
        "Includes": ["../schemas/"],
        "Plugins": [
            {
                "Info": {"Validators": validators},
                "Name": PLUGIN_NAME,
                "Root": "..",
                "Type": "python",
            }
        ],
    }


def _declared() -> dict:
    """``{validator name: (doc, keywords)}`` as ``plugInfo.json`` declares them."""
    path = plugin_path() / "plugInfo.json"
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        validators = dict(info["Plugins"][0]["Info"]["Validators"])
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise ValidationError(f"{path}: cannot read the validators' plugInfo.json ({exc})") from None
    common = list(validators.pop("keywords", []))
    return {
        f"{PLUGIN_NAME}:{short}": (meta.get("doc", ""), common + list(meta.get("keywords", [])))
        for short, meta in validators.items()
    }


def _site(stage, where: str):
    from pxr import Sdf, UsdValidation

    if where.startswith("/"):
        return UsdValidation.ValidationErrorSite(stage, Sdf.Path(where))
    layer = Sdf.Layer.Find(where)
    if layer is not None:
        return UsdValidation.ValidationErrorSite(layer, Sdf.Path.absoluteRootPath)
    return UsdValidation.ValidationErrorSite(stage, Sdf.Path.absoluteRootPath)


def to_validation_errors(findings, stage) -> list:
    """``pxr.UsdValidation.ValidationError`` objects for findings on ``stage``."""
    from pxr import UsdValidation

    kinds = {
        "error": UsdValidation.ValidationErrorType.Error,
        "warning": UsdValidation.ValidationErrorType.Warn,
        "info": UsdValidation.ValidationErrorType.Info,
    }
    return [
        UsdValidation.ValidationError(f.rule, kinds[f.severity], [_site(stage, f.prim)], f.message)
        for f in findings
    ]


def _stage_task(rule_name: str):
    """The task function of one rule: ``(stage, time_range) -> list of ValidationError``.

    The rule sees the whole stage at its earliest time (``lbs-vs-usdskel``: the default frames and
    tolerance of ``charanim validate``), whatever the time range asked.
    """

    def task(stage, time_range=None):
        from charanim_usd.checks import validate

        (rule,) = [r for r in validate.RULES if r.name == rule_name]
        layer = stage.GetRootLayer()
        ctx = validate.RuleContext(
            stage, layer.realPath or layer.identifier, validate.DEFAULT_FRAMES, validate.LBS_TOLERANCE
        )
        return to_validation_errors(validate.run_rule(rule, ctx), stage)

    return task


def _rule_name(name: str, keywords) -> str:
    """The rule a declared validator runs: its keyword that is a rule name (not :data:`KEYWORD`)."""
    (rule_name,) = [k for k in keywords if k != KEYWORD and validator_name(k) == name]
    return rule_name


def register() -> None:
    """Register charanim's validators with ``pxr.UsdValidation`` in this process (idempotent).

    Registers :func:`plugin_path` with Plug, then each validator's task function: as a plugin
    validator when the registry knows the plugin's metadata, explicitly with the metadata of
    ``plugInfo.json`` when the registry was built before the folder was registered. From then on
    ``GetOrLoadAllValidators`` and keyword queries include charanim's validators.

    Raises
    ------
    ValidationError
        The plugin's ``plugInfo.json`` is missing or unreadable.
    """
    if _state["registered"]:
        return
    from pxr import Plug, UsdValidation

    declared = _declared()
    Plug.Registry().RegisterPlugins(str(plugin_path()))
    registry = UsdValidation.ValidationRegistry()
    known = {str(m.name) for m in registry.GetValidatorMetadataForPlugin(PLUGIN_NAME)}
    for name, (doc, keywords) in declared.items():
        if registry.HasValidator(name):
            continue
        task = _stage_task(_rule_name(name, keywords))
        if name in known:
            registry.RegisterPluginStageValidator(name, task)
        else:  # the registry was built before Plug knew the plugin
            metadata = UsdValidation.ValidatorMetadata(name=name, doc=doc, keywords=keywords)
            registry.RegisterStageValidator(metadata, task)
    _state["registered"] = True


def pxr_validators() -> list:
    """Every validator of the registry but charanim's (``GetOrLoadAllValidators`` less :func:`is_charanim_validator`).

    For code that means pxr's own validators (and those of other plugins) in a process where
    charanim's may be registered too.
    """
    from pxr import UsdValidation

    return [
        v
        for v in UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
        if not is_charanim_validator(v.GetMetadata().name)
    ]
