"""The rule that runs pxr's own validators: every ``pxr.UsdValidation`` validator but charanim's.

charanim's rules are registered as UsdValidation validators too (:mod:`charanim_usd.checks.usd_plugin`);
this rule leaves them out, since :func:`charanim_usd.checks.validate.validate_stage` runs them as rules.
"""

from __future__ import annotations

from charanim_usd.checks.findings import Finding, Rule
from charanim_usd.checks.usd_plugin import pxr_validators

__all__ = ["RULES", "rule_usd_validators"]


def rule_usd_validators(ctx) -> list:
    """Every validator of pxr.UsdValidation's registry that applies (charanim's excepted), run on the stage.

    ``ValidationContext(validators).Validate(stage)`` runs each validator on the stage, layers and
    prims it applies to (by schema type); each ValidationError becomes a finding named after its
    validator, severity from its type (Error, Warn, Info), prim from its first site.
    """
    from pxr import UsdValidation

    validators = pxr_validators()
    ctx.validators_run = sorted(v.GetMetadata().name for v in validators)
    errors = UsdValidation.ValidationContext(validators).Validate(ctx.stage)
    severity = {
        UsdValidation.ValidationErrorType.Error: "error",
        UsdValidation.ValidationErrorType.Warn: "warning",
        UsdValidation.ValidationErrorType.Info: "info",
    }
    out = []
    for e in errors:
        if e.HasNoError():
            continue
        validator = e.GetValidator()
        name = validator.GetMetadata().name if validator else str(e.GetIdentifier()).split(".")[0]
        sites = []
        for s in e.GetSites():
            if s.IsProperty():
                sites.append(str(s.GetProperty().GetPath()))
            elif s.IsPrim():
                sites.append(str(s.GetPrim().GetPath()))
            elif s.GetLayer():
                sites.append(s.GetLayer().identifier)
        where = sites[0] if sites else "/"
        more = (
            f" (also at {', '.join(sites[1:4])}{'...' if len(sites) > 4 else ''})" if len(sites) > 1 else ""
        )
        out.append(
            Finding(
                name,
                severity.get(e.GetType(), "info"),
                where,
                f"[{e.GetName()}] {' '.join(e.GetMessage().split())}{more}",
            )
        )
    return out


RULES = [Rule("usd-validators", rule_usd_validators)]
