"""Output files appear whole or not at all; a bad output path is an input error."""

from __future__ import annotations

from pathlib import Path

import pytest

from uscal._errors import InputError
from uscal._files import atomic_output, atomic_path, output_folder, write_json


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "out" / "result.json"
    with pytest.raises(ZeroDivisionError), atomic_output(target) as handle:
        handle.write("partial")
        1 / 0  # noqa: B018
    assert list((tmp_path / "out").iterdir()) == []
    write_json(target, {"a": 1})
    assert target.read_text(encoding="utf-8") == '{\n  "a": 1\n}\n'
    assert [p.name for p in target.parent.iterdir()] == ["result.json"]


def test_an_output_path_under_a_file_is_an_input_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("x", encoding="utf-8")
    with pytest.raises(InputError, match=r"file\.txt: exists and is not a folder"):
        write_json(blocker / "result.json", {})
    with pytest.raises(InputError, match=r"file\.txt: exists and is not a folder"):
        with atomic_path(blocker / "mesh.stl"):
            pass
    with pytest.raises(InputError, match=r"file\.txt/sub: cannot create the folder"):
        output_folder(blocker / "sub")
    assert output_folder(tmp_path / "a" / "b").is_dir()
