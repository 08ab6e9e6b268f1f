"""``uscal simulate nwire -o DIR``: a simulated tracked N-wire capture with known truth."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from uscal._commands._types import integer_in, number_in, seed, speed_of_sound
from uscal._files import Paths

ORDER = 70
NAME = "simulate"
HELP = "simulate tracked captures with known truth"


def phantom_input(text: str) -> Path | None:
    """The file a ``--phantom`` value names (None for a built-in name)."""
    from uscal.phantoms.registry import builtin_names

    return None if text in builtin_names() else Path(text)


def load_phantom(text: str) -> Any:
    """A built-in name, a phantom spec (.json/.yaml) or a PLUS XML file, as a definition."""
    from uscal._errors import InputError
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.phantoms.plus_xml import read_phantom_definition
    from uscal.phantoms.registry import builtin_names

    if text in builtin_names():
        return builtin_phantom(text).definition
    path = Path(text)
    if path.is_file():
        if path.suffix.lower() in (".json", ".yaml", ".yml"):
            from uscal.phantoms.spec import read_phantom_spec

            return read_phantom_spec(path).definition
        return read_phantom_definition(path)
    raise InputError(
        f"{text}: not a built-in phantom ({', '.join(builtin_names())}), a phantom spec "
        "(.json, .yaml) nor a PLUS XML file"
    )


def add_phantom_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--phantom",
        default="fcal-2.0",
        metavar="NAME|XML",
        help="fcal-2.0 (default), fcal-3.1, a phantom spec (.json/.yaml, as for uscal "
        "phantom) or a PLUS config / PhantomDefinition XML file",
    )


def add_simulation_options(
    parser: argparse.ArgumentParser, *, frames: int = 100, tracker_noise_mm: float = 0.15
) -> None:
    """Options shared by ``uscal simulate nwire`` and ``uscal demo`` (with their defaults).

    :func:`simulation_options` turns them into the simulation's options object.
    """
    parser.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--frames",
        type=integer_in(2, 10**9, "a number of frames", "frames"),
        default=frames,
        metavar="N",
        help=f"frames (default {frames})",
    )
    parser.add_argument(
        "--image-size",
        type=integer_in(16, 100_000, "a size in px", "px"),
        nargs=2,
        default=(640, 480),
        metavar=("W", "H"),
        help="image width and height in px (default 640 480)",
    )
    parser.add_argument(
        "--spacing",
        type=number_in(0.001, 10.0, unit="mm/px"),
        nargs=2,
        default=(0.1, 0.093),
        metavar=("SX", "SY"),
        help="true pixel spacing in mm/px along u and v (default 0.1 0.093)",
    )
    parser.add_argument(
        "--frame-rate",
        type=number_in(0.1, 1000.0, unit="Hz"),
        default=10.0,
        metavar="HZ",
        help="image rate (default 10)",
    )
    parser.add_argument(
        "--tracker-noise-mm",
        type=number_in(0.0, 10.0, unit="mm"),
        nargs="+",
        default=[tracker_noise_mm],
        metavar="MM",
        help="3D RMS noise of each tracked marker: one value for both tools, or PROBE "
        f"REFERENCE (default {tracker_noise_mm:g}, Polaris-like; 0 = noise-free)",
    )
    parser.add_argument(
        "--noise-correlation-s",
        type=number_in(0.0, 60.0, unit="s"),
        default=0.0,
        metavar="S",
        help="correlation time of the tracker noise (default 0: white)",
    )
    parser.add_argument(
        "--timestamp-jitter-s",
        type=number_in(0.0, 0.1, unit="s"),
        default=0.0005,
        metavar="S",
        help="SD of the image timestamps about the acquisition times (default 0.0005)",
    )
    parser.add_argument(
        "--lag-s",
        type=number_in(-5.0, 5.0, unit="s"),
        default=0.0,
        metavar="S",
        help="tracker lag: tracker timestamps late by S seconds (default 0)",
    )
    _add_motion_and_file_options(parser)


def _add_motion_and_file_options(parser: argparse.ArgumentParser) -> None:
    """The motion, probe, medium and output options of :func:`add_simulation_options`."""
    parser.add_argument(
        "--lose-wires",
        type=number_in(0.0, 0.6),
        default=0.0,
        metavar="FRACTION",
        help="fraction of the sweep (0..0.6) spent sliding off the side or past the wire ends",
    )
    parser.add_argument(
        "--max-tilt-deg",
        type=number_in(0.0, 60.0, unit="deg"),
        default=15.0,
        metavar="DEG",
        help="amplitude of the elevation tilt (default 15)",
    )
    parser.add_argument(
        "--max-yaw-deg",
        type=number_in(0.0, 60.0, unit="deg"),
        default=15.0,
        metavar="DEG",
        help="amplitude of the yaw about the depth axis (default 15)",
    )
    parser.add_argument(
        "--max-roll-deg",
        type=number_in(0.0, 60.0, unit="deg"),
        default=12.0,
        metavar="DEG",
        help="amplitude of the in-plane roll (default 12)",
    )
    parser.add_argument(
        "--flip-probe", action="store_true", help="probe turned round (image u reversed)"
    )
    parser.add_argument(
        "--convex",
        type=number_in(1.0, 1000.0),
        nargs=2,
        metavar=("RADIUS_MM", "ANGLE_DEG"),
        help="a convex (curvilinear) probe: images show only the fan of a transducer face of "
        "this radius (mm) and opening angle (10..150 degrees; e.g. 50 60), black outside it",
    )
    parser.add_argument(
        "--phantom-registration-error-mm",
        type=number_in(0.0, 10.0, unit="mm"),
        default=0.0,
        metavar="MM",
        help="RMS error of the PhantomToReference written to config.xml over the wires "
        "(default 0: the truth)",
    )
    parser.add_argument(
        "--speed-of-sound",
        type=speed_of_sound,
        default=1540.0,
        metavar="M_PER_S",
        help="speed of sound in the phantom's medium (the scanner assumes 1540; e.g. 1480 "
        "for water at 20 C stretches the depths by 4 %%; default 1540)",
    )
    parser.add_argument(
        "--chain-from",
        type=Path,
        metavar="TRUTH_JSON",
        help="reuse ImageToProbe, PhantomToReference and ReferenceToTracker of an earlier "
        "truth.json (an independent capture of the same setup; --spacing is then ignored)",
    )
    parser.add_argument(
        "--dropout-probability",
        type=number_in(0.0, 1.0),
        default=0.02,
        metavar="P",
        help="probability of a dark frame or dark side per frame (default 0.02)",
    )
    parser.add_argument(
        "--rotation-defect",
        type=number_in(0.0, 0.1),
        default=0.0,
        metavar="D",
        help="write the tracker matrices orthonormal only to about D, as real EM and optical "
        "trackers do (e.g. 5e-4; default 0: exact)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Simulate tracked ultrasound captures whose every transform is known.",
    )
    kinds = parser.add_subparsers(dest="kind", metavar="KIND")
    nwire = kinds.add_parser(
        "nwire",
        help="a freehand N-wire phantom capture: capture.igs.mha, config.xml, truth.json",
        description=(
            "Simulate a freehand sweep over an N-wire phantom: a truth chain (ImageToProbe "
            "with sx != sy, PhantomToReference, ReferenceToTracker, lag), a smooth motion "
            "with reversals, tilt and rotation, B-mode frames (wire echoes, reverberation, "
            "speckle, near-field band, clutter, dropouts) and optical-tracker noise. Writes "
            "DIR/capture.igs.mha, DIR/config.xml (PLUS device set) and DIR/truth.json "
            "(schema uscal.truth/1)."
        ),
    )
    nwire.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    add_phantom_option(nwire)
    add_simulation_options(nwire)
    nwire.set_defaults(run=run, paths=paths)
    from uscal._commands._serve import register_serve

    register_serve(kinds, lambda p: (add_phantom_option(p), add_simulation_options(p)))
    parser.set_defaults(run=_usage(parser))


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and the output folder of ``run``, checked before the work (uscal._files)."""
    return Paths(inputs=(args.chain_from, phantom_input(args.phantom)), folders=(args.output,))


def _usage(parser: argparse.ArgumentParser):
    def run_usage(args: argparse.Namespace) -> int:
        print(
            "uscal: error: simulate: choose what to simulate: nwire or serve (see uscal simulate "
            "--help)",
            file=sys.stderr,
        )
        return 2

    return run_usage


def _available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (None where there is none)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _check_fits_in_memory(n_frames: int, width: int, height: int) -> None:
    """InputError, with the size it would need, when the simulation cannot fit in memory.

    The uint8 frames are held about three times (rendered, compressed for the
    file, read back by ``uscal demo``), plus the per-frame geometry (~2 KB) and
    the float32 buffers of one frame being rendered.
    """
    from uscal._errors import InputError

    needed = n_frames * (3 * width * height + 2048) + 64 * width * height
    available = _available_memory_bytes()
    if available is not None and needed > available:
        raise InputError(
            f"{n_frames} frames of {width}x{height} px would need about {_size(needed)} of "
            f"memory, {_size(available)} is available: lower --frames or --image-size"
        )


def _size(n_bytes: float) -> str:
    """``n_bytes`` in B, KB, ... PB (powers of 1000), 3 significant digits."""
    units = ("B", "KB", "MB", "GB", "TB", "PB")
    for unit in units[:-1]:
        if n_bytes < 1000:
            return f"{n_bytes:.3g} {unit}"
        n_bytes /= 1000
    return f"{n_bytes:.3g} {units[-1]}"


def _chain_from(path: Path) -> dict[str, Any]:
    """ImageToProbe, PhantomToReference and ReferenceToTracker of a truth.json."""
    from uscal._errors import InputError
    from uscal._readers import read_json
    from uscal.calib.validation import read_truth_json
    from uscal.trackers.se3 import as_rigid_transform

    truth = read_truth_json(path)
    data = read_json(path)
    if "ReferenceToTracker" not in data:
        raise InputError(f"{path}: no ReferenceToTracker (not written by uscal simulate)")
    try:
        reference_to_tracker = as_rigid_transform(data["ReferenceToTracker"], "ReferenceToTracker")
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    return {
        "image_to_probe": truth.image_to_probe,
        "phantom_to_reference": truth.phantom_to_reference,
        "reference_to_tracker": reference_to_tracker,
    }


def simulation_options(args: argparse.Namespace) -> Any:
    """The :class:`~uscal.simulate.nwire_geometry.NWireSimulationOptions` of the flags."""
    from uscal._errors import InputError
    from uscal.simulate.nwire_geometry import NWireSimulationOptions

    noise = args.tracker_noise_mm
    if len(noise) > 2:
        raise InputError(f"--tracker-noise-mm takes one or two values, got {len(noise)}")
    return NWireSimulationOptions(
        n_frames=args.frames,
        image_size_px=tuple(args.image_size),
        spacing_mm_per_px=tuple(args.spacing),
        frame_rate_hz=args.frame_rate,
        tracker_lag_s=args.lag_s,
        tracker_noise_mm=tuple(noise) if len(noise) == 2 else noise[0],
        tracker_noise_correlation_s=args.noise_correlation_s,
        timestamp_jitter_s=args.timestamp_jitter_s,
        max_tilt_deg=args.max_tilt_deg,
        max_yaw_deg=args.max_yaw_deg,
        max_roll_deg=args.max_roll_deg,
        lose_wires_fraction=args.lose_wires,
        flip_probe=args.flip_probe,
        speed_of_sound_m_per_s=args.speed_of_sound,
        **(
            {}
            if args.convex is None
            else {"fan_radius_mm": args.convex[0], "fan_angle_deg": args.convex[1]}
        ),
    )


def simulate_from_args(args: argparse.Namespace, output: Path) -> tuple[Any, Any]:
    """Simulate and write a capture from the parsed options; return (capture, files)."""
    import numpy as np

    from uscal.simulate.nwire import (
        BModeParameters,
        perturbed_phantom_to_reference,
        simulate_nwire_capture,
        write_simulated_capture,
    )

    options = simulation_options(args)
    _check_fits_in_memory(args.frames, *args.image_size)
    phantom = load_phantom(args.phantom)
    chain: dict[str, Any] = {}
    if args.chain_from is not None:
        chain = _chain_from(args.chain_from)
    capture = simulate_nwire_capture(
        phantom,
        options,
        seed=args.seed,
        bmode=BModeParameters(dropout_probability=args.dropout_probability),
        **chain,
    )
    stated = None
    if args.phantom_registration_error_mm > 0.0:
        stated = perturbed_phantom_to_reference(
            capture.geometry,
            error_mm=args.phantom_registration_error_mm,
            seed=np.random.default_rng([args.seed, 7]),
        )
    files = write_simulated_capture(
        capture, output, phantom_to_reference=stated, rotation_defect=args.rotation_defect
    )
    return capture, files


def run(args: argparse.Namespace) -> int:
    capture, files = simulate_from_args(args, args.output)
    g = capture.geometry
    w, h = g.image_size_px
    dropouts = sum(1 for d in capture.dropout if d)
    print(
        f"simulated {g.n_frames} frames of {w}x{h} px, spacing {g.spacing_mm_per_px[0]:g} x "
        f"{g.spacing_mm_per_px[1]:g} mm/px; every wire visible in {int(g.all_visible.sum())}, "
        f"{dropouts} dropout(s); tracker lag {g.tracker_lag_s * 1000:g} ms"
    )
    from uscal._files import final_path

    for path in (files.capture, files.config, files.truth):
        print(f"wrote {final_path(path)}")
    return 0
