"""Simulated tracked N-wire captures with known truth.

Real captures never tell the true ``ImageToProbe``. This module makes a
capture whose every transform is known: a truth chain (``ImageToProbe`` with
a generic rotation and ``sx != sy``, ``PhantomToReference``,
``ReferenceToTracker``, a tracker lag), a freehand-like probe motion over the
phantom, the exact image points where each wire crosses the image plane, and
what an optical tracker would have reported (marker noise, timestamp jitter,
late timestamps).

Frames and conventions (DESIGN.md): ``AToB`` maps points of A into B; the
Image frame is in pixels (``u`` = column, ``v`` = row, first pixel centre at
(0, 0)); ``ImageToProbe``'s first two columns have lengths ``sx``, ``sy``
mm/px. Lag: ``tracker_lag_s > 0`` means the tracker timestamps are late, i.e.
the pose that belongs to an image taken at ``t`` is the recorded tracker pose
interpolated at ``t + tracker_lag_s``. The stored per-frame transforms are
therefore the true poses at ``timestamp - tracker_lag_s`` (plus noise).

Tracker noise model: each tool carries four retro-reflective markers (the
layout of a common passive tool, spread over ~90 mm); every marker position
measured in the Tracker frame gets isotropic Gaussian noise whose 3D RMS is
``tracker_noise_mm`` (Polaris-like: 0.1-0.25 mm), optionally correlated over
time (first-order autoregressive with correlation time
``tracker_noise_correlation_s``); the reported pose is the least-squares
rigid fit of the tool's marker layout to the noisy markers (Arun et al.
1987, the SVD form of Horn's method), as a tracker does.

Layers: :func:`simulate_nwire_geometry` (truth, motion, poses, exact dots, in
:mod:`uscal.simulate.nwire_geometry`; the motion is in
:mod:`uscal.simulate.trajectory`),
:func:`simulate_nwire_capture` (plus B-mode frames rendered by
:mod:`uscal.simulate.bmode`) and :func:`write_simulated_capture`
(``capture.igs.mha``, a PLUS device-set ``config.xml`` and ``truth.json`` of
schema ``uscal.truth/1``).
"""

from __future__ import annotations

import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._files import all_or_nothing, output_folder, write_json
from uscal.simulate.bmode import BModeParameters, FanGeometry, render_frames
from uscal.simulate.nwire_geometry import (
    NWireSimulationOptions,
    SimulatedNWire,
    make_truth_chain,
    simulate_nwire_geometry,
)
from uscal.simulate.trajectory import nominal_image_axes
from uscal.trackers.markers import MARKER_LAYOUT_MM
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "MARKER_LAYOUT_MM",
    "BModeParameters",
    "CaptureFiles",
    "FanGeometry",
    "NWireSimulationOptions",
    "SimulatedCapture",
    "SimulatedNWire",
    "device_set_config",
    "make_truth_chain",
    "perturbed_phantom_to_reference",
    "segmentation_attributes",
    "simulate_nwire_capture",
    "simulate_nwire_geometry",
    "with_rotation_defects",
    "write_simulated_capture",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SimulatedCapture:
    """A simulated tracked N-wire capture: geometry, B-mode images and dropouts.

    Attributes
    ----------
    geometry : SimulatedNWire
        Truth chain, motion, recorded poses and exact dots.
    images : (N, H, W) ndarray of uint8
        B-mode frames, MF orientation.
    dropout : tuple of str
        Per frame: "" or the kind of dropout ("dark frame", "dark side").
    bmode : BModeParameters
        The renderer's parameters.
    """

    geometry: SimulatedNWire
    images: NDArray[np.uint8]
    dropout: tuple[str, ...]
    bmode: BModeParameters

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return self.geometry.n_frames

    def to_sequence(self, *, rotation_defect: float = 0.0, seed: int = 0) -> TrackedSequence:
        """The capture as a :class:`TrackedSequence` (ProbeToTracker, ReferenceToTracker).

        ``rotation_defect`` > 0 writes the tracker matrices as a real tracker
        does, orthonormal only to about that much (:func:`with_rotation_defects`,
        seeded by ``seed``); the poses they stand for are unchanged.
        """
        g = self.geometry
        n = g.n_frames
        rng = np.random.default_rng(seed)
        return TrackedSequence(
            timestamps_s=g.timestamps_s.copy(),
            images=self.images,
            image_valid=np.ones(n, dtype=bool),
            transforms={
                "ProbeToTracker": with_rotation_defects(g.probe_to_tracker, rotation_defect, rng),
                "ReferenceToTracker": with_rotation_defects(
                    g.reference_to_tracker_measured, rotation_defect, rng
                ),
            },
            transform_valid={
                "ProbeToTracker": np.ones(n, dtype=bool),
                "ReferenceToTracker": np.ones(n, dtype=bool),
            },
            orientation="MF",
            frame_fields={"FrameNumber": tuple(str(i) for i in range(n))},
        )

    def truth_dict(self) -> dict[str, Any]:
        """``uscal.truth/1`` content (see :meth:`SimulatedNWire.truth_dict`) + ``dropout``."""
        truth = self.geometry.truth_dict()
        truth["dropout"] = list(self.dropout)
        return truth


def _floor_lines(
    geometry: SimulatedNWire, depth_below_mm: float
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
    """Trace in each image (ImageMm, mm) of a plane ``depth_below_mm`` below the last pattern."""
    _, v_axis, _ = nominal_image_axes(geometry.phantom)
    last = geometry.phantom.patterns[-1]
    normal = last.plane_normal
    if normal @ v_axis < 0:
        normal = -normal
    point = np.mean([w.front_mm for w in last.wires], axis=0) + depth_below_mm * normal
    sx, sy = geometry.imaging_spacing_mm_per_px
    lines: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = []
    for pose in geometry.image_to_phantom:
        e_u, e_v = pose[:3, 0] / sx, pose[:3, 1] / sy
        n_uv = np.array([normal @ e_u, normal @ e_v])
        size = float(np.linalg.norm(n_uv))
        if size < 0.3:  # plane nearly parallel to the image: no clean trace
            lines.append(None)
            continue
        c = normal @ (point - pose[:3, 3])
        lines.append((c * n_uv / size**2, np.array([-n_uv[1], n_uv[0]]) / size))
    return lines


def simulate_nwire_capture(
    phantom: Any,
    options: NWireSimulationOptions | None = None,
    *,
    seed: int | np.random.Generator | None = 0,
    bmode: BModeParameters | None = None,
    **fields: Any,
) -> SimulatedCapture:
    """Simulate a tracked N-wire capture with B-mode images.

    Parameters
    ----------
    phantom : PhantomDefinition or a built-in phantom (with ``.definition``)
    options : NWireSimulationOptions or None
        Options of the geometry (:func:`simulate_nwire_geometry`).
    seed : int, Generator or None
        One seed drives the geometry, the noise and the rendering.
    bmode : BModeParameters or None
        Renderer parameters (defaults: :class:`BModeParameters`).
    **fields
        Keyword options of :func:`simulate_nwire_geometry`: the transforms of
        the truth chain (``image_to_probe``, ...) and fields of
        :class:`NWireSimulationOptions` (``n_frames``, ``image_size_px``,
        ``spacing_mm_per_px``, ``tracker_noise_mm``, ...) that replace those of
        ``options``.

    Returns
    -------
    SimulatedCapture
    """
    rng = np.random.default_rng(seed)
    geometry = simulate_nwire_geometry(phantom, options, seed=rng, **fields)
    if isinstance(seed, (int, np.integer)):
        geometry.parameters["seed"] = int(seed)
    params = BModeParameters() if bmode is None else bmode
    images, dropout = render_frames(
        geometry.points_px,
        geometry.wire_direction_image,
        _floor_lines(geometry, params.floor_depth_mm),
        image_size_px=geometry.image_size_px,
        spacing_mm_per_px=geometry.imaging_spacing_mm_per_px,
        params=params,
        rng=rng,
        fan=geometry.fan,
    )
    return SimulatedCapture(geometry=geometry, images=images, dropout=dropout, bmode=params)


CAPTURE_FILE = "capture.igs.mha"
CONFIG_FILE = "config.xml"
TRUTH_FILE = "truth.json"


def segmentation_attributes(
    spacing_mm_per_px: tuple[float, float], image_size_px: tuple[int, int]
) -> dict[str, str]:
    """PLUS ``<Segmentation>`` attributes suited to a simulated image.

    The approximate spacing is the mean of ``sx`` and ``sy`` (a config's
    spacing is only approximate); the disk radius is PLUS's 0.27 mm rounded to
    at least one pixel; the region of interest leaves a 2 mm frame round the
    image (the near-field band and the edges). Everything else is PLUS's default.
    """
    sx, sy = spacing_mm_per_px
    width, height = image_size_px
    spacing = 0.5 * (sx + sy)
    radius_px = max(1, round(0.27 / spacing))
    margin = (round(2.0 / sx), round(2.0 / sy))
    return {
        "ApproximateSpacingMmPerPixel": f"{spacing:.6g}",
        "MorphologicalOpeningCircleRadiusMm": f"{radius_px * spacing:.6g}",
        "MorphologicalOpeningBarSizeMm": "2.0",
        "ClipRectangleOrigin": f"{margin[0]} {margin[1]}",
        "ClipRectangleSize": f"{width - 2 * margin[0]} {height - 2 * margin[1]}",
        "MaxLinePairDistanceErrorPercent": "10",
        "AngleToleranceDegrees": "10",
        "MaxAngleDifferenceDegrees": "10",
        "MinThetaDegrees": "-70",
        "MaxThetaDegrees": "70",
        "MaxLineShiftMm": "10.0",
        "ThresholdImagePercent": "10",
        "CollinearPointsMaxDistanceFromLineMm": "0.6",
        "UseOriginalImageIntensityForDotIntensityScore": "FALSE",
        "NumberOfMaximumFiducialPointCandidates": "20",
    }


def device_set_config(
    capture: SimulatedCapture,
    *,
    phantom_to_reference: ArrayLike | None = None,
    sequence_file: str = CAPTURE_FILE,
) -> ET.Element:
    """A PLUS device-set ``<PlusConfiguration>`` for a simulated capture.

    It holds a ``SavedDataSource`` device that plays ``sequence_file``,
    ``<CoordinateDefinitions>`` with Phantom -> Reference, ``<Segmentation>``
    (:func:`segmentation_attributes`), the ``<PhantomDefinition>`` and the
    frame names of PLUS's probe calibration algorithm.

    Parameters
    ----------
    capture : SimulatedCapture
    phantom_to_reference : (4, 4) array-like or None
        The PhantomToReference the config states (default: the truth; pass a
        perturbed one to simulate a phantom registration error).
    sequence_file : str
        File name of the capture, relative to the config.
    """
    from uscal.phantoms.plus_xml import phantom_definition_to_xml
    from uscal.trackers.plus_config import plus_configuration
    from uscal.trackers.repository import TransformRepository, coordinate_definitions_element

    g = capture.geometry
    matrix = g.phantom_to_reference if phantom_to_reference is None else phantom_to_reference
    root = plus_configuration()
    collection = ET.SubElement(root, "DataCollection", {"StartupDelaySec": "1.0"})
    ET.SubElement(
        collection,
        "DeviceSet",
        {
            "Name": "uscal simulated N-wire capture",
            "Description": "Simulated tracked freehand capture with known truth (uscal simulate)",
        },
    )
    device = ET.SubElement(
        collection,
        "Device",
        {
            "Id": "TrackedVideoDevice",
            "Type": "SavedDataSource",
            "SequenceFile": sequence_file,
            "UseData": "IMAGE_AND_TRANSFORM",
            "UseOriginalTimestamps": "TRUE",
            "RepeatEnabled": "FALSE",
        },
    )
    sources = ET.SubElement(device, "DataSources")
    ET.SubElement(sources, "DataSource", {"Type": "Video", "Id": "Video"})
    channels = ET.SubElement(device, "OutputChannels")
    ET.SubElement(
        channels, "OutputChannel", {"Id": "TrackedVideoStream", "VideoDataSourceId": "Video"}
    )
    repo = TransformRepository().set_transform("PhantomToReference", matrix)
    root.append(coordinate_definitions_element(repo))
    ET.SubElement(
        root,
        "Segmentation",
        segmentation_attributes(g.imaging_spacing_mm_per_px, g.image_size_px),
    )
    root.append(phantom_definition_to_xml(g.phantom))
    ET.SubElement(
        root,
        "vtkPlusProbeCalibrationAlgo",
        {
            "ImageCoordinateFrame": "Image",
            "ProbeCoordinateFrame": "Probe",
            "PhantomCoordinateFrame": "Phantom",
            "ReferenceCoordinateFrame": "Reference",
        },
    )
    return root


@dataclass(frozen=True, slots=True)
class CaptureFiles:
    """Paths of the files :func:`write_simulated_capture` wrote."""

    capture: Path
    config: Path
    truth: Path


def with_rotation_defects(
    transforms: ArrayLike, defect: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Rigid transforms as a real tracker writes them: rotations orthonormal only to ~``defect``.

    Each rotation block ``R`` becomes ``R (I + E)`` with ``E`` symmetric, entries
    uniform in ``[-defect / 2, defect / 2]``, so ``|R^T R - I|`` is up to about
    ``defect`` and ``det`` about ``1 +- 1.5 defect`` (EM trackers and float
    pipelines write 1.0001-1.0005). The nearest rotation of the result is ``R``
    to second order (the polar factor of ``I + E`` is ``I``); translations are kept.

    Parameters
    ----------
    transforms : (N, 4, 4) array_like of float
    defect : float
        0 returns a copy unchanged; must be in [0, 0.1).
    rng : numpy.random.Generator
    """
    stack = np.array(transforms, dtype=np.float64)
    if not 0.0 <= defect < 0.1:
        raise InputError(f"rotation defect must be in [0, 0.1), got {defect}")
    if defect == 0.0 or not len(stack):
        return stack
    e = rng.uniform(-defect / 2, defect / 2, (len(stack), 3, 3))
    e = (e + np.swapaxes(e, 1, 2)) / 2
    stack[:, :3, :3] = stack[:, :3, :3] @ (np.eye(3) + e)
    return stack


@all_or_nothing
def write_simulated_capture(
    capture: SimulatedCapture,
    directory: str | os.PathLike[str],
    *,
    phantom_to_reference: ArrayLike | None = None,
    rotation_defect: float = 0.0,
) -> CaptureFiles:
    """Write ``capture.igs.mha``, ``config.xml`` and ``truth.json`` into ``directory``.

    Each file appears whole or not at all; when one fails, the ones already
    written by this call are removed, so the folder never holds a mixed set.

    Parameters
    ----------
    capture : SimulatedCapture
    directory : folder (created if missing).
    phantom_to_reference : (4, 4) array-like or None
        PhantomToReference stated in the config (default: the truth).
    rotation_defect : float
        Write the tracker matrices orthonormal only to about this much, as real
        trackers do (see :meth:`SimulatedCapture.to_sequence`); default exact.

    Returns
    -------
    CaptureFiles
    """
    from uscal.trackers.io import write_sequence
    from uscal.trackers.plus_config import write_plus_xml

    folder = output_folder(directory)
    files = CaptureFiles(folder / CAPTURE_FILE, folder / CONFIG_FILE, folder / TRUTH_FILE)
    write_sequence(capture.to_sequence(rotation_defect=rotation_defect), files.capture)
    config = device_set_config(capture, phantom_to_reference=phantom_to_reference)
    write_plus_xml(config, files.config)
    write_json(files.truth, capture.truth_dict())
    logger.info("wrote %s, %s, %s", *(p.name for p in (files.capture, files.config, files.truth)))
    return files


def perturbed_phantom_to_reference(
    geometry: SimulatedNWire,
    *,
    error_mm: float,
    seed: int | np.random.Generator | None = 0,
) -> NDArray[np.float64]:
    """PhantomToReference with a simulated registration error, for the config file.

    A random small rigid motion of the phantom about the centroid of its wire
    end points (rotation and translation drawn with equal weight), scaled so
    that the RMS displacement of the wire end points is ``error_mm``.

    Returns
    -------
    (4, 4) ndarray of float
        ``PhantomToReference @ E`` with E the perturbation in the Phantom frame.
    """
    if not np.isfinite(error_mm) or error_mm < 0.0:
        raise InputError(f"error_mm must be >= 0, got {error_mm}")
    rng = np.random.default_rng(seed)
    ends = np.array([p for w in geometry.phantom.wires for p in (w.front_mm, w.back_mm)])
    centre = ends.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((ends - centre) ** 2, axis=1))))
    rotvec = rng.normal(0.0, 1.0 / spread, 3)
    shift = rng.normal(0.0, 1.0, 3)
    scale = 1.0
    for _ in range(6):  # the displacement is nearly linear in the scale: converges fast
        rot = Rotation.from_rotvec(rotvec * scale).as_matrix()
        moved = (ends - centre) @ rot.T + centre + shift * scale
        rms = float(np.sqrt(np.mean(np.sum((moved - ends) ** 2, axis=1))))
        if rms == 0.0:
            break
        scale *= error_mm / rms
    rot = Rotation.from_rotvec(rotvec * scale).as_matrix()
    perturbation = np.eye(4)
    perturbation[:3, :3] = rot
    perturbation[:3, 3] = centre - rot @ centre + shift * scale
    return geometry.phantom_to_reference @ perturbation
