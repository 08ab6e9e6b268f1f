"""The OpenIGTLink transport: every message taken off the socket, pairing by timestamp.

Real sockets on the loopback (ephemeral ports, bounded timeouts) and pyigtl's own
message packing, so the bytes are those any OpenIGTLink peer would send.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pyigtl import ImageMessage, StringMessage, TransformMessage

from uscal.trackers.igtl import (
    MessageReceiver,
    TrackedStream,
    connect,
    parse_transform_devices,
)
from uscal.trackers.igtl_server import SequenceServer, ServeOptions
from uscal.trackers.interpolate import interpolate_poses
from uscal.trackers.se3 import pose_from_rotvec
from uscal.trackers.sequence import TrackedSequence

REPO = Path(__file__).resolve().parents[2]


def pair_of_sockets() -> tuple[socket.socket, socket.socket]:
    """(server side, client side) of one loopback TCP connection."""
    listener = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(listener.getsockname(), timeout=5.0)
    server, _ = listener.accept()
    listener.close()
    return server, client


def messages_until_end(receiver: MessageReceiver) -> list:
    out = []
    while (item := receiver.get(5.0)) is not None:
        assert item is not False, "the receiver got nothing for 5 s"
        out.append(item)
    return out


def image(value: int, shape=(6, 8)) -> np.ndarray:
    return np.full((1, *shape), value, dtype=np.uint8)


def test_every_message_is_taken_and_malformed_ones_are_skipped():
    server, client = pair_of_sockets()
    receiver = MessageReceiver(client)
    good = [ImageMessage(image(i), timestamp=10.0 + i, device_name="Image").pack()
            for i in range(5)]
    corrupt = bytearray(TransformMessage(np.eye(4), timestamp=1.0, device_name="P").pack())
    corrupt[-1] ^= 0xFF  # body byte flipped: the CRC no longer matches
    truncated_image = bytearray(ImageMessage(image(9), timestamp=2.0, device_name="Image").pack())
    # a body the IMAGE layout cannot hold: pyigtl fails to unpack it (CRC made to match)
    from pyigtl.messages import CRC64

    body = bytes(truncated_image[58:70])
    bad_layout = bytes(truncated_image[:42]) + len(body).to_bytes(8, "big") + \
        CRC64(body).to_bytes(8, "big") + body
    text = StringMessage("hello", timestamp=3.0, device_name="Text").pack()
    server.sendall(good[0] + bytes(corrupt) + good[1] + bad_layout + good[2] + text + good[3]
                   + good[4])
    server.close()
    got = messages_until_end(receiver)
    receiver.close()
    images = [m for m in got if m.kind == "IMAGE"]
    assert [int(m.image[0, 0]) for m in images] == [0, 1, 2, 3, 4]  # none lost, in order
    assert [m.timestamp_s for m in images] == pytest.approx([10, 11, 12, 13, 14], abs=1e-8)
    assert images[0].image.shape == (6, 8)
    assert receiver.malformed == 2
    assert any("CRC mismatch" in r for r in receiver.malformed_reasons)
    assert [m.kind for m in got].count("STRING") == 1  # other types are kept, not parsed
    assert receiver.end_reason == "the server closed the connection"


def test_header_version_2_with_metadata():
    """OpenIGTLink v3 peers (PLUS built with it) send header version 2 and metadata."""
    server, client = pair_of_sockets()
    receiver = MessageReceiver(client)
    message = TransformMessage(np.diag([1.0, 2.0, 3.0, 1.0]), timestamp=5.5, device_name="P")
    message.header_version = 2
    message.metadata = {"TransformStatus": "OK"}
    server.sendall(message.pack())
    server.close()
    (got,) = messages_until_end(receiver)
    receiver.close()
    assert got.kind == "TRANSFORM" and got.timestamp_s == pytest.approx(5.5)
    np.testing.assert_array_equal(got.matrix, np.diag([1.0, 2.0, 3.0, 1.0]))
    assert receiver.malformed == 0


def test_pyigtl_client_would_have_lost_frames_ours_does_not():
    """A burst of 30 images faster than any consumer: all 30 arrive, in order."""
    server, client = pair_of_sockets()
    receiver = MessageReceiver(client)
    server.sendall(b"".join(ImageMessage(image(i), timestamp=1.0 + i / 30, device_name="Image")
                            .pack() for i in range(30)))
    server.close()
    time.sleep(0.2)  # the consumer is late: the queue holds them
    got = messages_until_end(receiver)
    receiver.close()
    assert [int(m.image[0, 0]) for m in got] == list(range(30))


def _stream_of(n: int, *, pose_every: int = 1, lag_s: float = 0.0, skip_poses=()):
    rng = np.random.default_rng(4)
    t_img = 100.0 + np.arange(n) / 20.0
    poses = pose_from_rotvec(rng.normal(0, 0.3, (n, 3)), rng.normal(0, 50, (n, 3)))
    stream = TrackedStream(lag_s=lag_s, transform_devices=(("P", "ProbeToReference"),))
    from uscal.trackers.igtl import ReceivedMessage

    for i in range(n):
        stream.add(ReceivedMessage("IMAGE", "Image", t_img[i], 0.0, image=image(i)[0]))
        if i % pose_every == 0 and i not in skip_poses:
            stream.add(ReceivedMessage("TRANSFORM", "P", t_img[i], 0.0, matrix=poses[i]))
    return stream, t_img, poses


def test_pairing_interpolates_at_image_time_plus_lag():
    lag = 0.013
    stream, t_img, poses = _stream_of(12, lag_s=lag)
    ready = stream.pop_ready()
    # the last images wait for a pose after their time + lag, unless the stream has ended
    assert len(ready) == 11
    stream.end()
    ready += stream.pop_ready()
    assert [f.index for f in ready] == list(range(12))
    expected, ok = interpolate_poses(t_img, poses, np.ones(12, bool), t_img, lag_s=lag,
                                     max_gap_s=1.5 / 20)
    for f in ready:
        if ok[f.index]:
            np.testing.assert_allclose(f.probe_to_reference, expected[f.index], atol=1e-12)
        else:
            assert f.probe_to_reference is None
    assert not ok[-1] and ok[:-1].all()  # no extrapolation past the last pose
    counts = stream.counts()
    assert (counts.paired, counts.unpaired, counts.dropped) == (11, 1, 0)


def test_a_missing_pose_is_not_bridged():
    """A pose left out (PLUS does not send invalid ones): that image gets none."""
    stream, _, _ = _stream_of(10, skip_poses=(4,))
    stream.end()
    frames = stream.pop_ready()
    assert [f.index for f in frames if f.probe_to_reference is None] == [4]
    seq = stream.to_sequence()
    assert seq.transform_valid["ProbeToReference"].tolist() == [i != 4 for i in range(10)]


def test_dropped_frames_and_out_of_order_messages_are_counted():
    from uscal.trackers.igtl import ReceivedMessage

    stream = TrackedStream()
    times = [0.0, 0.1, 0.2, 0.5, 0.6, 0.6, 0.55, 0.7]  # 0.3 and 0.4 missing; two out of order
    for t in times:
        stream.add(ReceivedMessage("IMAGE", "Image", t, 0.0, image=image(0)[0]))
    stream.add(ReceivedMessage("IMAGE", "Image", 0.8, 0.0, image=image(0, (3, 3))[0]))
    stream.add(ReceivedMessage("IMAGE", "Other", 0.9, 0.0, image=image(0)[0]))
    counts = stream.counts(malformed_messages=1)
    assert counts.images == 6
    assert counts.dropped == 2
    assert counts.malformed == 3 + 1  # two out of order, one of another size; the receiver's
    assert counts.devices == {"IMAGE Image": 9, "IMAGE Other": 1}


def test_transform_device_option():
    assert parse_transform_devices(None) is None
    assert parse_transform_devices(["P=ProbeToTracker", "ReferenceToTracker"]) == (
        ("P", "ProbeToTracker"), ("ReferenceToTracker", "ReferenceToTracker"))
    with pytest.raises(ValueError, match="DEVICE=AToB"):
        parse_transform_devices(["Probe"])


def test_server_streams_at_the_rate_and_leaves_out_invalid_poses():
    n = 12
    valid = np.ones(n, bool)
    valid[3] = False
    seq = TrackedSequence(
        timestamps_s=np.arange(n) * 0.05, images=np.arange(n, dtype=np.uint8)[:, None, None]
        * np.ones((1, 4, 5), np.uint8),
        transforms={"ProbeToReference": np.broadcast_to(np.eye(4), (n, 4, 4)).copy()},
        transform_valid={"ProbeToReference": valid},
    )
    server = SequenceServer(seq, ServeOptions(port=0, rate_hz=40.0, accept_timeout_s=5.0,
                                              linger_s=1.0))
    thread = threading.Thread(target=server.serve_one, daemon=True)
    thread.start()
    receiver = MessageReceiver(connect("127.0.0.1", server.port, timeout_s=5.0))
    start = time.perf_counter()
    got = messages_until_end(receiver)
    took = time.perf_counter() - start
    receiver.close()
    thread.join(10.0)
    server.close()
    kinds = [(m.kind, m.device) for m in got]
    assert kinds.count(("IMAGE", "Image")) == n
    assert kinds.count(("TRANSFORM", "ProbeToReference")) == n - 1  # SendValidTransformsOnly
    images = [m for m in got if m.kind == "IMAGE"]
    assert [int(m.image[0, 0]) for m in images] == list(range(n))
    assert images[0].image.shape == (4, 5)
    assert took >= (n - 1) / 40.0 * 0.9  # streamed at its rate, not in one burst


def test_nothing_listening_is_an_input_error():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(ValueError, match=f"cannot connect to the OpenIGTLink server .*:{port}"):
        connect("127.0.0.1", port, timeout_s=2.0)


def test_simulate_serve_command(tmp_path):
    """``uscal simulate serve -o DIR``: the config exists while it serves; every frame comes."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "uscal", "simulate", "serve", "--port", str(port), "-o",
         str(tmp_path / "sim"), "--frames", "6", "--image-size", "400", "300", "--spacing",
         "0.16", "0.15", "--rate-hz", "50", "--wait-seconds", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
                time.sleep(0.2)
        assert (tmp_path / "sim" / "config.xml").is_file()  # written before serving
        sock.settimeout(None)
        receiver = MessageReceiver(sock)
        got = messages_until_end(receiver)
        receiver.close()
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    devices = sorted({(m.kind, m.device) for m in got})
    assert devices == [("IMAGE", "Image"), ("TRANSFORM", "ProbeToTracker"),
                       ("TRANSFORM", "ReferenceToTracker")]
    assert sum(m.kind == "IMAGE" for m in got) == 6
    assert "client 1: sent 6 frames" in out
