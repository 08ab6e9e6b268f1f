"""Pictures of phantom meshes (matplotlib, imported lazily): shaded views to a PNG."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uscal._files import atomic_path
from uscal.phantoms.meshcheck import load_mesh

__all__ = ["render_mesh_png"]


def render_mesh_png(
    mesh: object,
    path: str | os.PathLike[str],
    *,
    views: Sequence[tuple[float, float]] = ((25.0, -60.0), (20.0, 125.0)),
    title: str = "",
    size_in: tuple[float, float] = (12.0, 5.5),
    dpi: int = 110,
) -> Path:
    """Render a mesh (or STL path) as flat-shaded views, Phantom frame axes in mm.

    ``views`` are (elevation, azimuth) pairs in degrees, one panel each.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    m = load_mesh(mesh)
    triangles = np.asarray(m.vertices)[np.asarray(m.faces)]
    light = np.array([0.35, -0.55, 0.75])
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.clip(np.asarray(m.face_normals) @ light, 0.0, 1.0)
    colours = plt.cm.Greys(0.25 + 0.6 * shade)
    lo, hi = np.asarray(m.bounds)
    centre, radius = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    fig = plt.figure(figsize=size_in)
    for k, (elevation, azimuth) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        el, az = np.radians(elevation), np.radians(azimuth)
        towards_camera = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        visible = np.asarray(m.face_normals) @ towards_camera > 0  # back faces culled
        ax.add_collection3d(
            Poly3DCollection(triangles[visible], facecolors=colours[visible], edgecolor="none")
        )
        for axis, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            setter(centre[axis] - radius, centre[axis] + radius)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elevation, azimuth)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return target
