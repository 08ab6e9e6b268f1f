"""The phantom-style registry: one entry makes a style and its built-in phantom usable by
builtin_phantom, build_solids and ``uscal phantom``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.cli import main
from uscal.phantoms.builtin import builtin_phantom
from uscal.phantoms.meshcheck import mesh_report
from uscal.phantoms.registry import PHANTOM_STYLES, PhantomStyle, builtin_names


def _slab_parts(geometry, diameter_mm, labels):
    """One solid block over the body's outer box (no holes): a style with one part."""
    import cadquery as cq

    lo, hi = np.asarray(geometry.body.outer_min_mm), np.asarray(geometry.body.outer_max_mm)
    size = hi - lo
    return {"slab": cq.Solid.makeBox(*size, pnt=cq.Vector(*lo))}


def _slab_phantom():
    return dataclasses.replace(builtin_phantom("fcal-2.0"), name="test-slab", style="test-slab")


def test_registering_a_style_makes_it_usable_end_to_end(tmp_path, capsys, monkeypatch):
    pytest.importorskip("cadquery")
    from uscal.phantoms.cad import build_solids

    with pytest.raises(InputError, match=r"unknown built-in phantom 'test-slab'; choose one of "
                                         r"fcal-2\.0, fcal-3\.1"):
        builtin_phantom("test-slab")
    with pytest.raises(InputError, match="unknown phantom style 'test-slab'"):
        build_solids(_slab_phantom())

    entry = PhantomStyle(_slab_parts, {"test-slab": _slab_phantom}, "a solid test block")
    monkeypatch.setitem(PHANTOM_STYLES, "test-slab", entry)  # removed again at teardown
    assert builtin_names() == ("fcal-2.0", "fcal-3.1", "test-slab")
    geometry = builtin_phantom("test-slab")
    assert geometry.style == "test-slab"
    assert list(build_solids(geometry).parts) == ["slab"]

    assert main(["phantom", "--list"]) == 0
    assert "test-slab\t3 N-wires, 170 holes, 8 landmarks, body 140 x 60 x 35 mm" in (
        capsys.readouterr().out
    )
    out, parts = tmp_path / "slab.stl", tmp_path / "parts"
    assert main(["phantom", "test-slab", "-o", str(out), "--parts", str(parts)]) == 0
    assert sorted(p.name for p in parts.iterdir()) == ["test-slab-slab.stl"]
    report = mesh_report(out)
    assert report.watertight
    assert report.volume_mm3 == pytest.approx(140 * 60 * 35, rel=1e-6)

    monkeypatch.undo()
    assert main(["phantom", "test-slab", "-o", str(tmp_path / "again.stl")]) == 2
    assert "test-slab: not a built-in phantom (fcal-2.0, fcal-3.1)" in capsys.readouterr().err
