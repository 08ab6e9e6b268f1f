"""Classes 1, 4 and 5 of the error contract: hostile output paths at every command.

Generated from each command's declared outputs (its ``paths(args)``): every output
file is given as an existing folder, a path under a regular file, an input (also
through a symbolic link), an unwritable place and a device; every output folder
as an existing file; two outputs as the same path. And every command's work is
made to fail after it staged all its outputs: nothing may then change.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import pytest
from contract_helpers import BASE, NEEDS_A_PEER, Workspace, assert_contract, run_main, tree

from uscal._errors import InputError
from uscal._files import Paths
from uscal.cli import build_parser


def _commands() -> set[str]:
    import argparse

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_every_command_has_a_base_invocation():
    assert {key.split()[0] for key in BASE} == _commands()


def _declared(argv: list[str]) -> Paths:
    args = build_parser().parse_args(argv)
    declare = getattr(args, "paths", None)
    return declare(args) if declare is not None else Paths()


def _counts(command: str) -> tuple[int, int, int]:
    """(output files, output folders, input files) of BASE[command], from its declaration."""
    import re

    dummy = [re.sub(r"{(\w+)}", r"/nowhere/\1", arg) for arg in BASE[command]]
    declared = _declared(dummy)
    return tuple(sum(p is not None for p in group)
                 for group in (declared.files, declared.folders, declared.inputs))


FILE_HOSTILE = {  # hostile kind -> what the command needs for it to apply
    "existing-folder": (1, 0, 0), "under-a-file": (1, 0, 0), "an-input": (1, 0, 1),
    "link-to-an-input": (1, 0, 1), "unwritable": (1, 0, 0), "device": (1, 0, 0),
    "same-as-another-output": (2, 0, 0),
}
FOLDER_HOSTILE = {"existing-file": (0, 1, 0), "under-a-file": (0, 1, 0),
                  "unwritable": (0, 1, 0), "an-input": (0, 1, 1)}


def _cases(table: dict[str, tuple[int, int, int]]):
    for command in sorted(BASE):
        counts = _counts(command)
        for hostile, needs in table.items():
            if all(have >= need for have, need in zip(counts, needs, strict=True)):
                yield pytest.param(command, hostile, id=f"{command}-{hostile}")


def _replace(argv: list[str], old: str, new: str) -> list[str]:
    assert old in argv, (old, argv)
    return [new if a == old else a for a in argv]


@pytest.mark.parametrize(("command", "hostile"), list(_cases(FILE_HOSTILE)))
def test_hostile_output_file(command, hostile, work: Workspace, capsys):
    argv = work.argv(BASE[command])
    declared = _declared(argv)
    files = [str(p) for p in declared.files if p is not None]
    inputs = [str(p) for p in declared.inputs if p is not None and Path(p).exists()]
    target = files[0]
    if hostile == "existing-folder":
        Path(target).mkdir()
        (Path(target) / "inside.txt").write_text("user data", encoding="utf-8")
        new, pattern = target, "is a folder"
    elif hostile == "under-a-file":
        blocker = work.root / "out" / "blocker.txt"
        blocker.write_text("user data", encoding="utf-8")
        new, pattern = str(blocker / "x" / Path(target).name), "exists and is not a folder"
    elif hostile in ("an-input", "link-to-an-input"):
        new, pattern = inputs[0], "is also an input"
        if hostile == "link-to-an-input":
            link = work.root / "out" / ("link" + "".join(Path(target).suffixes))
            link.symlink_to(inputs[0])
            new = str(link)
    elif hostile == "unwritable":  # CI runs as root: chmod would not stop it, /proc does
        new, pattern = f"/proc/self/uscal/{Path(target).name}", "cannot write here"
    elif hostile == "device":
        new, pattern = "/dev/null", "not a regular file"
    else:
        Path(files[1]).write_text("user data", encoding="utf-8")
        argv = _replace(argv, files[0], files[1])
        new, pattern = files[1], "given for two outputs"
        target = files[1]
    argv = _replace(argv, target, new)
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


@pytest.mark.parametrize(("command", "hostile"), list(_cases(FOLDER_HOSTILE)))
def test_hostile_output_folder(command, hostile, work: Workspace, capsys):
    argv = work.argv(BASE[command])
    declared = _declared(argv)
    folders = [str(p) for p in declared.folders if p is not None]
    target = folders[0]
    if hostile == "existing-file":
        Path(target).write_text("user data", encoding="utf-8")
        new, pattern = target, "exists and is not a folder"
    elif hostile == "under-a-file":
        blocker = work.root / "out" / "blocker.txt"
        blocker.write_text("user data", encoding="utf-8")
        new, pattern = str(blocker / "report"), "exists and is not a folder"
    elif hostile == "unwritable":
        new, pattern = "/proc/self/uscal-report", "cannot create the folder"
    else:
        inputs = [str(p) for p in declared.inputs if p is not None and Path(p).exists()]
        new, pattern = inputs[0], "is also an input"
    argv = _replace(argv, target, new)
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


def _existing_outputs(work: Workspace, declared: Paths) -> None:
    """Files and folders the user already has where the command will write."""
    for path in declared.files:
        if path is not None:
            Path(path).write_bytes(b"the user's previous result\n")
    for path in declared.folders:
        if path is not None:
            Path(path).mkdir(parents=True, exist_ok=True)
            (Path(path) / "notes.txt").write_text("the user's notes", encoding="utf-8")
            (Path(path) / "index.html").write_text("the user's page", encoding="utf-8")


# the commands whose full work is slow get one case each; phantom builds CAD solids
@pytest.mark.parametrize("command", sorted(set(BASE) - {"info", "validate"} - NEEDS_A_PEER))
def test_a_failure_after_all_the_work_changes_nothing(command, work, capsys, monkeypatch):
    """The real work runs and stages every output; then the run fails: no file changes."""
    if command == "phantom":
        pytest.importorskip("cadquery")
    argv = work.argv(BASE[command])
    declared = _declared(argv)
    _existing_outputs(work, declared)
    module = importlib.import_module(f"uscal._commands.{command.replace('-', '_')}")
    real = module.run
    staged: list[str] = []

    def fails_at_the_end(args):
        assert real(args) == 0
        staged.extend(p.name for p in work.root.rglob("*") if p.name.startswith("."))
        raise InputError("injected failure after the work")

    monkeypatch.setattr(module, "run", fails_at_the_end)
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root, "injected failure")
    assert staged, "the work staged nothing"


@pytest.mark.parametrize("command", ["nwire", "simulate", "shape", "temporal", "convert"])
def test_success_replaces_outputs_and_keeps_the_rest(command, work, capsys):
    argv = work.argv(BASE[command])
    declared = _declared(argv)
    _existing_outputs(work, declared)
    outcome = run_main(argv, capsys)
    assert outcome.code == 0, outcome.err
    for path in declared.files:
        if path is not None and Path(path).exists():
            assert Path(path).read_bytes() != b"the user's previous result\n"
    for path in declared.folders:
        if path is not None:
            assert (Path(path) / "notes.txt").read_text(encoding="utf-8") == "the user's notes"
    leftovers = [p for p in work.root.rglob("*") if p.name.startswith(".")]
    assert leftovers == []


def test_an_output_folder_that_would_replace_an_input(work: Workspace, capsys):
    """simulate -o DIR --chain-from DIR/truth.json: refused when DIR/truth.json would be
    replaced (found at the commit, after the work), and nothing changes."""
    folder = work.root / "out" / "sim"
    assert run_main(work.argv(BASE["simulate"], out_dir=str(folder)), capsys).code == 0
    before = work.snapshot()
    argv = work.argv(BASE["simulate"], out_dir=str(folder))
    outcome = run_main([*argv, "--chain-from", str(folder / "truth.json")], capsys)
    assert_contract(outcome, before, work.root, r"truth\.json: is also an input")


def test_interrupt_in_process(work: Workspace, capsys, monkeypatch):
    """Ctrl-C during the work: exit 130, one line, the staged outputs removed."""
    import uscal._commands.convert as convert

    argv = work.argv(BASE["convert"])
    _existing_outputs(work, _declared(argv))
    real = convert.run

    def interrupted(args):
        real(args)
        raise KeyboardInterrupt

    monkeypatch.setattr(convert, "run", interrupted)
    before = work.snapshot()
    outcome = run_main(argv, capsys)
    assert (outcome.code, outcome.err, outcome.out) == (130, "uscal: interrupted\n", "")
    assert tree(work.root) == before


def test_the_report_folder_of_a_new_path_appears_whole(work: Workspace, capsys):
    argv = work.argv(BASE["shape"], out_dir=str(work.root / "out" / "new" / "deep"))
    assert run_main(argv, capsys).code == 0
    names = sorted(os.listdir(work.root / "out" / "new" / "deep"))
    assert "shape_report.json" in names and not any(n.startswith(".") for n in names)
