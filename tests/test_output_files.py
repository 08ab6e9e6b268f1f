"""The output transaction of :mod:`uscal._files`: all outputs or none, inputs never replaced."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uscal._errors import InputError
from uscal._files import (
    all_or_nothing,
    atomic_output,
    atomic_path,
    final_path,
    json_text,
    output_folder,
    outputs,
    write_json,
)


def tree(folder: Path) -> dict[str, str]:
    """Every file and folder under ``folder``: relative path -> sha256 (or "dir")."""
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        out[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


class Boom(Exception):
    pass


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "out" / "result.json"
    with pytest.raises(ZeroDivisionError), atomic_output(target) as handle:
        handle.write("partial")
        1 / 0  # noqa: B018
    assert not (tmp_path / "out").exists()  # the folder this run created went too
    write_json(target, {"a": 1})
    assert target.read_text(encoding="utf-8") == '{\n  "a": 1\n}\n'
    assert [p.name for p in target.parent.iterdir()] == ["result.json"]


def test_an_output_path_under_a_file_is_an_input_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("x", encoding="utf-8")
    with pytest.raises(
        InputError, match=r"result\.json: cannot write here: .*file\.txt: exists and is not"
    ):
        write_json(blocker / "result.json", {})
    with pytest.raises(
        InputError, match=r"mesh\.stl: cannot write here: .*file\.txt: exists and is not"
    ):
        with atomic_path(blocker / "mesh.stl"):
            pass
    with pytest.raises(InputError, match=r"file\.txt/sub: cannot create the folder"):
        output_folder(blocker / "sub")
    assert output_folder(tmp_path / "a" / "b").is_dir()
    assert blocker.read_text(encoding="utf-8") == "x"


def test_outputs_are_committed_together_or_not_at_all(tmp_path: Path) -> None:
    old = tmp_path / "old.json"
    old.write_text("old", encoding="utf-8")
    with pytest.raises(Boom), outputs(files=[old, tmp_path / "new.json"]):
        write_json(old, {"v": 1})
        write_json(tmp_path / "new.json", {"v": 2})
        assert old.read_text(encoding="utf-8") == "old"  # staged, not yet in place
        raise Boom
    assert tree(tmp_path) == {"old.json": hashlib.sha256(b"old").hexdigest()}
    with outputs(files=[old, tmp_path / "new.json"]):
        write_json(old, {"v": 1})
        write_json(tmp_path / "new.json", {"v": 2})
    assert sorted(tree(tmp_path)) == ["new.json", "old.json"]
    assert '"v": 1' in old.read_text(encoding="utf-8")


def test_an_output_that_is_an_input_is_refused_before_the_work(tmp_path: Path) -> None:
    config = tmp_path / "my.xml"
    config.write_text("<config/>", encoding="utf-8")
    link = tmp_path / "link.xml"
    link.symlink_to(config)
    hard = tmp_path / "hard.xml"
    os.link(config, hard)
    before = tree(tmp_path)
    for output in (config, link, hard, tmp_path / "." / "my.xml"):
        with pytest.raises(InputError, match="is also an input"):
            with outputs(inputs=[config], files=[output]):
                pytest.fail("the work ran")  # pragma: no cover
    assert tree(tmp_path) == before


def test_refusals_at_declaration(tmp_path: Path) -> None:
    folder = tmp_path / "out.mhd"
    folder.mkdir()
    (tmp_path / "out.zraw").write_bytes(b"pixels")
    report = tmp_path / "report.txt"
    report.write_text("mine", encoding="utf-8")
    before = tree(tmp_path)
    cases = [
        ({"files": [folder]}, r"out\.mhd: is a folder"),
        ({"folders": [report]}, r"report\.txt: exists and is not a folder"),
        ({"files": [tmp_path / "a.json", tmp_path / "a.json"]}, "given for two outputs"),
        ({"files": [tmp_path / "x"], "folders": [tmp_path / "x"]}, "given for two outputs"),
        ({"files": ["/dev/null"]}, "not a regular file"),
        ({"files": [report / "r.json"]}, r"report\.txt: exists and is not a folder"),
        ({"files": ["/proc/self/nowhere/r.json"]}, "cannot write here"),
    ]
    for kwargs, pattern in cases:
        with pytest.raises(InputError, match=pattern), outputs(**kwargs):
            pytest.fail("the work ran")  # pragma: no cover
    assert tree(tmp_path) == before


def test_a_report_folder_is_staged_and_merged(tmp_path: Path) -> None:
    report = tmp_path / "report"
    report.mkdir()
    (report / "keep.txt").write_text("user", encoding="utf-8")
    (report / "index.html").write_text("old", encoding="utf-8")
    before = tree(tmp_path)
    with pytest.raises(Boom), outputs(folders=[report]):
        staged = output_folder(report)
        assert staged != report and staged.parent == tmp_path
        write_json(staged / "a.json", {})
        write_json(report / "sub" / "b.json", {})  # a path in the target maps to the staging
        assert (staged / "sub" / "b.json").exists()
        raise Boom
    assert tree(tmp_path) == before
    with outputs(folders=[report]):
        staged = output_folder(report)
        (staged / "index.html").write_text("new", encoding="utf-8")
        write_json(staged / "sub" / "b.json", {})
        assert final_path(staged / "sub" / "b.json") == report / "sub" / "b.json"
    assert (report / "keep.txt").read_text(encoding="utf-8") == "user"
    assert (report / "index.html").read_text(encoding="utf-8") == "new"
    assert sorted(tree(tmp_path)) == [
        "report",
        "report/index.html",
        "report/keep.txt",
        "report/sub",
        "report/sub/b.json",
    ]


def test_a_new_report_folder_appears_whole(tmp_path: Path) -> None:
    with outputs(folders=[tmp_path / "deep" / "report"]):
        write_json(output_folder(tmp_path / "deep" / "report") / "a.json", {"a": 1})
        assert not (tmp_path / "deep" / "report").exists()
    assert sorted(tree(tmp_path)) == ["deep", "deep/report", "deep/report/a.json"]


def test_nested_writers_join_the_outer_transaction(tmp_path: Path) -> None:
    @all_or_nothing
    def write_pair(folder: Path) -> list[Path]:
        out = output_folder(folder)
        write_json(out / "one.json", {})
        write_json(out / "two.json", {})
        return [out / "one.json", out / "two.json"]

    # alone: its own transaction, paths returned under their final names
    assert write_pair(tmp_path / "alone") == [
        tmp_path / "alone" / n for n in ("one.json", "two.json")
    ]
    assert (tmp_path / "alone" / "two.json").exists()
    # inside a failing transaction: nothing of it stays
    before = tree(tmp_path)
    with pytest.raises(Boom), outputs():
        staged = write_pair(tmp_path / "joined")
        assert all(p.exists() for p in staged)  # readable before the commit
        raise Boom
    assert tree(tmp_path) == before


def test_keyboard_interrupt_aborts_too(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt), outputs(files=[tmp_path / "r.json"]):
        write_json(tmp_path / "r.json", {})
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_a_failing_commit_restores_what_it_replaced(tmp_path: Path, monkeypatch) -> None:
    first, second = tmp_path / "a.json", tmp_path / "b.json"
    first.write_text("A", encoding="utf-8")
    second.write_text("B", encoding="utf-8")
    before = tree(tmp_path)
    real_replace = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(InputError, match="cannot move the outputs into place"):
        with outputs(files=[first, second]):
            write_json(first, {"new": 1})
            write_json(second, {"new": 2})
    monkeypatch.undo()
    assert tree(tmp_path) == before


def test_json_text_names_the_non_finite_field(tmp_path: Path) -> None:
    data = {"calibration": {"pre3d_mm": {"mean": 0.5, "std": float("nan")}}, "frames": []}
    with pytest.raises(InputError, match=r"r\.json: calibration\.pre3d_mm\.std is nan"):
        write_json(tmp_path / "r.json", data)
    with pytest.raises(InputError, match=r"result: points\[1\]\[0\] is inf"):
        json_text({"points": [[0.0, 1.0], [float("inf"), 2.0]]})
    assert list(tmp_path.iterdir()) == []


names = st.sampled_from(["a.json", "b.json", "sub/c.json", "sub/d/e.png", "r"])


@settings(max_examples=60, deadline=None)
@given(
    existing=st.lists(names, unique=True, max_size=3),
    written=st.lists(names, min_size=1, max_size=4),
    fail_at=st.integers(min_value=0, max_value=4),
)
def test_property_a_failed_transaction_changes_nothing(
    tmp_path_factory, existing, written, fail_at
):
    """Whatever files exist and whatever is written, a failure leaves the tree as it was."""
    root = tmp_path_factory.mktemp("prop")
    for name in existing:
        path = root / name
        if path.parent.is_file() or path.is_dir():
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(name.encode())
    before = tree(root)
    with pytest.raises((Boom, InputError)), outputs():
        for i, name in enumerate(written):
            if i == fail_at:
                raise Boom
            write_json(root / name, {"i": i})
        raise Boom
    assert tree(root) == before


def test_a_writer_handed_a_staged_name_writes_it_at_once(tmp_path: Path) -> None:
    """cadquery's export is given atomic_path's temporary name and wraps it in atomic_path
    again; the mesh check then reads that name before the commit."""
    target = tmp_path / "mesh.stl"
    with outputs(files=[target]), atomic_path(target) as outer:
        with atomic_path(outer) as inner:
            inner.write_bytes(b"solid")
        assert outer.read_bytes() == b"solid"
        assert not target.exists()
    assert target.read_bytes() == b"solid"
    assert [p.name for p in tmp_path.iterdir()] == ["mesh.stl"]


def test_all_or_nothing_maps_returned_dataclass_paths(tmp_path: Path) -> None:
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Written:
        first: Path
        count: int

    @all_or_nothing
    def write(folder: Path) -> Written:
        out = output_folder(folder)
        write_json(out / "a.json", {})
        return Written(out / "a.json", 1)

    written = write(tmp_path / "f")
    assert written == Written(tmp_path / "f" / "a.json", 1)
    assert written.first.is_file()
