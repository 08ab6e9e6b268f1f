"""The transform repository: inverses, paths, cycles, validity, stacks, CoordinateDefinitions."""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from uscal._errors import ConfigError, InputError, NoTransformPathError, TransformCycleError
from uscal.trackers.repository import (
    TransformRepository,
    frame_transforms,
    read_coordinate_definitions,
    split_transform_name,
    write_coordinate_definitions,
)
from uscal.trackers.sequence import TrackedSequence


def test_split_names() -> None:
    assert split_transform_name("ProbeToTracker") == ("Probe", "Tracker")
    assert split_transform_name("StylusTipToStylus") == ("StylusTip", "Stylus")
    assert split_transform_name("ToolToTracker") == ("Tool", "Tracker")
    assert split_transform_name("ProbeToTrackerTransform") == ("Probe", "Tracker")
    for bad in ("ProbeTracker", "AToBToC", "probeToTracker"):
        with pytest.raises(InputError, match=bad):
            split_transform_name(bad)


def test_inverse_and_chain(random_rigid: Callable[..., np.ndarray]) -> None:
    probe_to_tracker, reference_to_tracker = random_rigid(), random_rigid()
    repo = TransformRepository()
    repo.set_transform("ProbeToTracker", probe_to_tracker).set_transform(
        "ReferenceToTracker", reference_to_tracker
    )
    tracker_to_probe, valid = repo.get_transform("TrackerToProbe")
    np.testing.assert_allclose(tracker_to_probe @ probe_to_tracker, np.eye(4), atol=1e-12)
    probe_to_reference, valid = repo.get_transform("ProbeToReference")
    np.testing.assert_allclose(
        probe_to_reference, np.linalg.inv(reference_to_tracker) @ probe_to_tracker, atol=1e-12
    )
    assert valid is True
    assert repo.path("Probe", "Reference") == ["Probe", "Tracker", "Reference"]
    identity, ok = repo.get_transform("ProbeToProbe")
    np.testing.assert_array_equal(identity, np.eye(4))
    assert ok


def test_cycle_is_rejected_but_updates_are_fine(random_rigid: Callable[..., np.ndarray]) -> None:
    repo = TransformRepository()
    repo.set_transform("ProbeToTracker", random_rigid())
    repo.set_transform("ReferenceToTracker", random_rigid())
    with pytest.raises(TransformCycleError, match="Probe -> Tracker -> Reference"):
        repo.set_transform("ProbeToReference", random_rigid())
    # replacing an edge, also given as its inverse, is not a cycle
    new = random_rigid()
    repo.set_transform("TrackerToProbe", new)
    np.testing.assert_allclose(repo.get_transform("TrackerToProbe")[0], new)
    assert len(repo) == 2


def test_no_path_messages(random_rigid: Callable[..., np.ndarray]) -> None:
    repo = TransformRepository()
    repo.set_transform("ProbeToTracker", random_rigid())
    repo.set_transform("PhantomToReference", random_rigid())
    with pytest.raises(NoTransformPathError, match="no chain of known transforms connects"):
        repo.get_transform("ProbeToReference")
    with pytest.raises(NoTransformPathError, match="frame Stylus is unknown"):
        repo.get_transform("StylusToProbe")
    assert "ProbeToTracker" in repo and "ProbeToReference" not in repo


def test_validity_is_all_parts_valid(random_rigid: Callable[..., np.ndarray]) -> None:
    n = 5
    stack = np.stack([random_rigid() for _ in range(n)])
    valid = np.array([True, False, True, True, False])
    repo = TransformRepository()
    repo.set_transform("ProbeToTracker", stack, valid=valid)
    repo.set_transform("ReferenceToTracker", random_rigid(), valid=True)
    repo.set_transform("PhantomToReference", random_rigid(), valid=False)
    _, v1 = repo.get_transform("ProbeToReference")
    np.testing.assert_array_equal(v1, valid)
    _, v2 = repo.get_transform("ProbeToPhantom")
    np.testing.assert_array_equal(v2, np.zeros(n, dtype=bool))
    _, v3 = repo.get_transform("ReferenceToPhantom")
    assert v3 is False


def test_non_finite_frames_become_invalid(random_rigid: Callable[..., np.ndarray]) -> None:
    stack = np.stack([random_rigid() for _ in range(3)])
    stack[1] = np.nan
    repo = TransformRepository().set_transform("ProbeToTracker", stack)
    matrix, valid = repo.get_transform("TrackerToProbe")
    assert valid.tolist() == [True, False, True]
    assert np.isfinite(matrix).all()
    with pytest.raises(InputError, match="finite"):
        TransformRepository().set_transform("AToB", np.full((4, 4), np.nan))


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 7), st.integers(0, 2**32 - 1))
def test_chain_equals_product_of_edges(length: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    frames = [f"F{i}" for i in range(length)]
    edges = []
    repo = TransformRepository()
    for a, b in itertools.pairwise(frames):
        t = np.eye(4)
        t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        t[:3, 3] = rng.normal(0, 50, 3)
        # store in either direction: the repository must invert as needed
        if rng.random() < 0.5:
            repo.set(a, b, t)
            edges.append(t)
        else:
            repo.set(b, a, np.linalg.inv(t))
            edges.append(t)
    expected = np.eye(4)
    for t in edges:
        expected = t @ expected
    got, _ = repo.get_transform(frames[0], frames[-1])
    np.testing.assert_allclose(got, expected, atol=1e-9)
    back, _ = repo.get_transform(frames[-1], frames[0])
    np.testing.assert_allclose(back @ got, np.eye(4), atol=1e-9)


def test_frame_transforms_with_static(random_rigid: Callable[..., np.ndarray]) -> None:
    n = 4
    probe = np.stack([random_rigid() for _ in range(n)])
    reference = np.stack([random_rigid() for _ in range(n)])
    seq = TrackedSequence(
        timestamps_s=np.arange(n, dtype=float),
        transforms={"ProbeToTracker": probe, "ReferenceToTracker": reference},
        transform_valid={
            "ProbeToTracker": np.array([True, True, False, True]),
            "ReferenceToTracker": np.array([True, True, True, False]),
        },
    )
    phantom_to_reference = random_rigid()
    static = TransformRepository().set_transform("PhantomToReference", phantom_to_reference)
    matrices, valid = frame_transforms(seq, "ProbeToPhantom", static=static)
    for i in range(n):
        expected = np.linalg.inv(phantom_to_reference) @ np.linalg.inv(reference[i]) @ probe[i]
        np.testing.assert_allclose(matrices[i], expected, atol=1e-9)
    assert valid.tolist() == [True, True, False, False]
    # a static-only chain is broadcast to every frame
    m2, v2 = frame_transforms(seq, "ReferenceToPhantom", static=static)
    assert m2.shape == (n, 4, 4) and v2.all()
    # static is not modified
    assert len(static) == 1


def test_read_coordinate_definitions_from_plus_config(fcal20_config_path: Path) -> None:
    repo = read_coordinate_definitions(fcal20_config_path)
    rec = repo.record("PhantomToReference")
    assert rec.error == pytest.approx(0.660751)
    assert rec.date == "091112_152716"
    text = ET.parse(fcal20_config_path).getroot().find(".//CoordinateDefinitions")
    assert text is not None
    phantom = next(t for t in text.findall("Transform") if t.get("From") == "Phantom")
    expected = np.array([float(v) for v in phantom.get("Matrix", "").split()]).reshape(4, 4)
    # the 6-digit matrix is projected to the nearest rotation (the tracker matrices' rule)
    used = repo.get_transform("PhantomToReference")[0]
    np.testing.assert_allclose(used, expected, atol=2e-5)
    np.testing.assert_allclose(used[:3, :3].T @ used[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(used[:3, 3], expected[:3, 3])


def test_coordinate_definitions_round_trip(tmp_path: Path, fcal20_config_path: Path) -> None:
    repo = read_coordinate_definitions(fcal20_config_path)
    out = tmp_path / "coords.xml"
    write_coordinate_definitions(repo, out)
    back = read_coordinate_definitions(out)
    assert [r.name for r in back] == [r.name for r in repo]
    for a, b in zip(repo, back):
        np.testing.assert_array_equal(a.matrix, b.matrix)
        assert (a.error, a.date) == (b.error, b.date)


_EYE = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"


def _coords(attrs: str) -> str:
    return f"<CoordinateDefinitions><Transform {attrs}/></CoordinateDefinitions>"


@pytest.mark.parametrize(
    ("xml", "message"),
    [
        ("<Config/>", "no <CoordinateDefinitions>"),
        (_coords('From="A" To="B"'), "needs From, To and Matrix"),
        (_coords('From="A" To="B" Matrix="1 0 0"'), "16 numbers, got 3"),
        (_coords(f'From="A" To="B" Matrix="{_EYE[:-1]}x"'), "not numbers"),
        (_coords(f'From="A" To="B" Matrix="{_EYE}" Error="big"'), "Error is not a number"),
        (_coords(f'From="A" To="B" Matrix="{_EYE[:-1]}2"'), "last row 0 0 0 1"),
        ("<CoordinateDefinitions>", "not a valid XML file"),
    ],
)
def test_bad_coordinate_definitions(tmp_path: Path, xml: str, message: str) -> None:
    path = tmp_path / "c.xml"
    path.write_text(xml)
    with pytest.raises(ConfigError, match=rf"c\.xml: .*{message}"):
        read_coordinate_definitions(path)


def test_coordinate_definitions_cycle_is_a_config_error(tmp_path: Path) -> None:
    eye = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"
    xml = (
        "<CoordinateDefinitions>"
        + "".join(
            f'<Transform From="{a}" To="{b}" Matrix="{eye}"/>'
            for a, b in [("A", "B"), ("B", "C"), ("C", "A")]
        )
        + "</CoordinateDefinitions>"
    )
    path = tmp_path / "cyc.xml"
    path.write_text(xml)
    with pytest.raises(ConfigError, match="cycle"):
        read_coordinate_definitions(path)


def test_dict_round_trip(random_rigid: Callable[..., np.ndarray]) -> None:
    repo = TransformRepository().set_transform("ImageToProbe", random_rigid(), error=0.4)
    back = TransformRepository.from_dict(repo.to_dict())
    np.testing.assert_array_equal(
        back.get_transform("ImageToProbe")[0], repo.get_transform("ImageToProbe")[0]
    )
    assert back.record("ImageToProbe").error == 0.4


def test_redundant_recorded_transforms_do_not_break_the_chain(
    random_rigid: Callable[..., np.ndarray], caplog: pytest.LogCaptureFixture
) -> None:
    """Files that record ProbeToTracker, ReferenceToTracker and ProbeToReference (a cycle)."""
    n = 3
    probe = np.stack([random_rigid() for _ in range(n)])
    reference = np.stack([random_rigid() for _ in range(n)])
    recorded = np.linalg.inv(reference) @ probe
    recorded[:, :3, 3] += 0.01  # recorded with its own rounding: must be returned as recorded
    ok = np.ones(n, bool)
    seq = TrackedSequence(
        timestamps_s=np.arange(n, dtype=float),
        transforms={
            "ProbeToTracker": probe,
            "ReferenceToTracker": reference,
            "ProbeToReference": recorded,
        },
        transform_valid={"ProbeToTracker": ok, "ReferenceToTracker": ok, "ProbeToReference": ok},
    )
    got, _ = frame_transforms(seq, "ProbeToReference")
    np.testing.assert_array_equal(got, recorded)
    back, _ = frame_transforms(seq, "ReferenceToProbe")
    np.testing.assert_allclose(back, np.linalg.inv(recorded), atol=1e-9)
    tracker, _ = frame_transforms(seq, "ProbeToTracker")
    np.testing.assert_array_equal(tracker, probe)
    assert "would close a cycle" in caplog.text


def test_per_frame_stacks_must_share_their_frames(random_rigid: Callable[..., np.ndarray]) -> None:
    repo = TransformRepository().set_transform("ProbeToTracker", np.stack([random_rigid()] * 3))
    with pytest.raises(InputError, match="has 4 frames but ProbeToTracker has 3"):
        repo.set_transform("ReferenceToTracker", np.stack([random_rigid()] * 4))
    # replacing the same edge with another length is fine
    repo.set_transform("TrackerToProbe", np.stack([random_rigid()] * 5))
