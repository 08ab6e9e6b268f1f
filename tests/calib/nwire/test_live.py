"""``uscal live`` against ``uscal simulate serve``'s server over a real loopback socket.

Every case streams a small simulated N-wire capture (50 frames, known truth) from a
:class:`~uscal.trackers.igtl.SequenceServer` in a thread on an ephemeral port, runs
``uscal live`` in process, then ``uscal nwire`` offline on the capture it saved: the
two results must be the same (the live command runs nwire's own pipeline on the saved
capture), and their error against the simulation's truth the same and small. Timeouts
are bounded everywhere, so a broken stream fails the test instead of hanging it.
"""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from uscal.calib.validation import read_truth_json, validate_against_truth
from uscal.cli import main
from uscal.trackers.igtl_server import SequenceServer, ServeOptions
from uscal.trackers.io import read_sequence

N_FRAMES = 50
RATE_HZ = 150.0  # 10x the simulated 15 fps: the tests do not wait for real time

# The simulation's error: noise 0.15 mm per marker, 50 frames. The offline fit of this
# capture is within ~0.1 mm of the truth over the image (mapped mean); 0.5 mm is a bound
# that a wrong pairing (a pose one frame off moves the image ~0.5-1 mm) would exceed.
TRUTH_BOUND_MM = 0.5


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> dict[str, Path]:
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.simulate.nwire import simulate_nwire_capture, write_simulated_capture

    folder = tmp_path_factory.mktemp("live_sim")
    capture = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"), seed=11, n_frames=N_FRAMES, frame_rate_hz=15.0
    )
    files = write_simulated_capture(capture, folder)
    return {"capture": files.capture, "config": files.config, "truth": files.truth}


@contextmanager
def serving(capture: Path, **options) -> Iterator[tuple[SequenceServer, dict]]:
    """A server streaming ``capture`` to one client in a thread; yields (server, report)."""
    # linger: the server waits for the client's result until the client closes (bounded)
    opts = dict(port=0, rate_hz=RATE_HZ, accept_timeout_s=20.0, linger_s=120.0) | options
    server = SequenceServer(read_sequence(capture), ServeOptions(**opts))
    report: dict = {}

    def serve() -> None:
        try:
            report["report"] = server.serve_one()
        except Exception as exc:  # handed to the test
            report["error"] = exc

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield server, report
    finally:
        thread.join(timeout=150.0)
        server.close()
        assert not thread.is_alive(), "the server did not finish"


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def live(simulated, server, tmp_path: Path, capsys, *extra: str) -> tuple[int, str, str]:
    argv = ["live", "--igtl", f"127.0.0.1:{server.port}", "--config", str(simulated["config"]),
            "-o", str(tmp_path / "live.json"), "--capture", str(tmp_path / "live.igs.mha"),
            "--device-timeout", "3", "--connect-timeout", "3", *extra]
    return run(argv, capsys)


def check_same_as_offline(simulated, tmp_path: Path, capsys, *extra: str) -> dict:
    """The live result equals offline ``uscal nwire`` on the saved capture; truth error small."""
    code, _, err = run(["nwire", str(tmp_path / "live.igs.mha"), "--config",
                        str(simulated["config"]), "-o", str(tmp_path / "offline.json"),
                        *extra], capsys)
    assert code == 0, err
    live_result = json.loads((tmp_path / "live.json").read_text(encoding="utf-8"))
    offline = json.loads((tmp_path / "offline.json").read_text(encoding="utf-8"))
    np.testing.assert_allclose(live_result["ImageToProbe"], offline["ImageToProbe"],
                               rtol=0, atol=1e-9)
    assert live_result == offline  # every figure, not only the matrix
    truth = read_truth_json(simulated["truth"])
    errors = [
        validate_against_truth(np.array(r["ImageToProbe"]), truth.image_to_probe,
                               tuple(r["image_size"])).mapped_mean_mm
        for r in (live_result, offline)
    ]
    assert errors[0] == pytest.approx(errors[1], abs=1e-9)
    assert errors[0] < TRUTH_BOUND_MM, errors
    return live_result


def test_live_equals_offline_nwire_and_sends_the_result(simulated, tmp_path, capsys):
    with serving(simulated["capture"]) as (server, report):
        code, out, err = live(simulated, server, tmp_path, capsys, "--send-result")
    assert code == 0, err
    assert err == ""  # not a terminal: no progress display
    assert f"live: {N_FRAMES} images received" in out
    assert "0 without a pose, 0 dropped by the stream, 0 malformed" in out
    assert read_sequence(tmp_path / "live.igs.mha").n_frames == N_FRAMES
    result = check_same_as_offline(simulated, tmp_path, capsys)
    sent = report["report"].received["ImageToProbe"]  # float32 on the wire
    np.testing.assert_allclose(sent, result["ImageToProbe"], rtol=1e-6, atol=1e-5)


def test_frames_dropped_by_the_stream_are_counted(simulated, tmp_path, capsys):
    # every 7th IMAGE and every 5th frame's poses left out: 7 images missing, and the
    # images of frames 5, 10, ... (but 35, whose image is gone too) have no pose
    with serving(simulated["capture"], drop_every=7, drop_pose_every=5) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys)
    assert code == 0, err
    dropped = N_FRAMES // 7
    unpaired = len([i for i in range(1, N_FRAMES + 1) if i % 5 == 0 and i % 7 != 0])
    assert f"live: {N_FRAMES - dropped} images received" in out
    assert f"{unpaired} without a pose, {dropped} dropped by the stream" in out
    saved = read_sequence(tmp_path / "live.igs.mha")
    assert saved.n_frames == N_FRAMES - dropped
    assert int(np.sum(~saved.transform_valid["ProbeToTracker"])) == unpaired
    check_same_as_offline(simulated, tmp_path, capsys)


def test_a_server_that_stops_halfway(simulated, tmp_path, capsys):
    with serving(simulated["capture"], stop_after=N_FRAMES // 2) as (server, report):
        code, out, err = live(simulated, server, tmp_path, capsys, "--send-result")
    assert code == 0, err
    assert f"live: {N_FRAMES // 2} images received" in out
    assert "stopped: the server closed the connection" in out
    assert read_sequence(tmp_path / "live.igs.mha").n_frames == N_FRAMES // 2
    assert report["report"].received == {}  # gone: nobody took the result
    check_same_as_offline(simulated, tmp_path, capsys)


def test_a_server_gone_too_early_is_an_error_but_the_capture_is_saved(simulated, tmp_path,
                                                                      capsys):
    with serving(simulated["capture"], stop_after=5) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys)
    assert code == 2
    assert err.startswith("uscal: error: only ") and err.count("\n") == 1, err
    assert "at least 10 are needed" in err and "live.igs.mha" in err
    assert out == ""
    assert read_sequence(tmp_path / "live.igs.mha").n_frames == 5
    assert not (tmp_path / "live.json").exists()


def test_other_device_names_with_the_matching_options(simulated, tmp_path, capsys):
    rename = {"Image": "US", "ProbeToTracker": "Probe", "ReferenceToTracker": "Ref"}
    with serving(simulated["capture"], rename=rename) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys, "--image-device", "US",
                              "--transform-device", "Probe=ProbeToTracker",
                              "Ref=ReferenceToTracker")
    assert code == 0, err
    assert "transforms: Probe as ProbeToTracker, Ref as ReferenceToTracker" in out
    check_same_as_offline(simulated, tmp_path, capsys)


def test_wrong_device_names_are_one_line_naming_the_devices_seen(simulated, tmp_path, capsys):
    with serving(simulated["capture"], rename={"Image": "US"}, rate_hz=30.0) as (server, _):
        code, _, err = live(simulated, server, tmp_path, capsys, "--device-timeout", "0.5")
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("uscal: error: no IMAGE from device 'Image' after 0.5 s; devices seen:")
    assert "IMAGE US" in err and "TRANSFORM ProbeToTracker" in err
    assert not (tmp_path / "live.json").exists()


def test_wrong_transform_names(simulated, tmp_path, capsys):
    with serving(simulated["capture"], rename={"ProbeToTracker": "P"}, rate_hz=30.0) as (
        server, _,
    ):
        code, _, err = live(simulated, server, tmp_path, capsys, "--device-timeout", "0.5")
    assert code == 2
    assert "no TRANSFORM ProbeToTracker+ReferenceToTracker or ProbeToReference" in err
    assert "TRANSFORM P x" in err


def test_probe_to_reference_and_a_lag(simulated, tmp_path, capsys):
    """One ProbeToReference stream, and --tracker-lag: offline nwire with the same lag agrees."""
    with serving(simulated["capture"], transforms=("ProbeToReference",)) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys, "--tracker-lag", "0.01")
    assert code == 0, err
    assert "transforms: ProbeToReference" in out
    result = check_same_as_offline(simulated, tmp_path, capsys, "--tracker-lag", "0.01")
    assert result["tracker_lag_s"] == pytest.approx(0.01)


def test_frames_criterion_stops_early(simulated, tmp_path, capsys):
    with serving(simulated["capture"], rate_hz=40.0) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys, "--frames", "15")
    assert code == 0, err
    assert "stopped: 15 accepted frames (--frames 15)" in out
    # the capture holds every frame received by then (how many depends on the machine)
    assert 15 <= read_sequence(tmp_path / "live.igs.mha").n_frames <= N_FRAMES
    check_same_as_offline(simulated, tmp_path, capsys)


def test_unreachable_server_is_one_line(simulated, tmp_path, capsys):
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    code, out, err = run(["live", "--igtl", f"127.0.0.1:{port}", "--config",
                          str(simulated["config"]), "-o", str(tmp_path / "r.json"),
                          "--capture", str(tmp_path / "c.igs.mha")], capsys)
    assert code == 2
    assert err.startswith(
        f"uscal: error: cannot connect to the OpenIGTLink server 127.0.0.1:{port}"
    )
    assert err.count("\n") == 1 and out == ""
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_finishes_with_what_was_accepted(simulated, capsys):
    """run_live stops on KeyboardInterrupt with the frames accepted so far."""
    from uscal.calib import read_calibration_config
    from uscal.calib.nwire.live import LiveCalibration, LiveOptions, run_live
    from uscal.trackers.igtl import MessageReceiver, TrackedStream, connect

    session = LiveCalibration(read_calibration_config(simulated["config"]))

    def interrupt(figures) -> None:
        if figures.fit_frames:  # once there are running figures
            raise KeyboardInterrupt

    with serving(simulated["capture"], rate_hz=20.0) as (server, _):
        receiver = MessageReceiver(connect("127.0.0.1", server.port, timeout_s=3.0))
        try:
            outcome = run_live(receiver, TrackedStream(), session,
                               LiveOptions(update_s=0.05), interrupt)
        finally:
            receiver.close()
    assert outcome.stop_reason == "interrupted (Ctrl-C)"
    assert 10 <= outcome.figures.accepted < N_FRAMES
    assert outcome.figures.radius95_mm > 0 and np.isfinite(outcome.figures.pre3d_mm)
    assert 0 < outcome.figures.wire_coverage <= 1 and 0 < outcome.figures.image_coverage <= 1


def test_a_target_radius_stops_at_the_first_fit_below_it(simulated, tmp_path, capsys):
    with serving(simulated["capture"], rate_hz=40.0) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys, "--target-radius-mm", "5",
                              "--update-seconds", "0.05")
    assert code == 0, err
    assert "(--target-radius-mm 5)" in out
    check_same_as_offline(simulated, tmp_path, capsys)


def test_frames_below_what_a_calibration_needs_are_refused(simulated, tmp_path, capsys):
    from uscal.calib.nwire.live import MIN_LIVE_FRAMES

    code, _, err = run(["live", "--igtl", "127.0.0.1:9", "--config", str(simulated["config"]),
                        "-o", str(tmp_path / "r.json"), "--frames", str(MIN_LIVE_FRAMES - 1)],
                       capsys)
    assert code == 2 and f"argument --frames: need at least {MIN_LIVE_FRAMES}" in err


def test_the_display_text(simulated):
    from uscal._commands.live import display_lines
    from uscal.calib.nwire.live import LiveFigures

    lines = display_lines(LiveFigures(12.3, 184, 171, 169, 2, 1, 0, 0.42, 0.9, 0.412, 0.365,
                                      0.0712, 169), where="127.0.0.1:18944", target_mm=0.05)
    text = "\n".join(lines)
    assert "received   184" in text and "accepted   169" in text and "dropped 1" in text
    assert "image area  42 %" in text and "wire lengths  90 %" in text
    assert "PRE3D 0.365 mm" in text and "0.071 mm (target 0.05 mm)" in text


def test_a_failure_after_the_work_writes_no_result_but_keeps_the_capture(
    simulated, tmp_path, capsys, monkeypatch
):
    """The output contract, with its one stated exception: the capture is saved either way."""
    import uscal._commands.nwire as nwire
    from uscal._errors import InputError

    real = nwire.write_outputs

    def fails(*args, **kwargs):
        real(*args, **kwargs)  # the result JSON is staged...
        raise InputError("injected failure after the work")  # ...and must not appear

    monkeypatch.setattr(nwire, "write_outputs", fails)  # uscal live imports it when it runs
    with serving(simulated["capture"]) as (server, _):
        code, out, err = live(simulated, server, tmp_path, capsys)
    assert code == 2 and err == "uscal: error: injected failure after the work\n"
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.igs.mha"]  # no leftovers
    assert read_sequence(tmp_path / "live.igs.mha").n_frames == N_FRAMES


def test_the_display_redraws_its_block_on_a_terminal(monkeypatch, capsys):
    import sys

    from uscal._commands.live import _Display
    from uscal.calib.nwire.live import LiveFigures

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    display = _Display("h:1", None)
    figures = LiveFigures(1.0, 10, 9, 9, 0, 0, 0, 0.2, 0.3)
    display(figures, force=True)
    display(figures, force=True)
    err = capsys.readouterr().err
    assert err.count("uscal live h:1") == 2
    assert err.count("\x1b[5F") == 1  # the second draw moves up over the first
    assert "2D RMS    -" in err  # no fit yet


def test_the_display_is_quiet_off_a_terminal(capsys):
    from uscal._commands.live import _Display
    from uscal.calib.nwire.live import LiveFigures

    _Display("h:1", None)(LiveFigures(1.0, 10, 9, 9, 0, 0, 0, 0.2, 0.3), force=True)
    assert capsys.readouterr().err == ""


def test_the_real_plus_capture_streamed_live(real_capture_path, fcal20_config_path, tmp_path,
                                             capsys):
    """PLUS's fCal 2.0 recording (820 x 616, MFA; its first 60 frames) streamed live.

    The same as offline nwire on the saved capture; and within float32 rounding of nwire
    on the original frames (OpenIGTLink sends matrices as float32: ~1e-7 relative, so
    about 1e-4 mm at a tracker distance of 1 m).
    """
    from uscal.trackers.io import write_sequence

    real_capture_path_60 = tmp_path / "real60.igs.mha"
    write_sequence(read_sequence(real_capture_path).select_frames(slice(0, 60)),
                   real_capture_path_60)
    real_capture_path = real_capture_path_60
    with serving(real_capture_path, rate_hz=400.0) as (server, _):
        code, out, err = live({"config": fcal20_config_path}, server, tmp_path, capsys)
    assert code == 0, err
    assert "live: 60 images received" in out and "60 accepted" in out
    code, _, err = run(["nwire", str(tmp_path / "live.igs.mha"), "--config",
                        str(fcal20_config_path), "-o", str(tmp_path / "offline.json")], capsys)
    assert code == 0, err
    code, _, err = run(["nwire", str(real_capture_path), "--config", str(fcal20_config_path),
                        "-o", str(tmp_path / "original.json")], capsys)
    assert code == 0, err
    live_result, offline, original = (
        json.loads((tmp_path / name).read_text(encoding="utf-8"))
        for name in ("live.json", "offline.json", "original.json")
    )
    assert live_result == offline
    i2p = np.array(live_result["ImageToProbe"])
    np.testing.assert_allclose(i2p, original["ImageToProbe"], rtol=0, atol=1e-4)
    assert live_result["image_size"] == [820, 616]


def test_images_that_are_not_8_bit_are_named_in_the_error(simulated, tmp_path, capsys,
                                                          monkeypatch):
    """A server sending 16-bit frames: every IMAGE is skipped as malformed, and the error
    line says so instead of claiming that no image came."""
    import pyigtl

    real = pyigtl.ImageMessage
    monkeypatch.setattr(  # the server packs 16-bit pixels (the client parses them as sent)
        pyigtl, "ImageMessage", lambda image, **kw: real(np.asarray(image, np.uint16), **kw)
    )
    with serving(simulated["capture"], rate_hz=30.0) as (server, _):
        code, _, err = live(simulated, server, tmp_path, capsys, "--device-timeout", "0.3")
    assert code == 2 and err.count("\n") == 1
    assert "no IMAGE from device 'Image' after 0.3 s" in err
    assert "malformed messages skipped (IMAGE Image: not one 8-bit slice" in err
