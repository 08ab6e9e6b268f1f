"""ITK transform files as 3D Slicer writes them: read back with SimpleITK, points mapped."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from uscal._errors import InputError
from uscal.trackers.slicer_transform import (
    LPS_FROM_RAS,
    file_matrix_from_to_parent,
    read_slicer_transform,
    write_slicer_transform,
)

SUFFIXES = (".h5", ".tfm", ".txt")


def _image_to_probe(rng: np.random.Generator) -> np.ndarray:
    """A random rotation times diag(sx, sy, 1) with a translation: an ImageToProbe, px -> mm."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    out = np.eye(4)
    out[:3, :3] = q @ np.diag([rng.uniform(0.05, 0.3), rng.uniform(0.05, 0.3), 1.0])
    out[:3, 3] = rng.normal(0.0, 60.0, 3)
    return out


def _pixels(rng: np.random.Generator, n: int = 50) -> np.ndarray:
    """(n, 4) homogeneous image points (u, v, 0, 1) over an 820 x 616 image."""
    uv = rng.uniform([0.0, 0.0], [820.0, 616.0], (n, 2))
    return np.column_stack([uv, np.zeros(n), np.ones(n)])


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_simpleitk_maps_the_parent_points_back_to_the_image_in_lps(suffix, tmp_path, rng):
    """What Slicer does with the file: ITK's transform takes parent LPS points to child LPS."""
    to_parent = _image_to_probe(rng)
    path = tmp_path / f"ImageToProbe{suffix}"
    write_slicer_transform(path, to_parent)
    transform = sitk.ReadTransform(str(path))
    assert transform.GetName() == "AffineTransform"
    pixels = _pixels(rng)
    probe_ras = pixels @ to_parent.T  # through the JSON matrix
    for p_px, q_mm in zip(pixels, probe_ras, strict=True):
        back = np.array(transform.TransformPoint(tuple((LPS_FROM_RAS @ q_mm)[:3])))
        np.testing.assert_allclose(back, (LPS_FROM_RAS @ p_px)[:3], rtol=0, atol=1e-9)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_read_back_gives_the_to_parent_matrix(suffix, tmp_path, rng):
    to_parent = _image_to_probe(rng)
    path = tmp_path / f"T{suffix}"
    write_slicer_transform(path, to_parent)
    back = read_slicer_transform(path)
    pixels = _pixels(rng)
    np.testing.assert_allclose(pixels @ back.T, pixels @ to_parent.T, rtol=0, atol=1e-9)


def test_the_file_holds_c_inverse_c_as_slicer_writes_it(tmp_path, rng):
    """The matrix in the text file is C inv(T) C, centre 0 (Slicer's vtkITKTransformConverter)."""
    to_parent = _image_to_probe(rng)
    path = tmp_path / "T.tfm"
    write_slicer_transform(path, to_parent)
    lines = dict(line.split(": ", 1) for line in path.read_text().splitlines() if ": " in line)
    assert lines["Transform"] == "AffineTransform_double_3_3"
    params = np.array(lines["Parameters"].split(), dtype=float)
    expected = LPS_FROM_RAS @ np.linalg.inv(to_parent) @ LPS_FROM_RAS
    np.testing.assert_allclose(params[:9].reshape(3, 3), expected[:3, :3], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(params[9:], expected[:3, 3], rtol=1e-14, atol=1e-12)
    assert np.array(lines["FixedParameters"].split(), dtype=float).tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_array_equal(file_matrix_from_to_parent(to_parent)[3], [0, 0, 0, 1])


def test_a_pure_translation_flips_x_and_y_and_sign(tmp_path):
    """ToParent translating by (1, 2, 3) RAS: the file translates by (1, 2, -3) in LPS."""
    to_parent = np.eye(4)
    to_parent[:3, 3] = [1.0, 2.0, 3.0]
    path = tmp_path / "shift.txt"
    write_slicer_transform(path, to_parent)
    transform = sitk.AffineTransform(sitk.ReadTransform(str(path)))
    assert transform.GetTranslation() == (1.0, 2.0, -3.0)


def test_another_linear_kind_is_read_by_its_map(tmp_path, rng):
    """A file Slicer did not write (an Euler3DTransform) reads as the same ToParent."""
    euler = sitk.Euler3DTransform((1.0, -2.0, 3.0), 0.3, -0.2, 0.5, (10.0, 20.0, -5.0))
    path = tmp_path / "euler.tfm"
    sitk.WriteTransform(euler, str(path))
    to_parent = read_slicer_transform(path)
    points = rng.normal(0.0, 50.0, (20, 3))
    for p in points:
        child_ras = np.append(p, 1.0)
        parent_ras = to_parent @ child_ras
        lps = np.array(euler.TransformPoint(tuple((LPS_FROM_RAS @ parent_ras)[:3])))
        np.testing.assert_allclose(lps, (LPS_FROM_RAS @ child_ras)[:3], atol=1e-9)


@pytest.mark.parametrize(
    ("name", "content", "pattern"),
    [
        ("T.nii", b"", r"must end in \.h5, \.tfm, \.txt"),
        ("T.tfm", b"not a transform\n", r"not an ITK transform file"),
        ("T.h5", b"\x89HDF garbage", r"not an ITK transform file"),
    ],
)
def test_bad_files_are_one_clear_error(name, content, pattern, tmp_path):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError, match=pattern):
        read_slicer_transform(path)


def test_missing_file_and_singular_matrix(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_slicer_transform(tmp_path / "none.h5")
    with pytest.raises(InputError, match="singular"):
        write_slicer_transform(tmp_path / "x.h5", np.diag([1.0, 0.0, 1.0, 1.0]))
    assert not list(tmp_path.iterdir())
    with pytest.raises(InputError, match="must end in"):
        write_slicer_transform(tmp_path / "x.mat", np.eye(4))


def test_two_transforms_in_one_file_are_refused(tmp_path):
    composite = sitk.CompositeTransform([sitk.TranslationTransform(3, (1, 2, 3)),
                                         sitk.AffineTransform(3)])
    path = Path(tmp_path / "two.h5")
    sitk.WriteTransform(composite, str(path))
    with pytest.raises(InputError, match="holds 2 transforms"):
        read_slicer_transform(path)


# Slicer's own worked example (Slicer/Slicer, Docs/developer_guide/script_repository/
# transforms.md, "Convert between ITK and Slicer linear transforms"): this file, loaded in
# Slicer, shows the ToParent matrix below in the Transforms module (6 decimals).
SLICER_DOC_FILE = """#Insight Transform File V1.0
#Transform 0
Transform: AffineTransform_double_3_3
Parameters: 0.929794207512361 0.03834792453582355 -0.3660767246906854 -0.2694570325150706 \
0.7484457003494506 -0.6059884002657121 0.2507501531497781 0.6620864522947292 \
0.7062335947709847 -46.99999999999999 49 17.00000000000002
FixedParameters: 0 0 0
"""
SLICER_DOC_TO_PARENT = np.array([
    [0.929794, -0.269457, -0.25075, -52.64097],
    [0.038348, 0.748446, -0.662086, 46.126957],
    [0.366077, 0.605988, 0.706234, 0.481854],
    [0.0, 0.0, 0.0, 1.0],
])


def test_slicers_documented_example_reads_as_slicer_shows_it(tmp_path):
    path = tmp_path / "LinearTransform.tfm"
    path.write_text(SLICER_DOC_FILE)
    np.testing.assert_allclose(read_slicer_transform(path), SLICER_DOC_TO_PARENT, atol=1e-6)


def test_writing_slicers_displayed_matrix_gives_its_documented_file(tmp_path):
    path = tmp_path / "LinearTransform.tfm"
    write_slicer_transform(path, SLICER_DOC_TO_PARENT)
    params = np.array(SLICER_DOC_FILE.split("Parameters: ")[1].split("\n")[0].split(),
                      dtype=float)
    written = sitk.AffineTransform(sitk.ReadTransform(str(path)))
    np.testing.assert_allclose(written.GetMatrix(), params[:9], atol=2e-6)
    np.testing.assert_allclose(written.GetTranslation(), params[9:], atol=1e-4)  # 6 decimals
