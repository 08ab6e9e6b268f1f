"""Detection on several workers and while reading: the same result, byte for byte."""

from __future__ import annotations

import json
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.calib.nwire._parallel import available_cores, ordered_map, resolve_jobs
from uscal.calib.nwire.capture_detection import detect_capture, estimate_pixel_spacing
from uscal.calib.nwire.capture_stream import _PendingDots, open_capture_stream, read_and_detect
from uscal.calib.nwire.config import read_calibration_config
from uscal.cli import main
from uscal.trackers.io import read_sequence


@pytest.fixture(scope="module")
def config(fcal20_config_path: Path):
    return read_calibration_config(fcal20_config_path)


@pytest.fixture(scope="module")
def real(real_capture_path: Path):
    return read_sequence(real_capture_path)


def _fingerprint(detection) -> list:
    """Everything a detection says, frame by frame, as bytes (NaN-safe, order-sensitive)."""
    frames = [
        (
            f.ok,
            f.status,
            f.labelled_by,
            f.points_px.tobytes(),
            f.candidates_px.tobytes(),
            f.candidate_scores.tobytes(),
            f.line_fits.tobytes(),
            f.image_to_phantom.tobytes(),
            np.float64(f.labelling_score_mm).tobytes(),
            np.float64(f.labelling_runner_up_mm).tobytes(),
        )
        for f in detection.frames
    ]
    return [*frames, repr(detection.spacing)]


def test_nwire_json_is_byte_identical_for_any_number_of_workers_and_low_memory(
    real_capture_path: Path, fcal20_config_path: Path, tmp_path: Path, capsys
):
    outputs = []
    for extra in (["--jobs", "1"], ["--jobs", "2"], ["--jobs", "3", "--low-memory"]):
        out = tmp_path / f"nwire{len(outputs)}.json"
        argv = ["nwire", str(real_capture_path), "--config", str(fcal20_config_path), "-o",
                str(out), *extra]  # fmt: skip
        assert main(argv) == 0, capsys.readouterr().err
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]
    assert json.loads(outputs[2])["image_size"] == [820, 616]  # kept without the frames


def test_a_run_keeps_the_frames_only_for_a_report_that_draws_them():
    from argparse import Namespace

    from uscal._commands._capture import keeps_frames

    assert not keeps_frames(Namespace(report=None, low_memory=False))
    assert keeps_frames(Namespace(report=Path("report"), low_memory=False))
    assert not keeps_frames(Namespace(report=Path("report"), low_memory=True))  # then refused
    assert not keeps_frames(Namespace(low_memory=False))  # uscal detect: no report


def test_all_dots_share_the_line_top_hats_and_equal_each_disk_alone(real, config):
    from uscal.calib.nwire.detection import _Detector

    detector = _Detector.prepare(config.phantom, config.segmentation)
    assert len(detector.disk_radii_px) == 2  # the first disk and the retry's smaller one
    for image in real.images[::37]:
        both = detector.all_dots(image)
        for radius in detector.disk_radii_px:
            alone = detector.cached_dots(image, None, radius)
            assert both[radius].centres_px.tobytes() == alone.centres_px.tobytes()
            assert both[radius].scores.tobytes() == alone.scores.tobytes()
            assert both[radius].found == alone.found


def test_detect_capture_is_the_same_on_one_and_on_three_workers(real, config):
    # frames 0..59 and a mirrored copy: a capture where some frames fail and are retried
    images = np.concatenate([real.images[:30], real.images[30:60, :, ::-1]])
    one = detect_capture(images, config.phantom, config.segmentation, n_jobs=1)
    three = detect_capture(images, config.phantom, config.segmentation, n_jobs=3)
    assert _fingerprint(one) == _fingerprint(three)
    assert one.segmented == 60


def test_the_spacing_estimate_stops_at_the_same_frame_whatever_the_workers(real, config):
    one = estimate_pixel_spacing(real.images, config.phantom, config.segmentation, n_jobs=1)
    four = estimate_pixel_spacing(real.images, config.phantom, config.segmentation, n_jobs=4)
    assert one == four
    assert one.frames_used == 10 and one.frames_tried >= 10


@pytest.mark.parametrize("low_memory", [False, True])
def test_detection_while_reading_equals_detection_of_the_read_frames(
    real_capture_path: Path, real, config, low_memory: bool
):
    with open_capture_stream(real_capture_path, low_memory=low_memory, n_jobs=2) as stream:
        streamed = read_and_detect(
            stream, config.phantom, config.segmentation, n_jobs=2, low_memory=low_memory
        )
    whole = detect_capture(real.images, config.phantom, config.segmentation, n_jobs=1)
    assert _fingerprint(streamed.detection) == _fingerprint(whole)
    assert streamed.image_size == real.image_size
    assert (streamed.sequence.images is None) == low_memory
    np.testing.assert_array_equal(streamed.sequence.image_valid, real.image_valid)


def test_frames_handed_on_while_reading_are_the_frames_read(real_capture_path: Path, real):
    seen: list[tuple[int, np.ndarray]] = []
    kept = read_sequence(real_capture_path, on_frame=lambda i, f: seen.append((i, f.copy())))
    assert [i for i, _ in seen] == list(range(real.n_frames))
    np.testing.assert_array_equal(np.stack([f for _, f in seen]), real.images)
    np.testing.assert_array_equal(kept.images, real.images)
    frames: list[np.ndarray] = []
    none = read_sequence(real_capture_path, on_frame=lambda i, f: frames.append(f),
                         keep_images=False)  # fmt: skip
    assert none.images is None
    np.testing.assert_array_equal(np.stack(frames), real.images)
    np.testing.assert_array_equal(none.timestamps_s, real.timestamps_s)


def test_ordered_map_keeps_the_order_and_stops_early():
    assert list(ordered_map(lambda i: i * i, range(50), 3)) == [i * i for i in range(50)]
    produced: list[int] = []

    def items():
        for i in range(10_000):
            produced.append(i)
            yield i

    results = ordered_map(lambda i: -i, items(), 2)
    assert [next(results) for _ in range(5)] == [0, -1, -2, -3, -4]
    results.close()
    assert len(produced) < 200  # consumed lazily, not all at once


def test_dots_no_worker_has_started_are_found_by_the_thread_that_asks():
    release = threading.Event()
    threads: dict[int, str] = {}

    def dots_of(image: np.ndarray) -> dict:
        index = int(image[0, 0])
        if index == 0:
            release.wait(10)  # the only worker is held on frame 0
        threads[index] = threading.current_thread().name
        return {3: index * 10}

    with ThreadPoolExecutor(1, thread_name_prefix="worker") as pool:
        pending = _PendingDots(pool, dots_of)
        for i in range(5):
            pending.submit(np.full((2, 2), i, np.uint8))
        assert pending[4] == {3: 40}  # queued behind frame 0: taken back, done here
        assert threads[4] == threading.current_thread().name
        release.set()
        assert [pending[i] for i in range(5)] == [{3: 10 * i} for i in range(5)]
        assert pending[1:3] == [{3: 10}, {3: 20}] and len(pending) == 5
    assert threads[0].startswith("worker")


def test_the_number_of_workers_is_checked():
    assert resolve_jobs(None) == available_cores() >= 1
    assert resolve_jobs(2) == 2
    for bad in (0, -1, True, 2.0, 10_000):
        with pytest.raises(InputError, match="n_jobs"):
            resolve_jobs(bad)


def test_a_stream_closed_early_stops_its_reader(real_capture_path: Path):
    with open_capture_stream(real_capture_path, low_memory=True, n_jobs=1) as stream:
        first = next(stream.frames())
    assert first[0] == 0 and first[1].shape == (616, 820)
    assert not stream._thread.is_alive()


def test_the_readers_error_reaches_the_caller(tmp_path: Path):
    from uscal._errors import SequenceFormatError

    bad = tmp_path / "bad.igs.mha"
    bad.write_bytes(b"ObjectType = Image\nNDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\n"
                    b"ElementDataFile = LOCAL\n" + bytes(5))  # fmt: skip
    with open_capture_stream(bad) as stream:
        assert list(stream.frames()) == []
        with pytest.raises(SequenceFormatError, match="truncated"):
            stream.result()


def test_an_nwire_run_imports_no_scipy_or_matplotlib(
    real_capture_path: Path, fcal20_config_path: Path, tmp_path: Path
):
    """The default run: no scipy module at all (its fit, GLS whitening and radius95 are
    numpy only: scipy.sparse and scipy.special cost ~0.2 s of import under the GIL)."""
    import subprocess

    code = (
        "import sys\n"
        "from uscal.cli import main\n"
        f"code = main(['nwire', {str(real_capture_path)!r}, '--config', "
        f"{str(fcal20_config_path)!r}, '-o', {str(tmp_path / 'r.json')!r}])\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'matplotlib'))\n"
        "print(code, heavy)\n"
    )
    import os

    repo = Path(__file__).resolve().parents[3]  # this checkout's uscal, not an installed one
    path = os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "0 []"
