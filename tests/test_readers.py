"""The guarded JSON / XML / YAML readers, and the transforms read through them.

Every result, truth, spec, config and phantom definition uscal reads goes
through :mod:`uscal._readers`; hostile files give one error line starting with
the file name: no RecursionError, no ValueError from Python's integer limit, no
entity expansion, no traceback for an encoding. Transforms from configs and
results are checked as rigid (or, for ImageToProbe, as a rotation times the
pixel spacings), so a scaled or zero PhantomToReference is refused instead of
yielding "77 mm/px" as a success.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uscal._errors import ConfigError, InputError
from uscal._readers import (
    MAX_FILE_BYTES,
    check_tree,
    parse_json,
    parse_xml,
    read_json,
    read_xml,
    read_yaml,
)
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.result_io import read_calibration_json
from uscal.calib.stylus.io import read_stylus_calibration
from uscal.cli import main
from uscal.phantoms.spec import read_phantom_spec
from uscal.trackers.repository import read_coordinate_definitions
from uscal.trackers.se3 import as_image_to_probe

_LAUGHS = (
    '<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
    + "".join(
        f'<!ENTITY lol{i} "{("&lol" + (str(i - 1) if i > 1 else "") + ";") * 10}">'
        for i in range(1, 10)
    )
    + "]><PlusConfiguration>&lol9;</PlusConfiguration>"
)


def _one_line(err: str, start: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"uscal: error: {start}"), lines[0]
    return lines[0]


# ------------------------------------------------------------------ JSON


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ("[" * 150 + "]" * 150, "nested too deeply"),
        ('{"n": ' + "7" * 5000 + "}", "an integer of 5000 digits"),
        ('{"ImageToProbe": 1e400}', "out of range"),
        ('{"a": NaN}', "NaN is not a JSON number"),
        ('{"a": [Infinity]}', "Infinity is not a JSON number"),
        ('{"a": 1, "a": 2}', "key 'a' given twice"),
        ('{"a": 1', "not JSON"),
        (b'{"a": "\xff"}', "not UTF-8 text"),
    ],
)
def test_hostile_json_is_one_clear_error(tmp_path: Path, text: str | bytes, message: str) -> None:
    path = tmp_path / "r.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    start = time.perf_counter()
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}: .*{re.escape(message)}"):
        read_json(path)
    assert time.perf_counter() - start < 10.0


def test_file_kinds_and_sizes_are_checked_before_reading(tmp_path: Path) -> None:
    big = tmp_path / "big.json"
    with open(big, "wb") as handle:
        handle.truncate(MAX_FILE_BYTES + 1)  # sparse: costs no disk
    with pytest.raises(InputError, match=r"big\.json: 64 MB, more than the 64 MB"):
        read_json(big)
    with pytest.raises(InputError, match=r"is a folder"):
        read_json(tmp_path)
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match=r"pipe\.json: not a regular file"):
        read_json(fifo)  # refused before open(), which would block
    with pytest.raises(ConfigError, match=r"not a regular file"):
        read_xml(Path("/dev/zero"))


_JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=30,
)


@settings(max_examples=200, deadline=None)
@given(_JSON_VALUES)
def test_finite_json_round_trips(value: object) -> None:
    assert parse_json(json.dumps(value), "v.json") == value


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_json_reader_on_garbage(data: bytes) -> None:
    try:
        value = parse_json(data, "g.json")
    except InputError as exc:
        assert str(exc).startswith("g.json: ") and "\n" not in str(exc)
    else:
        check_tree(value, "g.json")  # whatever is accepted is finite and shallow


@settings(max_examples=100, deadline=None)
@given(
    depth=st.integers(90, 3000),
    number=st.sampled_from(["1e999", "-1e999", "1" * 4301, "NaN", "0"]),
)
def test_json_with_lying_depths_and_numbers(depth: int, number: str) -> None:
    text = "[" * depth + number + "]" * depth
    try:
        parse_json(text, "d.json")
    except InputError as exc:
        assert str(exc).startswith("d.json: ")
    else:
        assert depth <= 100 and number == "0"


# ------------------------------------------------------------------ XML


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (_LAUGHS.encode(), "entity declarations are not read"),
        (
            b'<!DOCTYPE a [<!ENTITY x SYSTEM "file:///etc/passwd">]><a>&x;</a>',
            "entity declarations are not read",
        ),
        (
            b'<?xml version="1.0" encoding="shift_jis"?><a/>',
            "encoding 'shift_jis' is not supported",
        ),
        (b'<?xml version="1.0" encoding="bogus-8"?><a/>', "encoding 'bogus-8' is not supported"),
        (b'<?xml version="1.0" encoding="ebcdic-cp-us"?><a/>', "'ebcdic-cp-us' is not supported"),
        (b"<a><b></a>", "not a valid XML file (mismatched tag: line 1, column 8)"),
        (b"<a>&undefined;</a>", "undefined entity"),
        (b'<?xml version="1.0" encoding="utf-8"?><a x="\xe9"/>', "not a valid XML file"),
    ],
)
def test_hostile_xml_is_one_clear_error(tmp_path: Path, data: bytes, message: str) -> None:
    path = tmp_path / "c.xml"
    path.write_bytes(data)
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: .*{re.escape(message)}"):
        read_xml(path)
    assert time.perf_counter() - start < 5.0


def test_xml_encodings_and_comments_that_are_fine() -> None:
    latin = parse_xml(b'<?xml version="1.0" encoding="windows-1252"?><a x="\xe9"/>', "w.xml")
    assert latin.get("x") == "\u00e9"
    wide = parse_xml('<?xml version="1.0" encoding="utf-16"?><a x="1"/>'.encode("utf-16"), "u.xml")
    assert wide.get("x") == "1"
    kept = parse_xml(b"<a><!-- note --><b/></a>", "c.xml", comments=True)
    assert len(kept) == 2 and len(parse_xml(b"<a><!-- note --><b/></a>", "c.xml")) == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_xml_reader_on_garbage(data: bytes) -> None:
    try:
        parse_xml(b"<?xml version='1.0'?>" + data, "g.xml")
    except ConfigError as exc:
        assert str(exc).startswith("g.xml: ") and "\n" not in str(exc)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.sampled_from(["a", "lol", "x"]), min_size=1, max_size=5),
    st.integers(1, 10),
    st.sampled_from(["utf-8", "shift_jis", "gb2312", "latin-1", "utf-16", "x-none"]),
)
def test_entities_and_encodings_never_expand_or_escape(
    names: list[str], repeat: int, encoding: str
) -> None:
    decls = "".join(
        f'<!ENTITY {n}{i} "{"&" + n + str(i - 1) + ";" if i else n}">' for i, n in enumerate(names)
    )
    body = f"&{names[-1]}{len(names) - 1};" * repeat
    text = f'<?xml version="1.0" encoding="{encoding}"?><!DOCTYPE r [{decls}]><r>{body}</r>'
    with pytest.raises(ConfigError, match=r"^e\.xml: "):
        parse_xml(text.encode("utf-16" if encoding == "utf-16" else "ascii"), "e.xml")


# ------------------------------------------------------------------ YAML


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("grids: [1, 2\nwiring: x", "not valid YAML"),
        (
            "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
            + "".join(
                f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n"
                for p, c in zip("abcdefgh", "bcdefghi", strict=True)
            ),
            "more than 1000000 values",
        ),
        ("a: " + "[" * 5000 + "]" * 5000, "nested too deeply"),
        ("a: .inf", "not finite"),
        ("a: " + "9" * 5000, "not valid YAML"),
        ("a: \xff", ""),
    ],
)
def test_hostile_yaml_is_one_clear_error(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "spec.yaml"
    path.write_bytes(text.encode("latin-1"))
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: .*{re.escape(message)}"):
        read_yaml(path)
    assert time.perf_counter() - start < 10.0


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=200))
def test_yaml_reader_on_garbage(tmp_path_factory: pytest.TempPathFactory, text: str) -> None:
    path = tmp_path_factory.mktemp("y") / "g.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        read_phantom_spec(path)
    except ConfigError as exc:
        assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)


# ------------------------------------------------------------------ transforms


def _config_with(config: Path, tmp_path: Path, frm: str, to: str, matrix: str) -> Path:
    text = config.read_text(encoding="utf-8")
    pattern = re.compile(rf'(<Transform From="{frm}" To="{to}"\s+Matrix=")[^"]*(")', re.S)
    assert pattern.search(text), (frm, to)
    out = tmp_path / "config.xml"
    out.write_text(pattern.sub(lambda m: m.group(1) + matrix + m.group(2), text), encoding="utf-8")
    return out


_SCALED = "2 0 0 15.6642  0 2 0 -25.3628  0 0 2 -40.7799  0 0 0 1"
_ZERO = "0 0 0 0  0 0 0 0  0 0 0 0  0 0 0 1"


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        (_SCALED, "PhantomToReference is not a rigid transform: rotation"),
        (_ZERO, "PhantomToReference is not a rigid transform"),
        ("-1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1", "reflection"),
        ("1 0 0 1e300  0 1 0 0  0 0 1 0  0 0 0 1", "beyond any tracked volume"),
        ("1 0 0 nan  0 1 0 0  0 0 1 0  0 0 0 1", "must be finite"),
    ],
)
def test_config_phantom_to_reference_must_be_rigid(
    fcal20_config_path: Path, tmp_path: Path, matrix: str, message: str
) -> None:
    config = _config_with(fcal20_config_path, tmp_path, "Phantom", "Reference", matrix)
    with pytest.raises(ConfigError, match=rf"config\.xml: .*{re.escape(message)}"):
        read_calibration_config(config)


def test_config_transforms_are_projected_within_rounding(fcal20_config_path: Path) -> None:
    config = read_calibration_config(fcal20_config_path)
    r = config.phantom_to_reference[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    # the pixel-frame transforms (a translation, a scale) are kept as written
    repo = read_coordinate_definitions(fcal20_config_path)
    scale = repo.get_transform("TransducerOriginPixelToTransducerOrigin")[0]
    np.testing.assert_array_equal(np.diag(scale), [0.0796446, 0.0744856, 0.0770651, 1.0])


def test_scaled_phantom_to_reference_fails_before_the_work(
    real_capture_path: Path, fcal20_config_path: Path, tmp_path: Path, capsys
) -> None:
    # before, this ran to the end and reported "77 mm/px" with exit 0
    config = _config_with(fcal20_config_path, tmp_path, "Phantom", "Reference", _SCALED)
    out = tmp_path / "out" / "result.json"
    start = time.perf_counter()
    code = main(["nwire", str(real_capture_path), "--config", str(config), "-o", str(out)])
    assert code == 2
    _one_line(capsys.readouterr().err, f"{config}: CoordinateDefinitions PhantomToReference")
    assert not out.exists() and time.perf_counter() - start < 20.0


def test_config_stylus_and_image_to_probe(fcal20_config_path: Path, tmp_path: Path) -> None:
    shear = "1 0.5 0 194.8  0 1 0 -13.2  0 0 1 -6.1  0 0 0 1"
    config = _config_with(fcal20_config_path, tmp_path, "StylusTip", "Stylus", shear)
    with pytest.raises(ConfigError, match=r"StylusTipToStylus is not a rigid transform"):
        read_stylus_calibration(config)
    coords = tmp_path / "coords.xml"
    for matrix, message in [
        ("1e300 0 0 0  0 1e300 0 0  0 0 1 0  0 0 0 1", "spacing sx = 1e+300 mm/px is outside"),
        ("0.1 0.05 0 0  0 0.1 0 0  0 0 1 0  0 0 0 1", "not a rotation times diag"),
        ("0 0 0 0  0 0 0 0  0 0 0 0  0 0 0 1", "spacing sx = 0 mm/px"),
    ]:
        coords.write_text(
            f'<CoordinateDefinitions><Transform From="Image" To="Probe" Matrix="{matrix}"/>'
            "</CoordinateDefinitions>"
        )
        with pytest.raises(ConfigError, match=re.escape(message)):
            read_coordinate_definitions(coords)
    # PLUS's own form: third column = unit normal x mean spacing
    plus = "0 0.1 0 10  0.12 0 0 5  0 0 -0.11 2  0 0 0 1"
    coords.write_text(
        f'<CoordinateDefinitions><Transform From="Image" To="Probe" Matrix="{plus}"/>'
        "</CoordinateDefinitions>"
    )
    used = read_coordinate_definitions(coords).get_transform("ImageToProbe")[0]
    np.testing.assert_array_equal(used[:3, :2], [[0, 0.1], [0.12, 0], [0, 0]])


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        ([[1e300, 0, 0, 0], [0, 1e300, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "sx = 1e+300"),
        ([[0.1, 0.1, 0, 0], [0, 0.1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "rotation times diag"),
        ([[0.1, 0, 0, 0], [0, 0.1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]], "reflection"),
        ([[0.1, 0, 0, 1e9], [0, 0.1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "beyond any tracked"),
    ],
)
def test_result_image_to_probe_must_be_rotation_times_spacings(
    tmp_path: Path, matrix: list, message: str, capsys
) -> None:
    path = tmp_path / "result.json"
    path.write_text(json.dumps({"schema": "uscal.nwire/1", "ImageToProbe": matrix}))
    with pytest.raises(InputError, match=rf"result\.json: ImageToProbe.*{re.escape(message)}"):
        read_calibration_json(path)


def test_image_to_probe_projection_keeps_spacings() -> None:
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    m = np.eye(4)
    m[:3, :3] = q @ np.diag([0.11, 0.09, 1.0]) + 2e-4 * rng.normal(size=(3, 3))
    m[:3, 3] = [5.0, -3.0, 2.0]
    out = as_image_to_probe(m)
    lengths = np.linalg.norm(out[:3, :3], axis=0)
    np.testing.assert_allclose(lengths, np.linalg.norm(m[:3, :3], axis=0), rtol=1e-12)
    r = out[:3, :3] / lengths
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert math.isclose(np.linalg.det(r), 1.0, abs_tol=1e-12)


# ------------------------------------------------------------------ through the CLI


def test_cli_hostile_json_result(tmp_path: Path, capsys) -> None:
    truth = tmp_path / "truth.json"
    truth.write_text("{}")
    for name, text, message in [
        ("deep.json", "[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ("digits.json", '{"schema": "uscal.nwire/1", "x": ' + "1" * 5000 + "}", "5000 digits"),
        (
            "huge.json",
            json.dumps(
                {"schema": "uscal.nwire/1", "ImageToProbe": np.diag([1e300, 1e300, 1, 1]).tolist()}
            ),
            "sx = 1e+300",
        ),
    ]:
        result = tmp_path / name
        result.write_text(text)
        assert main(["validate", str(result), "--truth", str(truth)]) == 2
        assert message in _one_line(capsys.readouterr().err, f"{result}: ")


def test_cli_hostile_xml_config(real_capture_path: Path, tmp_path: Path, capsys) -> None:
    for name, data, message in [
        (
            "sjis.xml",
            b'<?xml version="1.0" encoding="shift_jis"?><PlusConfiguration/>',
            "shift_jis",
        ),
        ("laughs.xml", _LAUGHS.encode(), "entity declarations"),
    ]:
        config = tmp_path / name
        config.write_bytes(data)
        out = tmp_path / "o" / "r.json"
        code = main(["nwire", str(real_capture_path), "--config", str(config), "-o", str(out)])
        assert code == 2
        assert message in _one_line(capsys.readouterr().err, f"{config}: ")
        assert not out.exists()


def test_cli_hostile_yaml_spec(tmp_path: Path, capsys) -> None:
    spec = tmp_path / "bomb.yaml"
    spec.write_text(
        "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
        + "".join(
            f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n"
            for p, c in zip("abcdefgh", "bcdefghi", strict=True)
        )
    )
    out = tmp_path / "p.stl"
    assert main(["phantom", str(spec), "-o", str(out)]) == 2
    assert "more than 1000000 values" in _one_line(capsys.readouterr().err, f"{spec}: ")
    assert not out.exists()
