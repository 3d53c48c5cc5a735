"""The command line's basic promises: version, help, error format."""

from __future__ import annotations

import subprocess
import sys

import pytest

import rgbnwarp
from rgbnwarp.apps.cli import main


def test_version_flag(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert capsys.readouterr().out.strip() == f"rgbnwarp {rgbnwarp.__version__}"


def test_help_lists_conventions(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "usage: rgbnwarp" in out
    assert "OpenGL frame" in out


@pytest.mark.subprocess
def test_module_entry_point_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "rgbnwarp", "--version"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("rgbnwarp ")


@pytest.mark.subprocess
def test_unknown_command_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "rgbnwarp", "no-such-command"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
