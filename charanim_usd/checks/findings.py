"""What validation rules report: findings, the report of one stage, and the rules themselves.

A rule is a function ``rule(ctx) -> list[Finding]`` (``ctx`` a
:class:`~charanim_usd.checks.context.RuleContext`) paired with a name in a :class:`Rule`; the rule
modules list theirs and :mod:`charanim_usd.checks.validate` runs them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["SEVERITIES", "Finding", "ValidationReport", "Rule"]

#: Severities, worst first.
SEVERITIES = ("error", "warning", "info")


@dataclass(frozen=True)
class Finding:
    """One thing a rule found.

    Attributes
    ----------
    rule : str
        The rule's name (for ``usd-validators``: the pxr validator's name).
    severity : str
        ``'error'``, ``'warning'`` or ``'info'``.
    prim : str
        The prim (or property) path concerned; ``'/'`` for the stage; for a layer-level problem, the
        layer's identifier.
    message : str
    """

    rule: str
    severity: str
    prim: str
    message: str

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {self.severity!r}")

    def to_dict(self) -> dict:
        return {"rule": self.rule, "severity": self.severity, "prim": self.prim, "message": self.message}


@dataclass
class ValidationReport:
    """Findings of :func:`validate_stage` on one stage.

    Attributes
    ----------
    path : str
        The stage's root layer (file path, or identifier of an in-memory stage).
    findings : list of Finding
    rules_run : list of str
        Names of the rules run, in order.
    validators_run : list of str
        Names of the ``pxr.UsdValidation`` validators run by ``usd-validators`` (empty if not run).
    """

    path: str
    findings: list = field(default_factory=list)
    rules_run: list = field(default_factory=list)
    validators_run: list = field(default_factory=list)

    def count(self, severity: str) -> int:
        """Number of findings of a severity."""
        return sum(1 for f in self.findings if f.severity == severity)

    @property
    def errors(self) -> list:
        return [f for f in self.findings if f.severity == "error"]

    @property
    def warnings(self) -> list:
        return [f for f in self.findings if f.severity == "warning"]

    def ok(self, strict: bool = False) -> bool:
        """No error (and, when ``strict``, no warning)."""
        return not self.errors and not (strict and self.warnings)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "rules_run": list(self.rules_run),
            "validators_run": list(self.validators_run),
            "errors": self.count("error"),
            "warnings": self.count("warning"),
            "infos": self.count("info"),
            "findings": [f.to_dict() for f in self.findings],
        }

    def format(self, min_severity: str = "info") -> str:
        """Human-readable text: a header line, then one line per finding down to ``min_severity``."""
        keep = SEVERITIES[: SEVERITIES.index(min_severity) + 1]
        lines = [
            f"{self.path}: {self.count('error')} error(s), {self.count('warning')} warning(s), "
            f"{self.count('info')} info ({len(self.rules_run)} rules"
            + (f", {len(self.validators_run)} USD validators)" if self.validators_run else ")")
        ]
        order = {s: i for i, s in enumerate(SEVERITIES)}
        for f in sorted(self.findings, key=lambda f: order[f.severity]):
            if f.severity in keep:
                lines.append(f"  {f.severity:<7} {f.rule}  {f.prim}: {f.message}")
        return "\n".join(lines)


@dataclass(frozen=True)
class Rule:
    """A named check: ``func(ctx) -> list[Finding]``; its doc is the function's docstring."""

    name: str
    func: object

    @property
    def doc(self) -> str:
        return " ".join((self.func.__doc__ or "").strip().split("\n\n")[0].split())
