"""``uscal phantom``: listing, the error contract, no output file on error."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from uscal.cli import main


def test_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["phantom", "--list"]) == 0
    out = capsys.readouterr().out
    assert "fcal-2.0\t3 N-wires, 170 holes, 8 landmarks, body 140 x 60 x 35 mm" in out
    assert "fcal-3.1\t3 N-wires, 476 holes, 12 landmarks" in out


def test_bad_spec_exits_2_naming_the_wire(
    fcal20_spec: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = dict(fcal20_spec, wiring=[["1:G1_g1", "2:L1_h1", "3:M1_n1"]])
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    out = tmp_path / "out.stl"
    xml = tmp_path / "out.xml"
    assert main(["phantom", str(path), "-o", str(out), "--definition", str(xml)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(
        f"uscal: error: {path}: pattern 1 (1:G1_g1, 2:L1_h1, 3:M1_n1): "
        "side wires 1:G1_g1 and 3:M1_n1 are not parallel"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.json"]


def test_unknown_hole_exits_2(
    fcal20_spec: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(dict(fcal20_spec, wiring=[["1:G1_g1", "2:L1_h1", "3:M1_x9"]])))
    assert main(["phantom", str(path), "-o", str(tmp_path / "o.stl")]) == 2
    assert "wire 3:M1_x9: back hole x9 is not on the back wall" in capsys.readouterr().err
    assert not (tmp_path / "o.stl").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["phantom", "fcal-9", "-o", "x.stl"], "fcal-9: not a built-in phantom"),
        (["phantom", "fcal-2.0"], "give the output STL with -o OUT.stl"),
        (["phantom"], "give a phantom"),
        (
            ["phantom", "fcal-2.0", "-o", "x.stl", "--hole-diameter", "0.4"],
            "hole diameter must be within 0.6..3 mm",
        ),
    ],
)
def test_usage_errors(
    argv: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_phantoms_package_does_not_import_cadquery() -> None:
    code = (
        "import sys, uscal.phantoms, uscal.phantoms.builtin, uscal.phantoms.plus_xml, "
        "uscal.phantoms.spec, uscal.phantoms.meshcheck, uscal.phantoms.generate; "
        "uscal.phantoms.builtin.builtin_phantom('fcal-3.1').definition; "
        "assert 'cadquery' not in sys.modules, 'cadquery imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
