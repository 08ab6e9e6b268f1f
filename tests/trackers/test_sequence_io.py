"""PLUS sequence files: the real capture, round trips, tracker-only forms, orientation, checks."""

from __future__ import annotations

import re
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from uscal._errors import SequenceFormatError
from uscal.trackers.io import format_number, read_sequence, sequence_kind, write_sequence
from uscal.trackers.repository import frame_transforms
from uscal.trackers.sequence import TrackedSequence

# ---------------------------------------------------------------- the real capture


def _header_matrix(path: Path, key: str) -> np.ndarray:
    """A matrix straight from the header text (independent of the reader)."""
    head = path.read_bytes()[:200_000].decode("latin-1")
    match = re.search(rf"^{re.escape(key)} = (.*)$", head, flags=re.MULTILINE)
    assert match is not None, key
    return np.array([float(v) for v in match.group(1).split()]).reshape(4, 4)


def test_real_capture_shape_and_fields(real_sequence: TrackedSequence) -> None:
    seq = real_sequence
    assert seq.n_frames == 190
    assert seq.images is not None and seq.images.shape == (190, 616, 820)
    assert seq.images.dtype == np.uint8
    assert seq.image_size == (820, 616)
    assert seq.orientation == "MFA"
    assert seq.transform_names == ("ProbeToTracker", "ReferenceToTracker", "StylusToTracker")
    assert all(v.all() for v in seq.transform_valid.values())
    assert seq.image_valid is not None and seq.image_valid.all()
    assert seq.timestamps_s[0] == 2572.905343
    assert np.all(np.diff(seq.timestamps_s) > 0)
    assert seq.header_fields["UltrasoundImageType"] == "BRIGHTNESS"
    assert seq.notes == ()
    # wire echoes on a dark background: every frame has some bright pixels
    bright = (seq.images > 100).sum(axis=(1, 2))
    assert bright.min() > 100 and (seq.images > 0).mean() < 0.1


def test_real_capture_first_frame_transform_equals_header(
    real_sequence: TrackedSequence, real_capture_path: Path
) -> None:
    # as read (PLUS's 6-digit text, defects ~1.5e-6), and projected to the nearest rotation
    expected = _header_matrix(real_capture_path, "Seq_Frame0000_ProbeToTrackerTransform")
    np.testing.assert_array_equal(real_sequence.raw_transforms["ProbeToTracker"][0], expected)
    np.testing.assert_allclose(real_sequence.transforms["ProbeToTracker"][0], expected, atol=5e-6)
    last = _header_matrix(real_capture_path, "Seq_Frame0189_StylusToTrackerTransform")
    np.testing.assert_array_equal(real_sequence.raw_transforms["StylusToTracker"][189], last)
    assert 1e-7 < real_sequence.largest_rotation_defects()["StylusToTracker"] < 1e-5


def test_real_capture_probe_to_reference_via_repository(
    real_sequence: TrackedSequence, real_capture_path: Path
) -> None:
    probe_to_reference, valid = frame_transforms(real_sequence, "ProbeToReference")
    assert probe_to_reference.shape == (190, 4, 4) and valid.all()
    probe_to_tracker = _header_matrix(real_capture_path, "Seq_Frame0000_ProbeToTrackerTransform")
    reference_to_tracker = _header_matrix(
        real_capture_path, "Seq_Frame0000_ReferenceToTrackerTransform"
    )
    expected = np.linalg.solve(reference_to_tracker, probe_to_tracker)
    # through the projected rotations: within the file's 6-digit rounding (~1e-6 x 300 mm)
    np.testing.assert_allclose(probe_to_reference[0], expected, atol=1e-3)
    # the probe stays within the tracked volume near the reference: tens of cm at most
    assert np.all(np.linalg.norm(probe_to_reference[:, :3, 3], axis=1) < 500.0)


def test_real_capture_pixels_match_independent_decode(
    real_sequence: TrackedSequence, real_capture_path: Path
) -> None:
    data = real_capture_path.read_bytes()
    start = data.index(b"ElementDataFile = LOCAL\n") + len(b"ElementDataFile = LOCAL\n")
    pixels = np.frombuffer(zlib.decompress(data[start:]), dtype=np.uint8)
    assert real_sequence.images is not None
    np.testing.assert_array_equal(real_sequence.images.ravel(), pixels)


def test_real_capture_read_is_fast_and_holds_one_copy_of_the_pixels(
    real_capture_path: Path,
) -> None:
    import time
    import tracemalloc

    start = time.process_time()  # CPU time: robust to other jobs on the machine
    seq = read_sequence(real_capture_path)
    cpu_s = time.process_time() - start
    assert cpu_s < 1.0
    pixel_bytes = seq.images.nbytes  # type: ignore[union-attr]
    del seq
    tracemalloc.start()
    try:
        again = read_sequence(real_capture_path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert again.n_frames == 190
    # one copy of the 96 MB of pixels plus bounded buffers (4 MB inflate chunks, header)
    assert pixel_bytes <= peak < pixel_bytes + 32e6


# ---------------------------------------------------------------- round trips

FORMATS = [
    ("seq.igs.mha", True),
    ("seq.igs.mha", False),
    ("seq.mhd", True),
    ("seq.mhd", False),
    ("seq.igs.nrrd", True),
    ("seq.igs.nrrd", False),
]


def _assert_same(a: TrackedSequence, b: TrackedSequence, *, same_format: bool = True) -> None:
    assert a.n_frames == b.n_frames
    np.testing.assert_array_equal(a.timestamps_s, b.timestamps_s)
    if a.images is None:
        assert b.images is None
    else:
        assert b.images is not None
        np.testing.assert_array_equal(a.images, b.images)
        np.testing.assert_array_equal(a.image_valid, b.image_valid)
    assert a.transform_names == b.transform_names
    for name in a.transforms:
        np.testing.assert_array_equal(a.transforms[name], b.transforms[name])  # bit-exact
        np.testing.assert_array_equal(a.transform_valid[name], b.transform_valid[name])
    assert dict(a.frame_fields) == dict(b.frame_fields)
    if same_format:
        assert dict(a.header_fields) == dict(b.header_fields)


@pytest.mark.parametrize(("name", "compress"), FORMATS)
def test_round_trip_is_lossless(
    tmp_path: Path, make_sequence: Callable[..., TrackedSequence], name: str, compress: bool
) -> None:
    seq = make_sequence()
    path = tmp_path / name
    write_sequence(seq, path, compress=compress)
    back = read_sequence(path)
    _assert_same(seq, back)
    assert back.notes == ()
    # and a second generation is identical too (fields are kept verbatim)
    again = tmp_path / f"again.{name}"
    write_sequence(back, again, compress=compress)
    _assert_same(back, read_sequence(again))


def test_mhd_writes_a_data_file_next_to_the_header(
    tmp_path: Path, make_sequence: Callable[..., TrackedSequence]
) -> None:
    seq = make_sequence()
    write_sequence(seq, tmp_path / "a.mhd", compress=True)
    write_sequence(seq, tmp_path / "b.mhd", compress=False)
    assert (tmp_path / "a.zraw").is_file() and (tmp_path / "b.raw").is_file()
    assert "ElementDataFile = a.zraw" in (tmp_path / "a.mhd").read_text()
    assert (tmp_path / "b.raw").stat().st_size == seq.images.size  # type: ignore[union-attr]


@pytest.mark.parametrize("target", ["out.igs.mha", "out.mhd", "out.igs.nrrd"])
@pytest.mark.parametrize("source", ["in.igs.mha", "in.mhd", "in.igs.nrrd"])
def test_conversion_between_formats(
    tmp_path: Path, make_sequence: Callable[..., TrackedSequence], source: str, target: str
) -> None:
    seq = make_sequence()
    write_sequence(seq, tmp_path / source)
    middle = read_sequence(tmp_path / source)
    write_sequence(middle, tmp_path / target)
    _assert_same(seq, read_sequence(tmp_path / target), same_format=False)


def test_real_capture_round_trip_bit_exact(real_sequence: TrackedSequence, tmp_path: Path) -> None:
    part = real_sequence.select_frames(slice(0, 12))
    write_sequence(part, tmp_path / "part.igs.nrrd")
    back = read_sequence(tmp_path / "part.igs.nrrd")
    _assert_same(part, back, same_format=False)
    assert back.orientation == "MFA"


def test_transforms_written_with_full_precision(tmp_path: Path) -> None:
    values = np.array([np.pi, -np.e / 7, 1 / 3, 123456.78901234567, 2.0**-40])
    for v in values:
        assert float(format_number(v)) == v
        digits = re.sub(r"[^0-9]", "", format_number(v).split("e")[0]).lstrip("0")
        assert len(digits) <= 17
    assert format_number(1.0) == "1" and format_number(0.0) == "0"


# ---------------------------------------------------------------- hand-written files


def _metaio(
    fields: list[str], frames: list[str], data: bytes = b"", *, end: str = "LOCAL"
) -> bytes:
    text = "\n".join([*fields, *frames, f"ElementDataFile = {end}"]) + "\n"
    return text.encode() + data


_FRAME2 = [
    "Seq_Frame0000_ProbeToTrackerTransform = 1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1",
    "Seq_Frame0000_ProbeToTrackerTransformStatus = OK",
    "Seq_Frame0000_Timestamp = 1.5",
    "Seq_Frame0001_ProbeToTrackerTransform = 0 -1 0 11 1 0 0 21 0 0 1 31 0 0 0 1",
    "Seq_Frame0001_ProbeToTrackerTransformStatus = OK",
    "Seq_Frame0001_Timestamp = 1.6",
]


def _header(dims: str, element: str = "MET_UCHAR", *, compressed: bool = False) -> list[str]:
    return [
        "ObjectType = Image",
        "NDims = 3",
        "BinaryData = True",
        f"CompressedData = {compressed}",
        f"DimSize = {dims}",
        f"ElementType = {element}",
    ]


def _check_tracker_only(seq: TrackedSequence) -> None:
    assert seq.images is None and not seq.has_images
    assert seq.n_frames == 2
    np.testing.assert_array_equal(seq.timestamps_s, [1.5, 1.6])
    assert seq.transform_valid["ProbeToTracker"].all()
    np.testing.assert_array_equal(seq.transforms["ProbeToTracker"][1][:3, 3], [11, 21, 31])


def test_tracker_only_met_other_no_bytes(tmp_path: Path) -> None:
    path = tmp_path / "t.igs.mha"
    path.write_bytes(_metaio(_header("0 0 2", "MET_OTHER"), _FRAME2))
    seq = read_sequence(path)
    _check_tracker_only(seq)
    assert seq.notes == ()


def test_tracker_only_uchar_with_stray_bytes(tmp_path: Path) -> None:
    path = tmp_path / "t.igs.mha"
    path.write_bytes(_metaio(_header("0 0 2"), _FRAME2, b"\x00\x00"))
    seq = read_sequence(path)
    _check_tracker_only(seq)
    assert any("2 stray bytes" in note for note in seq.notes)


def test_tracker_only_one_pixel_dummy_images(tmp_path: Path) -> None:
    frames = [
        *_FRAME2,
        "Seq_Frame0000_ImageStatus = INVALID",
        "Seq_Frame0001_ImageStatus = INVALID",
    ]
    path = tmp_path / "t.igs.mha"
    path.write_bytes(_metaio(_header("1 1 2"), frames, b"\x00\x00"))
    seq = read_sequence(path)
    _check_tracker_only(seq)
    assert any("dummy" in note for note in seq.notes)
    # missing dummy bytes are still an error: only missing bytes make a file invalid
    path.write_bytes(_metaio(_header("1 1 2"), frames, b"\x00"))
    with pytest.raises(SequenceFormatError, match=r"t\.igs\.mha: truncated pixel data"):
        read_sequence(path)


@pytest.mark.parametrize("name", ["t.igs.mha", "t.mhd", "t.igs.nrrd"])
def test_tracker_only_round_trip(tmp_path: Path, name: str) -> None:
    source = tmp_path / "src.igs.mha"
    source.write_bytes(_metaio(_header("0 0 2", "MET_OTHER"), _FRAME2))
    seq = read_sequence(source)
    write_sequence(seq, tmp_path / name)
    back = read_sequence(tmp_path / name)
    _check_tracker_only(back)
    _assert_same(seq, back, same_format=False)


def test_tracker_only_nrrd_as_plus_writes_it(tmp_path: Path) -> None:
    """PLUS writes tracker-only NRRD files as sizes 1 1 N with Status INVALID."""
    lines = [
        "NRRD0004",
        "# Complete NRRD file format specification at:",
        "type: unsigned char",
        "dimension: 3",
        "space dimension: 2",
        "sizes: 1 1 2",
        "kinds: domain domain list",
        "encoding: raw",
        "endian: little",
        *[line.replace(" = ", ":=") for line in _FRAME2],
        "Seq_Frame0000_Status:=INVALID",
        "Seq_Frame0001_Status:=INVALID",
    ]
    path = tmp_path / "t.igs.nrrd"
    path.write_bytes(("\n".join(lines) + "\n\n").encode() + b"\x00\x00")
    _check_tracker_only(read_sequence(path))


def test_orientation_converted_to_mf_recorded_and_written_as_mf(tmp_path: Path) -> None:
    mf = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4)
    stored = mf[:, ::-1, ::-1]  # UN: columns and rows reversed
    fields = [*_header("4 3 2"), "UltrasoundImageOrientation = UN"]
    path = tmp_path / "un.igs.mha"
    path.write_bytes(_metaio(fields, _FRAME2, stored.tobytes()))
    seq = read_sequence(path)
    assert seq.orientation == "UN"
    np.testing.assert_array_equal(seq.images, mf)
    assert any("converted from UN to MF" in note for note in seq.notes)
    out = tmp_path / "mf.igs.mha"
    write_sequence(seq, out)
    assert "UltrasoundImageOrientation = MF\n" in out.read_bytes()[:4000].decode("latin-1")
    back = read_sequence(out)
    assert back.orientation == "MF"
    np.testing.assert_array_equal(back.images, mf)


@pytest.mark.parametrize(
    ("orientation", "flip"),
    [("MF", (1, 1)), ("MFA", (1, 1)), ("MN", (-1, 1)), ("UF", (1, -1)), ("UFD", (1, -1))],
)
def test_each_orientation_flip(tmp_path: Path, orientation: str, flip: tuple[int, int]) -> None:
    mf = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4)
    stored = mf[:, :: flip[0], :: flip[1]]
    fields = [*_header("4 3 2"), f"UltrasoundImageOrientation = {orientation}"]
    path = tmp_path / "o.igs.mha"
    path.write_bytes(_metaio(fields, _FRAME2, stored.tobytes()))
    np.testing.assert_array_equal(read_sequence(path).images, mf)


def test_improper_and_non_orthonormal_rotations_marked_invalid_not_repaired(tmp_path: Path) -> None:
    frames = [
        "Seq_Frame0000_ProbeToTrackerTransform = -1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1",
        "Seq_Frame0000_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0000_Timestamp = 1.5",
        # a shear of 5e-2: not rounding, so the frame is invalid, not projected
        "Seq_Frame0001_ProbeToTrackerTransform = 1 0.05 0 11 0 1 0 21 0 0 1 31 0 0 0 1",
        "Seq_Frame0001_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0001_Timestamp = 1.6",
    ]
    path = tmp_path / "bad.igs.mha"
    path.write_bytes(_metaio(_header("0 0 2", "MET_OTHER"), frames))
    seq = read_sequence(path)
    assert not seq.transform_valid["ProbeToTracker"].any()
    assert seq.transforms["ProbeToTracker"][0, 0, 0] == -1.0  # kept as in the file
    assert seq.transforms["ProbeToTracker"][1, 0, 1] == 0.05
    text = " ".join(seq.notes)
    assert "improper rotation" in text and "not orthonormal" in text


def test_rounding_defects_are_projected_and_written_back_as_read(tmp_path: Path) -> None:
    # det 1.0004 and |R^T R - I| ~ 4e-4, as EM trackers write them
    matrix = "1.0002 0.0002 0 11 0.0002 1.0002 0 21 0 0 1 31 0 0 0 1"
    frames = [
        f"Seq_Frame0000_ProbeToTrackerTransform = {matrix}",
        "Seq_Frame0000_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0000_Timestamp = 1.5",
    ]
    path = tmp_path / "em.igs.mha"
    path.write_bytes(_metaio(_header("0 0 1", "MET_OTHER"), frames))
    seq = read_sequence(path)
    assert seq.transform_valid["ProbeToTracker"].all()
    rotation = seq.transforms["ProbeToTracker"][0, :3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(rotation, np.eye(3), atol=1e-12)  # the symmetric part removed
    assert 3e-4 < seq.largest_rotation_defects()["ProbeToTracker"] < 1e-3
    assert any("projected to the nearest rotation" in n for n in seq.notes)
    out = tmp_path / "em2.igs.mha"
    write_sequence(seq, out)
    assert f"Seq_Frame0000_ProbeToTrackerTransform = {matrix}" in out.read_text("latin-1")
    # a selection keeps the matrices as read too
    write_sequence(seq.select_frames([0]), out)
    assert f"Seq_Frame0000_ProbeToTrackerTransform = {matrix}" in out.read_text("latin-1")


def test_real_tracker_buffer_every_frame_valid_and_defects_reported(plus_dir: Path) -> None:
    # a real optical-tracker recording whose rotations are orthonormal only to ~5e-4
    path = plus_dir / "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha"
    seq = read_sequence(path)
    assert seq.n_frames == 801
    for name in ("ProbeToTracker", "ReferenceToTracker", "StylusToTracker"):
        assert seq.transform_valid[name].all(), name
        assert 1e-4 < seq.largest_rotation_defects()[name] < 1e-3, name
        r = seq.transforms[name][:, :3, :3]
        gram = np.einsum("nji,njk->nik", r, r) - np.eye(3)
        assert np.abs(gram).max() < 1e-12


def test_real_tracker_buffer_round_trip_is_lossless(plus_dir: Path, tmp_path: Path) -> None:
    path = plus_dir / "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha"
    seq = read_sequence(path)
    out = tmp_path / "copy.igs.mha"
    write_sequence(seq, out)
    again = read_sequence(out)
    for name in seq.transforms:
        np.testing.assert_array_equal(again.raw_transforms[name], seq.raw_transforms[name])
        np.testing.assert_array_equal(again.transforms[name], seq.transforms[name])


def test_rotation_within_plus_rounding_is_valid(tmp_path: Path) -> None:
    frames = [
        # 6-digit rounding of a rotation, as PLUS writes (defects ~1e-6)
        "Seq_Frame0000_ProbeToTrackerTransform = 0.214041 -0.922145 0.322235 284.342 "
        "-0.358213 0.232802 0.90415 -37.5047 -0.908774 -0.308954 -0.280495 -13.1385 0 0 0 1",
        "Seq_Frame0000_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0000_Timestamp = 1",
    ]
    path = tmp_path / "ok.igs.mha"
    path.write_bytes(_metaio(_header("0 0 1", "MET_OTHER"), frames))
    assert read_sequence(path).transform_valid["ProbeToTracker"].all()


def test_status_values_and_missing_transforms(tmp_path: Path) -> None:
    frames = [
        "Seq_Frame0000_ProbeToTrackerTransform = 1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1",
        "Seq_Frame0000_ProbeToTrackerTransformStatus = MISSING",
        "Seq_Frame0000_Timestamp = 1.5",
        "Seq_Frame0000_FrameNumber = 7",
        "Seq_Frame0001_Timestamp = 1.6",
    ]
    path = tmp_path / "s.igs.mha"
    path.write_bytes(_metaio(_header("0 0 2", "MET_OTHER"), frames))
    seq = read_sequence(path)
    assert not seq.transform_valid["ProbeToTracker"].any()
    assert seq.frame_fields["FrameNumber"] == ("7", "")
    out = tmp_path / "s2.igs.mha"
    write_sequence(seq, out)
    text = out.read_text(encoding="latin-1")
    assert "Seq_Frame0000_ProbeToTrackerTransformStatus = MISSING" in text
    assert "Seq_Frame0001_ProbeToTrackerTransformStatus = INVALID" in text


def test_nrrd_custom_fields_and_gzip(tmp_path: Path) -> None:
    pixels = np.arange(2 * 3 * 4, dtype=np.uint8)
    lines = [
        "NRRD0004",
        "# a comment",
        "type: uint8",
        "dimension: 3",
        "sizes: 4 3 2",
        "kinds: domain domain list",
        "encoding: gz",
        "endian: little",
        "space origin: (5,6)",
        "ultrasound image orientation:=MF",
        "ultrasound image type:=BRIGHTNESS",
        "Probe id:=L14-5: serial 3",
        *[line.replace(" = ", ":=") for line in _FRAME2],
        "Seq_Frame0000_Status:=OK",
        "Seq_Frame0001_Status:=INVALID",
    ]
    import gzip

    path = tmp_path / "c.igs.nrrd"
    path.write_bytes(("\n".join(lines) + "\n\n").encode() + gzip.compress(pixels.tobytes()))
    seq = read_sequence(path)
    np.testing.assert_array_equal(seq.images.ravel(), pixels)  # type: ignore[union-attr]
    np.testing.assert_array_equal(seq.image_valid, [True, False])
    assert seq.header_fields["Probe id"] == "L14-5: serial 3"
    assert seq.header_fields["UltrasoundImageType"] == "BRIGHTNESS"
    assert seq.header_fields["space origin"] == "(5,6)"
    write_sequence(seq, tmp_path / "d.igs.nrrd")
    back = read_sequence(tmp_path / "d.igs.nrrd")
    _assert_same(seq, back)


# ---------------------------------------------------------------- bad input


def _one_frame(dims: str = "4 3 1", **overrides: str) -> list[str]:
    fields = {
        "ObjectType": "Image",
        "NDims": "3",
        "BinaryData": "True",
        "CompressedData": "False",
        "DimSize": dims,
        "ElementType": "MET_UCHAR",
    }
    fields.update(overrides)
    return [f"{k} = {v}" for k, v in fields.items() if v != "<drop>"]


_F0 = ["Seq_Frame0000_Timestamp = 1"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (
            _metaio(_one_frame(), _F0, b"\x01" * 5),
            r"truncated pixel data: .* needs 12 bytes, only 5",
        ),
        (
            _metaio(_one_frame(), _F0, zlib.compress(bytes(12))),
            r"truncated .*look zlib-compressed although the header says they are not",
        ),
        (
            _metaio(_one_frame(CompressedData="True"), _F0, bytes(12)),
            r"not a valid zlib stream .*compression does not match",
        ),
        (
            _metaio(_one_frame(CompressedData="True"), _F0, zlib.compress(bytes(12))[:-6]),
            r"truncated compressed data",
        ),
        (
            _metaio(_one_frame(CompressedData="True"), _F0, zlib.compress(bytes(20))),
            r"compressed data hold more than the 12 bytes",
        ),
        (
            _metaio(
                _one_frame(CompressedData="True", CompressedDataSize="999"),
                _F0,
                zlib.compress(bytes(12)),
            ),
            r"truncated data: CompressedDataSize = 999 but only \d+ bytes follow",
        ),
        ("\n".join(_one_frame()).encode() + b"\n" + bytes(12), r"no ElementDataFile"),
        (_metaio(_one_frame(ElementType="MET_FANCY"), _F0, bytes(12)), r"unknown ElementType"),
        (
            _metaio(_one_frame(ElementType="MET_USHORT"), _F0, bytes(24)),
            r"MET_USHORT is not supported",
        ),
        (_metaio(_one_frame(NDims="2"), _F0, bytes(12)), r"NDims = 2 does not match DimSize"),
        (_metaio(_one_frame(DimSize="4 x 1"), _F0, bytes(12)), r"DimSize must be whole numbers"),
        (_metaio(_one_frame(DimSize="<drop>"), _F0, bytes(12)), r"no DimSize"),
        (
            _metaio(
                _one_frame(),
                ["Seq_Frame0000_PToTTransform = 1 0 0 0 1 0 0 0 1 0 0 0 0 0 1"],
                bytes(12),
            ),
            r"malformed matrix Seq_Frame0000_PToTTransform: expected 16 numbers, got 15",
        ),
        (
            _metaio(
                _one_frame(),
                ["Seq_Frame0000_PToTTransform = 1 0 0 0 1 0 0 0 1 0 0 0 0 0 x 1"],
                bytes(12),
            ),
            r"malformed matrix Seq_Frame0000_PToTTransform: not numbers",
        ),
        (
            _metaio(_one_frame(), ["Seq_Frame0000_Timestamp = soon"], bytes(12)),
            r"Timestamp is not a number",
        ),
        (
            _metaio(_one_frame(), ["Seq_Frame0003_Timestamp = 2"], bytes(12)),
            r"Seq_Frame0003_Timestamp but .* 1 frames",
        ),
        (
            _metaio(_one_frame(), ["this line has no equals sign"], bytes(12)),
            r"is not 'key = value'",
        ),
        (
            _metaio(_one_frame(), ["UltrasoundImageOrientation = FM"], bytes(12)),
            r"UltrasoundImageOrientation 'FM' is not supported",
        ),
        (_metaio(_one_frame(), _F0, bytes(12), end="LIST"), r"one file per slice"),
        (_metaio(_one_frame(), _F0, bytes(12), end=""), r"ElementDataFile is empty"),
        (_metaio(_one_frame(dims="0 0 99999999999"), _F0), r"99999999999 frames, more than"),
        # sizes far beyond the bytes present are refused before anything is allocated
        (
            _metaio(_one_frame(dims="100000 100000 100000"), _F0, bytes(10)),
            r"needs 1000000000000000 bytes, only 10 follow",
        ),
        (
            _metaio(_one_frame("100000 100000 100000", CompressedData="True"), _F0, b"x\x9c"),
            r"2 bytes cannot inflate to the 1000000000000000 bytes",
        ),
        (_metaio(_one_frame(BinaryData="False"), _F0, bytes(12)), r"BinaryData = False"),
    ],
)
def test_bad_metaio_input_raises_with_the_file_name(
    tmp_path: Path, content: bytes, message: str
) -> None:
    path = tmp_path / "bad.igs.mha"
    path.write_bytes(content)
    with pytest.raises(SequenceFormatError, match=rf"^{re.escape(str(path))}: .*{message}"):
        read_sequence(path)


def test_missing_data_file_of_an_mhd(tmp_path: Path) -> None:
    path = tmp_path / "a.mhd"
    path.write_bytes(_metaio(_one_frame(), _F0, end="a.raw"))
    with pytest.raises(SequenceFormatError, match=r"a\.mhd: cannot open the data file a\.raw"):
        read_sequence(path)


def test_missing_file_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(SequenceFormatError, match=r"nothere\.igs\.mha: cannot open"):
        read_sequence(tmp_path / "nothere.igs.mha")
    with pytest.raises(SequenceFormatError, match=r"x\.png: unknown sequence file type"):
        sequence_kind(tmp_path / "x.png")


@pytest.mark.parametrize(
    ("lines", "data", "message"),
    [
        (["NRRX0004"], b"", r"not a NRRD file"),
        (
            ["NRRD0004", "type: uchar", "sizes: 4 3 1", "encoding: bzip2"],
            bytes(12),
            r"encoding 'bzip2'",
        ),
        (
            ["NRRD0004", "type: float", "sizes: 4 3 1", "encoding: raw"],
            bytes(48),
            r"type: float is not supported",
        ),
        (
            ["NRRD0004", "type: uchar", "sizes: 4 3 1", "encoding: raw"],
            bytes(7),
            r"truncated pixel data",
        ),
        (
            ["NRRD0004", "type: uchar", "sizes: 4 3 1", "encoding: gz"],
            bytes(12),
            r"not a valid gzip stream",
        ),
        (["NRRD0004", "type: uchar", "encoding: raw"], bytes(12), r"no 'sizes' field"),
        (["NRRD0004", "type uchar"], b"", r"is not 'field: value'"),
        (
            ["NRRD0004", "type: uchar", "sizes: 4 3 1", "data file: gone.raw"],
            b"",
            r"cannot open the data file",
        ),
    ],
)
def test_bad_nrrd_input(tmp_path: Path, lines: list[str], data: bytes, message: str) -> None:
    path = tmp_path / "bad.igs.nrrd"
    path.write_bytes(("\n".join(lines) + "\n\n").encode() + data)
    with pytest.raises(SequenceFormatError, match=rf"^{re.escape(str(path))}: .*{message}"):
        read_sequence(path)


def test_extra_bytes_after_pixels_are_ignored_and_recorded(tmp_path: Path) -> None:
    path = tmp_path / "x.igs.mha"
    path.write_bytes(_metaio(_one_frame(), _F0, bytes(12) + b"tail"))
    seq = read_sequence(path)
    assert seq.images is not None and seq.images.shape == (1, 3, 4)
    assert any("4 bytes after the pixel data ignored" in note for note in seq.notes)
    comp = _metaio(_one_frame(CompressedData="True"), _F0, zlib.compress(bytes(12)) + b"zz")
    path.write_bytes(comp)
    assert any("2 bytes after the compressed" in note for note in read_sequence(path).notes)


def test_failed_write_leaves_no_file(
    tmp_path: Path, make_sequence: Callable[..., TrackedSequence]
) -> None:
    seq = make_sequence()
    bad = TrackedSequence(
        timestamps_s=seq.timestamps_s,
        images=seq.images,
        frame_fields={"Note": tuple("a\nb" for _ in range(seq.n_frames))},
    )
    with pytest.raises(SequenceFormatError, match="line break"):
        write_sequence(bad, tmp_path / "out.igs.mha")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- captures from the wild


def test_video_only_capture_round_trip(
    tmp_path: Path, make_sequence: Callable[..., TrackedSequence]
) -> None:
    seq = make_sequence(names=())
    assert seq.transform_names == ()
    for name in ("v.igs.mha", "v.mhd", "v.igs.nrrd"):
        write_sequence(seq, tmp_path / name)
        _assert_same(seq, read_sequence(tmp_path / name))


def test_windows_line_endings(tmp_path: Path) -> None:
    pixels = np.arange(12, dtype=np.uint8)
    text = "\r\n".join([*_one_frame(), "Seq_Frame0000_Timestamp = 1.25", "ElementDataFile = LOCAL"])
    path = tmp_path / "crlf.igs.mha"
    path.write_bytes(text.encode() + b"\r\n" + pixels.tobytes())
    seq = read_sequence(path)
    np.testing.assert_array_equal(seq.images.ravel(), pixels)  # type: ignore[union-attr]
    assert seq.timestamps_s.tolist() == [1.25]


def test_rgb_metaio_and_nrrd_are_read_as_grey(tmp_path: Path) -> None:
    rgb = np.zeros((1, 3, 4, 3), dtype=np.uint8)
    rgb[..., 0] = 200  # pure red 200 -> luma 0.299 * 200 = 59.8 -> 60
    rgb[0, 1, 2] = [10, 20, 30]  # 0.299*10 + 0.587*20 + 0.114*30 = 18.13 -> 18
    path = tmp_path / "rgb.igs.mha"
    path.write_bytes(_metaio(_one_frame(ElementNumberOfChannels="3"), _F0, rgb.tobytes()))
    seq = read_sequence(path)
    expected = np.full((1, 3, 4), 60, dtype=np.uint8)
    expected[0, 1, 2] = 18
    np.testing.assert_array_equal(seq.images, expected)
    assert any("converted to grey" in note for note in seq.notes)
    lines = ["NRRD0004", "type: uint8", "dimension: 4", "sizes: 3 4 3 1",
             "kinds: RGB-color domain domain list", "encoding: raw"]  # fmt: skip
    nrrd = tmp_path / "rgb.igs.nrrd"
    nrrd.write_bytes(("\n".join(lines) + "\n\n").encode() + rgb.tobytes())
    np.testing.assert_array_equal(read_sequence(nrrd).images, expected)
    path.write_bytes(_metaio(_one_frame(ElementNumberOfChannels="2"), _F0, bytes(24)))
    with pytest.raises(SequenceFormatError, match="ElementNumberOfChannels = 2 is not supported"):
        read_sequence(path)


def test_compressed_data_size_larger_than_the_stream_is_a_note(tmp_path: Path) -> None:
    stream = zlib.compress(bytes(12))
    fields = _one_frame(CompressedData="True", CompressedDataSize=str(len(stream) + 3))
    path = tmp_path / "pad.igs.mha"
    path.write_bytes(_metaio(fields, _F0, stream + b"pad"))
    seq = read_sequence(path)
    assert seq.images is not None and seq.images.shape == (1, 3, 4)
    assert any("3 bytes after the compressed pixel data ignored" in n for n in seq.notes)


def test_detached_nrrd_header(tmp_path: Path) -> None:
    import gzip

    pixels = np.arange(24, dtype=np.uint8)
    (tmp_path / "data.raw.gz").write_bytes(gzip.compress(pixels.tobytes()))
    lines = ["NRRD0004", "type: unsigned char", "dimension: 3", "sizes: 4 3 2",
             "encoding: gzip", "data file: data.raw.gz", "Seq_Frame0000_Timestamp:=1",
             "Seq_Frame0001_Timestamp:=2"]  # fmt: skip
    (tmp_path / "seq.nhdr").write_text("\n".join(lines) + "\n")
    seq = read_sequence(tmp_path / "seq.nhdr")
    np.testing.assert_array_equal(seq.images.ravel(), pixels)  # type: ignore[union-attr]
    with pytest.raises(SequenceFormatError, match="detached NRRD headers"):
        write_sequence(seq, tmp_path / "out.nhdr")


@pytest.mark.parametrize(
    ("name", "fields", "message"),
    [
        ("o.igs.mha", {"a = b": "1"}, "field name 'a = b' cannot be written"),
        ("o.igs.nrrd", {"Probe:Id": "1"}, "field name 'Probe:Id' cannot be written"),
        ("o.igs.mha", {"Seq_Frame0000_X": "1"}, "looks like a frame field"),
        ("o.igs.mha", {"Note": " padded "}, "surrounding spaces"),
    ],
)
def test_writer_refuses_fields_that_would_not_read_back(
    tmp_path: Path, name: str, fields: dict[str, str], message: str
) -> None:
    seq = TrackedSequence(timestamps_s=np.array([1.0]), header_fields=fields)
    with pytest.raises(SequenceFormatError, match=message):
        write_sequence(seq, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("dims", "element", "ndims", "data"),
    [
        ("1 1 2", "MET_OTHER", 3, b""),  # PLUS tracker-only: void pixel type, no bytes
        ("1 1 1 2", "MET_OTHER", 4, b""),  # the same with the z dimension written
        ("1 1 2", "MET_UCHAR", 3, b"\x00\x00"),  # blank 1x1 frames, no ImageStatus fields
        ("1 1 1 2", "MET_UCHAR", 4, b"\x00\x00"),
        ("4 3 2", "MET_OTHER", 3, b""),
    ],
)
def test_tracker_only_forms_written_by_plus(
    tmp_path: Path, dims: str, element: str, ndims: int, data: bytes
) -> None:
    fields = [*_header(dims, element)]
    fields[1] = f"NDims = {ndims}"
    path = tmp_path / "t.igs.mha"
    path.write_bytes(_metaio(fields, _FRAME2, data))
    seq = read_sequence(path)
    _check_tracker_only(seq)
    assert any("tracker-only" in note for note in seq.notes)


def test_images_with_the_z_dimension_written(tmp_path: Path) -> None:
    """Newer PLUS writes 2D frames as NDims = 4, DimSize = W H 1 N."""
    pixels = np.arange(24, dtype=np.uint8)
    fields = _header("4 3 1 2")
    fields[1] = "NDims = 4"
    path = tmp_path / "z.igs.mha"
    path.write_bytes(_metaio(fields, _FRAME2, pixels.tobytes()))
    seq = read_sequence(path)
    assert seq.images is not None and seq.images.shape == (2, 3, 4)
    np.testing.assert_array_equal(seq.images.ravel(), pixels)
    fields[4] = "DimSize = 4 3 2 2"
    path.write_bytes(_metaio(fields, _FRAME2, bytes(48)))
    with pytest.raises(SequenceFormatError, match="sequence of volumes"):
        read_sequence(path)
