"""A summary of a tracked sequence: frames, image size, timing, transforms, warnings.

What ``uscal info`` prints. Frame rate and jitter come from the intervals
between consecutive finite timestamps: the mean rate is ``(N - 1) / duration``
and the jitter is the standard deviation of the intervals. Timestamps that
repeat or go back are counted and reported as warnings, not errors: a summary
describes the file; computations that need increasing time refuse it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uscal._errors import UscalError
from uscal.trackers.repository import frame_transforms
from uscal.trackers.sequence import TrackedSequence

__all__ = ["SequenceSummary", "TransformSummary", "summarize_sequence"]


@dataclass(frozen=True, slots=True)
class TransformSummary:
    """Validity count of one per-frame transform, and its largest rotation defect as read.

    ``max_rotation_defect`` is :func:`uscal.trackers.se3.rotation_defect` over the
    frames (0 for an exact tracker, about 5e-4 for real EM / optical trackers);
    rotations up to 1e-2 are projected to the nearest rotation, not refused.
    """

    name: str
    valid_frames: int
    frames: int
    max_rotation_defect: float = 0.0

    @property
    def fraction_valid(self) -> float:
        return self.valid_frames / self.frames if self.frames else 0.0


@dataclass(frozen=True, slots=True)
class SequenceSummary:
    """Figures of one sequence (see :func:`summarize_sequence`).

    Attributes
    ----------
    source : str or None
    frames : int
    image_size_px : (width, height) or None
        None for a tracker-only sequence.
    orientation : str
        Orientation in the file (images in memory are MF).
    valid_images : int
    duration_s : float or None
        Last minus first finite timestamp; None with fewer than 2.
    frame_rate_hz : float or None
        ``(N - 1) / duration_s`` over the finite timestamps.
    interval_mean_s, interval_sd_s, interval_min_s, interval_max_s : float or None
        Statistics of the intervals between consecutive timestamps (``sd`` = jitter).
    repeated_timestamps, decreasing_timestamps, missing_timestamps : int
    first_bad_timestamp_frame : int or None
        Frame index where time first fails to increase.
    transforms : tuple of TransformSummary
        The per-frame transforms in the file.
    notes : tuple of str
        The reader's notes.
    warnings : tuple of str
    derived : tuple of TransformSummary
        ``ProbeToReference`` through the transform repository when the file has
        ``ProbeToTracker`` and ``ReferenceToTracker`` but not ``ProbeToReference``.
    """

    source: str | None
    frames: int
    image_size_px: tuple[int, int] | None
    orientation: str
    valid_images: int
    duration_s: float | None
    frame_rate_hz: float | None
    interval_mean_s: float | None
    interval_sd_s: float | None
    interval_min_s: float | None
    interval_max_s: float | None
    repeated_timestamps: int
    decreasing_timestamps: int
    missing_timestamps: int
    first_bad_timestamp_frame: int | None
    transforms: tuple[TransformSummary, ...]
    notes: tuple[str, ...]
    warnings: tuple[str, ...]
    derived: tuple[TransformSummary, ...] = ()

    @property
    def timestamps_increasing(self) -> bool:
        return (
            self.repeated_timestamps == 0
            and self.decreasing_timestamps == 0
            and self.missing_timestamps == 0
        )

    def to_dict(self) -> dict[str, object]:
        """Primitives for JSON, schema ``uscal.info/1``."""
        return {
            "schema": "uscal.info/1",
            "file": self.source,
            "frames": self.frames,
            "image_size": list(self.image_size_px) if self.image_size_px else None,
            "orientation_in_file": self.orientation,
            "valid_images": self.valid_images,
            "duration_s": self.duration_s,
            "frame_rate_hz": self.frame_rate_hz,
            "frame_interval_s": {
                "mean": self.interval_mean_s,
                "sd": self.interval_sd_s,
                "min": self.interval_min_s,
                "max": self.interval_max_s,
            },
            "jitter_s": self.interval_sd_s,
            "timestamps": {
                "strictly_increasing": self.timestamps_increasing,
                "repeated": self.repeated_timestamps,
                "decreasing": self.decreasing_timestamps,
                "missing": self.missing_timestamps,
                "first_bad_frame": self.first_bad_timestamp_frame,
            },
            "transforms": {
                t.name: {
                    "valid_frames": t.valid_frames,
                    "fraction_valid": t.fraction_valid,
                    "max_rotation_defect": t.max_rotation_defect,
                }
                for t in self.transforms
            },
            "derived_transforms": {
                t.name: {"valid_frames": t.valid_frames, "fraction_valid": t.fraction_valid}
                for t in self.derived
            },
            "notes": list(self.notes),
            "warnings": list(self.warnings),
        }

    def to_text(self) -> str:
        """Human-readable lines (what ``uscal info`` prints)."""

        def ms(value: float | None) -> str:
            return "n/a" if value is None else f"{value * 1e3:.2f} ms"

        lines = [f"file:        {self.source}", f"frames:      {self.frames}"]
        if self.image_size_px is None:
            lines.append("images:      none (tracker-only)")
        else:
            w, h = self.image_size_px
            flip = "" if self.orientation in ("MF", "MFA") else f", flipped from {self.orientation}"
            lines.append(
                f"images:      {w} x {h} px, {self.valid_images}/{self.frames} valid "
                f"(orientation {self.orientation}{flip})"
            )
        if self.duration_s is None:
            lines.append("duration:    n/a (fewer than 2 timestamps)")
        else:
            lines.append(f"duration:    {self.duration_s:.3f} s")
            rate = "n/a" if self.frame_rate_hz is None else f"{self.frame_rate_hz:.3f} Hz"
            lines.append(
                f"frame rate:  {rate} mean; "
                f"interval {ms(self.interval_mean_s)} +/- {ms(self.interval_sd_s)} (jitter, sd), "
                f"min {ms(self.interval_min_s)}, max {ms(self.interval_max_s)}"
            )
        lines.append(
            "timestamps:  strictly increasing"
            if self.timestamps_increasing
            else "timestamps:  NOT strictly increasing (see warnings)"
        )
        if self.transforms:
            lines.append("transforms:")
            width = max(len(t.name) for t in self.transforms)
            for t in self.transforms:
                lines.append(
                    f"  {t.name:<{width}}  {t.valid_frames}/{t.frames} valid "
                    f"({100 * t.fraction_valid:.1f} %), largest rotation defect "
                    f"{t.max_rotation_defect:.2g}"
                )
        else:
            lines.append("transforms:  none")
        for t in self.derived:
            lines.append(
                f"derived:     {t.name} {t.valid_frames}/{t.frames} valid "
                f"({100 * t.fraction_valid:.1f} %, through the transform repository)"
            )
        for warning in self.warnings:
            lines.append(f"warning: {warning}")
        for note in self.notes:
            lines.append(f"note: {note}")
        return "\n".join(lines)


def summarize_sequence(
    sequence: TrackedSequence, *, image_size_px: tuple[int, int] | None = None
) -> SequenceSummary:
    """Frames, image size, timing statistics, transform validity and warnings of a sequence.

    Parameters
    ----------
    sequence : TrackedSequence
    image_size_px : (width, height), optional
        The size of its images when it was read without keeping them
        (``read_sequence(..., keep_images=False)``, as ``uscal info`` does).

    Returns
    -------
    SequenceSummary
    """
    t = np.asarray(sequence.timestamps_s, dtype=np.float64)
    n = len(t)
    finite = np.isfinite(t)
    tf = t[finite]
    steps = np.diff(tf)
    repeated = int(np.sum(steps == 0))
    decreasing = int(np.sum(steps < 0))
    missing = int(np.sum(~finite))
    first_bad: int | None = None
    if repeated or decreasing:
        first_bad = int(np.flatnonzero(finite)[int(np.flatnonzero(steps <= 0)[0]) + 1])
    warnings: list[str] = []
    if missing:
        warnings.append(f"{missing} frames have no timestamp")
    if repeated:
        warnings.append(f"{repeated} repeated timestamps (first at frame {first_bad})")
    if decreasing:
        first_dec = int(np.flatnonzero(finite)[int(np.flatnonzero(steps < 0)[0]) + 1])
        warnings.append(
            f"{decreasing} timestamps go back in time (first at frame {first_dec}); "
            "commands that compute with time will refuse this sequence"
        )
    if len(tf) >= 2:
        duration = float(tf.max() - tf.min()) if (repeated or decreasing) else float(tf[-1] - tf[0])
        rate = (len(tf) - 1) / duration if duration > 0 else None
        stats = (
            float(np.mean(steps)),
            float(np.std(steps, ddof=1)) if len(steps) > 1 else 0.0,
            float(np.min(steps)),
            float(np.max(steps)),
        )
    else:
        duration, rate, stats = None, None, (None, None, None, None)
    defects = sequence.largest_rotation_defects()
    transforms = tuple(
        TransformSummary(
            name=name,
            valid_frames=int(np.sum(valid)),
            frames=n,
            max_rotation_defect=defects.get(name, 0.0),
        )
        for name, valid in sequence.transform_valid.items()
    )
    for ts in transforms:
        if n and ts.valid_frames == 0:
            warnings.append(f"{ts.name} is invalid in every frame")
    derived: tuple[TransformSummary, ...] = ()
    names = set(sequence.transforms)
    if {"ProbeToTracker", "ReferenceToTracker"} <= names and "ProbeToReference" not in names:
        try:
            _, valid = frame_transforms(sequence, "ProbeToReference")
        except UscalError as exc:  # e.g. the file's transforms form a cycle
            warnings.append(f"ProbeToReference cannot be derived: {exc}")
        else:
            derived = (TransformSummary("ProbeToReference", int(valid.sum()), n),)
    size = sequence.image_size or image_size_px
    valid_images = int(np.sum(sequence.image_valid)) if size is not None else 0
    return SequenceSummary(
        source=sequence.source,
        frames=n,
        image_size_px=size,
        orientation=sequence.orientation,
        valid_images=valid_images,
        duration_s=duration,
        frame_rate_hz=rate,
        interval_mean_s=stats[0],
        interval_sd_s=stats[1],
        interval_min_s=stats[2],
        interval_max_s=stats[3],
        repeated_timestamps=repeated,
        decreasing_timestamps=decreasing,
        missing_timestamps=missing,
        first_bad_timestamp_frame=first_bad,
        transforms=transforms,
        notes=tuple(sequence.notes),
        warnings=tuple(warnings),
        derived=derived,
    )
