"""Report figures of a shape reconstruction (matplotlib, written as PNG).

- ``centreline_3d.png``: the 3D centreline in Reference, coloured by status,
  with the CMM curve and points when given;
- ``residuals.png``: per-frame directed distance to the CMM curve (when given);
- ``track_uv.png``: the uncalibrated track, u and v over the frame index, with
  the raw measurements and the prediction (the thesis's Figures 69, 73, 75);
- ``shape_report.json``: the counts and the CMM comparison.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from uscal._files import all_or_nothing, atomic_path, output_folder, write_json
from uscal.shape.cmm import CMMComparison, _Polylines, cmm_curve
from uscal.shape.reconstruct import Centreline

STATUS_COLOURS = {"measured": "tab:blue", "bridged": "tab:orange"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def plot_centreline_3d(
    path: str | os.PathLike[str],
    centreline: Centreline,
    cmm_points_mm: ArrayLike | None = None,
    *,
    title: str = "",
) -> None:
    """3D plot of the centreline (and the CMM curve and points) as PNG."""
    plt = _pyplot()
    fig = plt.figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    pts = centreline.points_mm
    for status, colour in STATUS_COLOURS.items():
        sel = centreline.status == status
        if np.any(sel):
            ax.scatter(*pts[sel].T, s=4, c=colour, label=f"{centreline.method} {status}")
    if cmm_points_mm is not None:
        cmm = np.asarray(cmm_points_mm, dtype=float)
        curve = cmm_curve(cmm)
        ax.plot(*curve.T, color="k", lw=1.0, label="CMM curve (spline)")
        ax.scatter(*cmm.T, c="k", marker="x", s=30, label="CMM points")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    _equal_axes(ax, pts[np.all(np.isfinite(pts), axis=1)])
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or "Catheter centreline in Reference")
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def _equal_axes(ax: Any, pts: np.ndarray) -> None:
    if len(pts) == 0:
        return
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    half = 0.5 * float(np.max(pts.max(axis=0) - pts.min(axis=0))) + 1.0
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)


def plot_residuals(
    path: str | os.PathLike[str],
    centreline: Centreline,
    cmm_points_mm: ArrayLike,
    comparison: CMMComparison | None = None,
) -> None:
    """Per-frame distance from the centreline to the CMM curve, as PNG."""
    plt = _pyplot()
    curve = cmm_curve(np.asarray(cmm_points_mm, dtype=float))
    ok = centreline.valid
    dist = np.full(centreline.n_frames, np.nan)
    dist[ok], _ = _Polylines([curve]).distance(centreline.points_mm[ok])
    frames = np.arange(centreline.n_frames)
    fig, ax = plt.subplots(figsize=(8.0, 3.2))
    for status, colour in STATUS_COLOURS.items():
        sel = centreline.status == status
        ax.plot(frames[sel], dist[sel], ".", ms=3, color=colour, label=status)
    lost = centreline.status == "lost"
    if np.any(lost):
        ax.plot(frames[lost], np.zeros(int(lost.sum())), "|", color="tab:red", label="lost")
    ax.set_xlabel("frame")
    ax.set_ylabel("distance to CMM curve (mm)")
    if comparison is not None:
        ax.set_title(
            f"directed max {comparison.directed_max_mm:.2f} mm, mean "
            f"{comparison.directed_mean_mm:.2f} mm, coverage {comparison.coverage_mm:.2f} mm"
        )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def plot_track_uv(path: str | os.PathLike[str], centreline: Centreline) -> None:
    """The uncalibrated track: u and v over the frame index (measured, tracked, predicted)."""
    plt = _pyplot()
    track = centreline.image_track
    frames = np.arange(track.n_frames)
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    for i, name in enumerate(("u", "v")):
        ax = axes[i]
        ax.plot(frames, track.measurements_px[:, i], ".", ms=3, color="tab:blue", label="measured")
        ax.plot(frames, track.prior_px[:, i], "-", lw=0.6, color="tab:gray", label="predicted")
        ax.plot(frames, track.positions_px[:, i], "-", lw=1.0, color="tab:red",
                label=f"{track.method} estimate")
        ax.set_ylabel(f"{name} (px)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    axes[1].set_xlabel("frame")
    axes[0].set_title("Uncalibrated track of the cross-section centre")
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


@all_or_nothing
def write_shape_report(
    directory: str | os.PathLike[str],
    centreline: Centreline,
    *,
    cmm_points_mm: ArrayLike | None = None,
    comparison: CMMComparison | None = None,
    source: str | None = None,
) -> list[Path]:
    """Write the report figures and ``shape_report.json`` into ``directory``.

    Returns
    -------
    list of Path : the files written.
    """
    out = output_folder(directory)
    written = [out / "centreline_3d.png", out / "track_uv.png"]
    plot_centreline_3d(written[0], centreline, cmm_points_mm)
    plot_track_uv(written[1], centreline)
    if cmm_points_mm is not None:
        written.append(out / "residuals.png")
        plot_residuals(written[-1], centreline, cmm_points_mm, comparison)
    summary = {
        "schema": "uscal.shape-report/1",
        "sweep": source,
        "method": centreline.method,
        "frames": centreline.n_frames,
        "status": centreline.counts(),
        "notes": list(centreline.notes),
        "cmm": comparison.to_dict() if comparison is not None else None,
    }
    written.append(out / "shape_report.json")
    write_json(written[-1], summary)
    return written
