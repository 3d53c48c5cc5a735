"""The command line's basic promises: version, help, error format."""

from __future__ import annotations

import subprocess
import sys

import pytest

import rgbnwarp
from rgbnwarp.cli import main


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


def test_first_run_compilation_is_announced_only_without_a_cache(tmp_path, monkeypatch, capsys):
    from rgbnwarp import cli

    monkeypatch.setattr(cli, "__file__", str(tmp_path / "cli.py"))
    cli._announce_first_compilation()
    assert "compiling the per-pixel kernels" in capsys.readouterr().err
    for stage in ("field", "transport"):
        (tmp_path / stage / "__pycache__").mkdir(parents=True)
        (tmp_path / stage / "__pycache__" / "_kernels.k-1.py311.nbi").write_bytes(b"")
    cli._announce_first_compilation()
    assert "compiling the per-pixel kernels" in capsys.readouterr().err  # light's still missing
    (tmp_path / "light" / "__pycache__").mkdir(parents=True)
    (tmp_path / "light" / "__pycache__" / "_kernels.k-1.py311.nbi").write_bytes(b"")
    cli._announce_first_compilation()
    assert capsys.readouterr().err == ""
