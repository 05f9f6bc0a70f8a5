"""The command line: in-process calls, one subprocess, errors as one line and exit code 1."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from charanim_usd.cli import COMMANDS, build_parser, main


def test_every_subcommand_has_help_with_an_example(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert len(sub.choices) == len(COMMANDS)
    for name, p in sub.choices.items():
        assert p.epilog and "example" in p.epilog, f"charanim {name} --help has no example"
        assert main([name, "--help"]) == 0
    capsys.readouterr()


def test_info_on_real_rig_json(realdata, capsys):
    assert main(["info", "--json", str(realdata / "rigs" / "CesiumMan.usdz")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["upAxis"] == "Y"
    (root,) = info["skelRoots"]
    assert root["skeletons"][0]["joints"] == 19
    assert root["skeletons"][0]["animationSource"] == "/CesiumMan/Animations/skelAnim_0"
    (mesh,) = root["skinnedMeshes"]
    assert (mesh["points"], mesh["influencesPerPoint"]) == (3273, 4)
    assert info["timeRange"]["timeCodesPerSecond"] == 24


def test_info_text_lists_charanim_prims(tmp_path, capsys):
    from pxr import Usd

    path = tmp_path / "s.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.DefinePrim("/C", "CharanimContour")
    stage.DefinePrim("/R", "SkelRoot").ApplyAPI("CharanimFitAPI")
    stage.Save()
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "CharanimContour /C" in out and "CharanimFitAPI /R" in out


@pytest.mark.parametrize("args", [["info", "/no/such/file.usda"], ["info", __file__]])
def test_errors_are_one_line_and_exit_1(args, capsys):
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("charanim: error: ")
    assert "Traceback" not in err


def test_usage_error_is_exit_2(capsys):
    assert main(["no-such-command"]) == 2
    capsys.readouterr()


def test_subprocess_console_entry_and_module(realdata):
    """``python -m charanim_usd`` behaves as the console script, exit codes included."""
    ok = subprocess.run(
        [sys.executable, "-m", "charanim_usd", "info", str(realdata / "rigs" / "RiggedSimple.usdz")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert "2 joints" in ok.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "charanim_usd", "info", str(realdata / "README.md")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1
    assert bad.stderr.strip().count("\n") == 0 and "README.md: not a USD file" in bad.stderr


def test_public_names_resolve():
    import charanim_usd

    for name in charanim_usd.__all__:
        assert getattr(charanim_usd, name) is not None, name
    assert callable(charanim_usd.fit_character) and callable(charanim_usd.run_pipeline)


@pytest.mark.parametrize(
    ("flags", "shown"),
    [
        ({}, ["charanim: step", "charanim: warning: odd"]),
        ({"quiet": True}, []),
        ({"verbose": True}, ["charanim: debug: detail", "charanim: step", "charanim: warning: odd"]),
    ],
)
def test_log_lines_on_stderr(flags, shown, capsys):
    """Progress (INFO) reads ``charanim: ...``; other levels name themselves, as the error line does."""
    import argparse
    import logging

    from charanim_usd.cli import _restore_logging, _setup_logging

    saved = _setup_logging(argparse.Namespace(**flags))
    try:
        log = logging.getLogger("charanim_usd.layers.run")
        log.debug("detail")
        log.info("step")
        log.warning("odd")
    finally:
        _restore_logging(saved)
    assert capsys.readouterr().err.splitlines() == shown
