"""The N-wire uncertainty's figures: the 95 % radius map over the image and its PNG.

The radius comes from :mod:`uscal.calib.nwire.uncertainty` (the covariance of the
calibration, mapped to image points by :mod:`uscal.calib.covariance`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal.calib.covariance import image_point_jacobian, point_covariance, radius95

if TYPE_CHECKING:
    from uscal.calib.nwire.uncertainty import NWireUncertainty

__all__ = [
    "radius95_map_of",
    "summarize_radius",
    "write_error_map",
    "write_error_map_of",
    "write_uncertainty_report",
]


def write_error_map(
    radius_mm: ArrayLike,
    image_size: tuple[int, int],
    path: str | Path,
    *,
    title: str = "95% error radius of mapped image points (Probe frame)",
) -> Path:
    """PNG map of the 95% radius over the image (``radius_mm`` on a regular (ny, nx) grid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uscal._files import atomic_path

    r = np.asarray(radius_mm, dtype=np.float64)
    w, h = image_size
    fig, ax = plt.subplots(figsize=(6, 4.8 * h / max(w, 1) + 0.8))
    im = ax.imshow(
        r,
        extent=(-0.5, w - 0.5, h - 0.5, -0.5),
        origin="upper",
        cmap="viridis",
        interpolation="bilinear",
        aspect="equal",
    )
    levels = np.linspace(float(r.min()), float(r.max()), 6)
    if levels[-1] > levels[0]:
        ny, nx = r.shape
        cs = ax.contour(
            np.linspace(0, w - 1, nx),
            np.linspace(0, h - 1, ny),
            r,
            levels=levels[1:-1],
            colors="w",
            linewidths=0.6,
        )
        ax.clabel(cs, fmt="%.2f", fontsize=7)
    fig.colorbar(im, ax=ax, label="radius95 (mm)")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return target


def summarize_radius(radius_landmarks_mm: ArrayLike, radius_grid_mm: ArrayLike) -> dict[str, Any]:
    """``{"centre", "corners": [4], "max"}`` of the 95% radius (mm) for the JSON."""
    lm = np.asarray(radius_landmarks_mm, dtype=np.float64)
    grid = np.asarray(radius_grid_mm, dtype=np.float64)
    return {
        "centre": float(lm[0]),
        "corners": [float(x) for x in lm[1:5]],
        "max": float(max(float(grid.max()), float(lm.max()))),
    }


def radius95_map_of(result: Any, *, grid: tuple[int, int] = (41, 31)) -> NDArray[np.float64]:
    """The 95% radius (mm, Probe frame) over the image of a result whose ``uncertainty`` is set.

    Recomputed from the JSON-level block (``parameters``, ``covariance``) and
    the fitted ImageToProbe, so it needs nothing but the result; (ny, nx) grid
    of pixel centres spanning the image.
    """
    block = result.uncertainty
    if not block:
        raise InputError("the result has no uncertainty block")
    names = tuple(block["parameters"])
    cov = np.asarray(block["covariance"], dtype=np.float64)
    w, h = block.get("image_size") or result.image_size
    nx, ny = grid
    uu, vv = np.meshgrid(np.linspace(0, w - 1, nx), np.linspace(0, h - 1, ny))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    g = image_point_jacobian(result.fitted_image_to_probe, uv, names)
    return radius95(point_covariance(g, cov)).reshape(ny, nx)


def write_error_map_of(result: Any, path: str | Path) -> Path | None:
    """Write the error-map PNG of an N-wire result (None when it has no uncertainty block)."""
    block = getattr(result, "uncertainty", None)
    if not block:
        return None
    size = block.get("image_size") or result.image_size
    return write_error_map(radius95_map_of(result), (int(size[0]), int(size[1])), path)


def write_uncertainty_report(unc: NWireUncertainty, directory: str | Path) -> list[Path]:
    """Write ``error_map.png`` (the 95% radius over the image) into ``directory``."""
    from uscal._files import output_folder

    out = output_folder(directory)
    target = write_error_map(unc.radius95_grid_mm, unc.image_size, out / "error_map.png")
    return [target]
