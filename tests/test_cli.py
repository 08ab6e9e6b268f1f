"""The CLI skeleton: help, version, and the error contract."""

from __future__ import annotations

import subprocess
import sys

import pytest

from uscal import __version__
from uscal.cli import main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_no_command_is_one_error_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uscal: error: give a command: ") and err.count("\n") == 1


def test_unknown_command_exits_2() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2


def test_help_does_not_import_cadquery() -> None:
    code = (
        "import sys; from uscal.cli import build_parser; build_parser();"
        "assert 'cadquery' not in sys.modules, 'cadquery imported by the CLI parser'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
