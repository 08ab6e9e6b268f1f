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


def test_the_installed_version_is_the_one_in_the_package() -> None:
    from importlib.metadata import version

    assert version("uscal") == __version__  # pyproject.toml reads uscal.__version__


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
        "import sys; from uscal.cli import build_parser; build_parser(['--help']);"
        "assert 'cadquery' not in sys.modules, 'cadquery imported by the CLI parser'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_help_imports_no_numerical_library() -> None:
    # `uscal --help` stays at the interpreter's own start-up: no numpy, scipy or cv2
    code = (
        "import sys; from uscal.cli import build_parser; build_parser(['--help']);"
        "heavy = sorted({'numpy', 'scipy', 'cv2', 'pandas', 'matplotlib'} & set(sys.modules));"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _patched_info(monkeypatch, body) -> None:
    import uscal._commands.info as info

    monkeypatch.setattr(info, "run", body)


def test_a_failed_run_prints_only_its_error_line(monkeypatch, capsys, tmp_path) -> None:
    import logging
    import warnings

    from uscal._errors import InputError

    def warns_then_fails(args):
        print("a result line")
        logging.getLogger("uscal.test").warning("a warning")
        warnings.warn("a python warning", UserWarning, stacklevel=1)
        raise InputError("the error")

    _patched_info(monkeypatch, warns_then_fails)
    assert main(["info", str(tmp_path / "x.igs.mha")]) == 2
    captured = capsys.readouterr()
    assert (captured.out, captured.err) == ("", "uscal: error: the error\n")


def test_a_successful_run_prints_its_warnings_after_its_output(monkeypatch, capsys, tmp_path):
    import logging
    import warnings

    def warns(args):
        logging.getLogger("uscal.test").warning("a warning")
        print("a result line")
        return 0

    _patched_info(monkeypatch, warns)
    assert main(["info", str(tmp_path / "x.igs.mha")]) == 0
    captured = capsys.readouterr()
    assert captured.out == "a result line\n"
    assert captured.err == "uscal: a warning\n"

    def python_warning(args):
        warnings.warn("careful", UserWarning, stacklevel=1)
        return 0

    _patched_info(monkeypatch, python_warning)
    with pytest.warns(UserWarning, match="careful"):
        assert main(["info", str(tmp_path / "x.igs.mha")]) == 0


def test_verbose_streams_the_log(monkeypatch, capsys, tmp_path) -> None:
    import logging

    from uscal._errors import InputError

    def logs_then_fails(args):
        logging.getLogger("uscal.test").info("step one")
        raise InputError("the error")

    _patched_info(monkeypatch, logs_then_fails)
    assert main(["-v", "info", str(tmp_path / "x.igs.mha")]) == 2
    assert capsys.readouterr().err == "uscal: step one\nuscal: error: the error\n"
