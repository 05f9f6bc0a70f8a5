"""JUnit XML of validation reports, for CI systems that show test results.

One testsuite per stage, one testcase per rule (and per pxr validator run by ``usd-validators``), one
``failure`` element per error finding, and per warning when strict; the ``failures`` attribute counts
those elements. A stage that could not be opened is a testsuite with one ``open`` testcase holding an
``error`` element.
"""

from __future__ import annotations

__all__ = ["junit_xml"]


def junit_xml(reports, unopened, strict: bool) -> str:
    """JUnit XML text: one testsuite per stage, one testcase per rule (and per pxr validator).

    Parameters
    ----------
    reports : list of ValidationReport
    unopened : list of (str, str)
        (stage path, reason) of stages that could not be opened: a testsuite with one ``open``
        testcase holding an ``error`` element.
    strict : bool
        Warnings become ``failure`` elements too.
    """
    import xml.etree.ElementTree as ET

    root = ET.Element("testsuites", name="charanim validate")
    failing = ("error", "warning") if strict else ("error",)
    total_tests = total_failures = total_errors = 0
    for report in reports:
        cases = []
        for rule in report.rules_run:
            if rule == "usd-validators":
                cases.extend((v, "usd-validators") for v in report.validators_run)
            else:
                cases.append((rule, "charanim"))
        names = {c[0] for c in cases}
        for f in report.findings:  # a finding whose rule is no testcase (should not happen): keep it visible
            if f.rule not in names:
                names.add(f.rule)
                cases.append((f.rule, "other"))
        suite = ET.SubElement(root, "testsuite", name=report.path)
        failures = 0
        for rule, classname in cases:
            case = ET.SubElement(suite, "testcase", name=rule, classname=classname)
            notes = []
            for f in report.findings:
                if f.rule != rule:
                    continue
                if f.severity in failing:
                    el = ET.SubElement(case, "failure", message=f"{f.prim}: {f.message}", type=f.severity)
                    el.text = f"{f.severity} {f.rule} {f.prim}: {f.message}"
                    failures += 1
                else:
                    notes.append(f"{f.severity} {f.prim}: {f.message}")
            if notes:
                ET.SubElement(case, "system-out").text = "\n".join(notes)
        suite.set("tests", str(len(cases)))
        suite.set("failures", str(failures))
        suite.set("errors", "0")
        total_tests += len(cases)
        total_failures += failures
    for path, reason in unopened:
        suite = ET.SubElement(root, "testsuite", name=path, tests="1", failures="0", errors="1")
        case = ET.SubElement(suite, "testcase", name="open", classname="charanim")
        ET.SubElement(case, "error", message=reason, type="StageReadError").text = reason
        total_tests += 1
        total_errors += 1
    root.set("tests", str(total_tests))
    root.set("failures", str(total_failures))
    root.set("errors", str(total_errors))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
