"""HTML report of an N-wire calibration (``uscal nwire --report DIR``).

``DIR/index.html`` with PNG figures (matplotlib, Agg backend, imported only here):

- ``frames.png``: sample frames with the candidate dots, the labelled wire
  dots and where the calibration predicts each wire crosses the image;
- ``residuals.png``: the 2D residual vectors (segmented - predicted, mm) per wire;
- ``histograms.png``: PRE3D errors (with PLUS's 95 % cut) and 2D residual distances;
- ``timeline.png``: RMS residual per frame over time, used and excluded frames;
- ``planes3d.png``: the image planes of sample frames drawn in the Phantom frame
  with the wires.
"""

from __future__ import annotations

import html
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uscal._files import all_or_nothing, atomic_output, atomic_path, output_folder
from uscal.calib.nwire.middle_wire import (
    middle_wire_points,
    wire_image_points,
    wire_lines,
)
from uscal.trackers.se3 import invert

__all__ = ["write_report"]

_COLOURS = (
    "tab:red",
    "tab:orange",
    "tab:olive",
    "tab:green",
    "tab:cyan",
    "tab:blue",
    "tab:purple",
    "tab:pink",
    "tab:brown",
    "tab:gray",
)


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def _predicted(result) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Predicted dots (N, W, 2) and PhantomToProbe (N, 4, 4) of the calibration frames."""
    p2p = invert(result.probe_to_reference) @ result.phantom_to_reference
    origins, directions = wire_lines(result.phantom)
    return wire_image_points(result.fitted_image_to_probe, p2p, origins, directions), p2p


def _sample(indices: NDArray[np.int64], k: int) -> NDArray[np.int64]:
    if len(indices) <= k:
        return indices
    return indices[np.linspace(0, len(indices) - 1, k).round().astype(int)]


def _frames_figure(plt, result, images, predicted, path: Path) -> None:
    ok = np.flatnonzero(result.segmented)
    bad = np.flatnonzero(~result.segmented)
    chosen = list(_sample(ok, 4)) + list(_sample(bad, 2))
    if not chosen:
        return
    cols = 3
    rows = (len(chosen) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.0 * rows), squeeze=False)
    names = result.phantom.wire_names
    for ax in axes.ravel():
        ax.axis("off")
    for ax, i in zip(axes.ravel(), chosen, strict=False):
        if images is not None:
            ax.imshow(images[i], cmap="gray", vmin=0, vmax=255)
        elif result.image_size is not None:
            ax.set_xlim(0, result.image_size[0])
            ax.set_ylim(result.image_size[1], 0)
        if result.fiducials is not None:
            cand = np.asarray(result.fiducials[i].candidates_px)
            if len(cand):
                ax.plot(cand[:, 0], cand[:, 1], "o", mfc="none", mec="yellow", ms=7, mew=0.8)
        pts = result.points_px[i]
        for j, name in enumerate(names):
            colour = _COLOURS[j % len(_COLOURS)]
            if np.all(np.isfinite(pts[j])):
                ax.plot(*pts[j], "+", color=colour, ms=10, mew=1.5)
                ax.annotate(
                    name,
                    pts[j],
                    xytext=(6, -6),
                    textcoords="offset points",
                    color=colour,
                    fontsize=7,
                )
            if result.segmented[i] and np.all(np.isfinite(predicted[i, j])):
                ax.plot(*predicted[i, j], "x", color="cyan", ms=6, mew=1.0)
        state = (
            "used"
            if result.used[i]
            else "excluded (outlier)"
            if result.segmented[i]
            else result.status[i]
        )
        ax.set_title(f"frame {i}: {state}", fontsize=9)
        ax.axis("on")
        ax.tick_params(labelsize=7)
    fig.suptitle("detected dots (+, labelled), candidates (o), predicted crossings (x)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _residuals_figure(plt, result, predicted, path: Path) -> NDArray[np.float64]:
    m = result.fitted_image_to_probe
    spacing = np.linalg.norm(m[:3, :2], axis=0)
    res_mm = (result.points_px - predicted) * spacing  # (N, W, 2), u and v components
    names = result.phantom.wire_names
    cols = 3
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.6 * rows), squeeze=False)
    seg, used = result.segmented, result.used
    lim = np.nanpercentile(np.abs(res_mm[seg]), 99.5) if seg.any() else 1.0
    lim = float(lim) * 1.1 if np.isfinite(lim) and lim > 0 else 1.0
    for j, (ax, name) in enumerate(zip(axes.ravel(), names, strict=False)):
        r = res_mm[:, j]
        ax.plot(r[used, 0], r[used, 1], ".", ms=3, color="tab:blue", label="used")
        ex = seg & ~used
        ax.plot(r[ex, 0], r[ex, 1], ".", ms=5, color="tab:red", label="excluded")
        rms = np.sqrt(np.nanmean(np.sum(r[seg] ** 2, axis=1))) if seg.any() else np.nan
        ax.set_title(f"{name}: RMS {rms:.3f} mm", fontsize=9)
        ax.axhline(0, color="0.7", lw=0.5)
        ax.axvline(0, color="0.7", lw=0.5)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(lim, -lim)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.set_xlabel("u residual (mm)", fontsize=8)
        ax.set_ylabel("v residual (mm)", fontsize=8)
    axes.ravel()[0].legend(fontsize=7)
    for ax in axes.ravel()[len(names) :]:
        ax.axis("off")
    fig.suptitle("2D reprojection residuals per wire (segmented - predicted)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return res_mm


def _histograms_figure(plt, result, p2p, res_mm, path: Path) -> None:
    seg = result.segmented
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    if seg.any():
        mw = middle_wire_points(result.points_px[seg], result.phantom)
        m = result.fitted_image_to_probe
        probe = np.einsum("fij,fkj->fki", p2p[seg, :3, :3], mw.phantom_mm) + p2p[seg, None, :3, 3]
        mapped = mw.image_px[..., :1] * m[:3, 0] + mw.image_px[..., 1:2] * m[:3, 1] + m[:3, 3]
        pre = np.sort(np.linalg.norm(mapped - probe, axis=-1).ravel())
        cut = pre[max(int(np.floor(0.95 * len(pre) + 0.5)), 1) - 1]
        a1.hist(pre, bins=40, color="tab:blue")
        a1.axvline(cut, color="tab:red", ls="--", label="PLUS 95% cut")
        a1.legend(fontsize=8)
        d2 = np.linalg.norm(res_mm[seg], axis=-1).ravel()
        a2.hist(d2[np.isfinite(d2)], bins=40, color="tab:green")
    a1.set_xlabel("PRE3D error (mm), middle wires")
    a2.set_xlabel("2D reprojection distance (mm), all wires")
    for ax in (a1, a2):
        ax.set_ylabel("count")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _timeline_figure(plt, result, res_mm, path: Path) -> None:
    sq = np.sum(res_mm**2, axis=-1)  # (N, W), NaN where a dot is missing
    count = np.sum(np.isfinite(sq), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.nansum(sq, axis=1) / count)  # NaN for frames without dots
    t = result.timestamps_s - result.timestamps_s[0]
    fig, ax = plt.subplots(figsize=(10, 3.2))
    seg, used = result.segmented, result.used
    ax.plot(t[used], rms[used], ".", color="tab:blue", label="used")
    ax.plot(t[seg & ~used], rms[seg & ~used], "o", color="tab:red", label="excluded (outlier)")
    for x in t[~seg]:
        ax.axvline(x, color="0.85", lw=1.0)
    ax.set_xlabel("time (s); grey: not segmented")
    ax.set_ylabel("frame RMS (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _planes_figure(plt, result, path: Path) -> None:
    if result.image_size is None:
        return
    w, h = result.image_size
    corners = np.array([[0, 0, 0, 1], [w - 1, 0, 0, 1], [w - 1, h - 1, 0, 1], [0, h - 1, 0, 1.0]]).T
    reference_to_phantom = invert(result.phantom_to_reference)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for wire in result.phantom.wires:
        seg = np.array([wire.front_mm, wire.back_mm])
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="k", lw=1.2)
    chosen = _sample(np.flatnonzero(result.segmented), 12)
    cmap = plt.get_cmap("viridis")
    for k, i in enumerate(chosen):
        image_to_phantom = (
            reference_to_phantom @ result.probe_to_reference[i] @ (result.fitted_image_to_probe)
        )
        c = (image_to_phantom @ corners)[:3].T
        loop = np.vstack([c, c[:1]])
        colour = cmap(k / max(len(chosen) - 1, 1))
        ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=colour, lw=0.8)
        ax.plot(*c[0], "o", color=colour, ms=3)  # first pixel
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title("image planes of sample frames in the Phantom frame (dot: pixel 0,0)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.3f}" if isinstance(value, float) else str(value)


def _metrics_rows(label: str, d: dict) -> str:
    pre, r2 = d["pre3d_mm"], d["reprojection2d_mm"]
    return (
        f"<tr><td>{label}</td><td>{d['segmented']}/{d['frames']}</td><td>{d['used']}</td>"
        f"<td>{_fmt(r2['rms'])}</td><td>{_fmt(d['reprojection2d_px']['rms'])}</td>"
        f"<td>{_fmt(r2['common_shift_rms'])}</td><td>{_fmt(r2['rest_rms'])}</td>"
        f"<td>{_fmt(pre['mean'])} &plusmn; {_fmt(pre['std'])}</td>"
        f"<td>{_fmt(pre['mean_untrimmed'])}</td><td>{_fmt(pre['along_wire_rms'])}</td>"
        f"<td>{_fmt(pre['across_wire_rms'])}</td></tr>"
    )


@all_or_nothing
def write_report(
    result, directory: str | os.PathLike[str], *, images=None, title: str = "N-wire calibration"
) -> Path:
    """Write ``index.html`` and its PNG figures into ``directory``.

    Parameters
    ----------
    result : NWireCalibration
    directory : folder (created if missing)
    images : (N, H, W) uint8 array, optional
        The calibration capture's images, shown under the dots.
    title : page title

    Returns
    -------
    Path of ``index.html``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = output_folder(directory)
    predicted, p2p = _predicted(result)
    _frames_figure(plt, result, images, predicted, out / "frames.png")
    res_mm = _residuals_figure(plt, result, predicted, out / "residuals.png")
    _histograms_figure(plt, result, p2p, res_mm, out / "histograms.png")
    _timeline_figure(plt, result, res_mm, out / "timeline.png")
    _planes_figure(plt, result, out / "planes3d.png")
    from uscal.calib.nwire.uncertainty import write_error_map_of

    write_error_map_of(result, out / "error_map.png")

    d = result.to_dict()
    rows = [_metrics_rows("calibration (all segmented)", d["calibration"])]
    used = dict(d["calibration"])
    used.update(d["calibration"]["used_frames"])
    rows.append(_metrics_rows("calibration (used frames)", used))
    if d["validation"] is not None:
        rows.append(_metrics_rows("validation", d["validation"]))
    cv = d["cross_validation"]
    cv_html = ""
    if cv is not None:
        cv_html = (
            f"<p>Cross-validation over {cv['blocks']} contiguous time blocks (held out): "
            f"2D RMS {_fmt(cv['reprojection2d_mm']['rms'])} mm, PRE3D "
            f"{_fmt(cv['pre3d_mm']['mean'])} &plusmn; {_fmt(cv['pre3d_mm']['std'])} mm.</p>"
        )
    matrix = "\n".join(" ".join(f"{v:12.6f}" for v in row) for row in result.image_to_probe)
    figures = "".join(
        f'<h2>{html.escape(caption)}</h2><img src="{name}" alt="{html.escape(caption)}">'
        for name, caption in (
            ("frames.png", "Sample frames"),
            ("residuals.png", "2D residuals per wire"),
            ("histograms.png", "Error histograms"),
            ("timeline.png", "Residual over time"),
            ("planes3d.png", "Image planes in the phantom"),
            ("error_map.png", "95% error radius over the image (Probe frame)"),
        )
        if (out / name).exists()
    )
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in result.notes)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:1em auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 6px;font-size:90%}}
img{{max-width:100%}}pre{{background:#f4f4f4;padding:6px}}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>Method <b>{html.escape(result.method)}</b>; spacing {result.spacing_mm_per_px[0]:.5f} x
{result.spacing_mm_per_px[1]:.5f} mm/px; tracker lag {result.tracker_lag_s * 1000:.1f} ms.</p>
<h2>ImageToProbe (pixels to Probe mm)</h2><pre>{matrix}</pre>
<h2>Figures</h2>
<table><tr><th>set</th><th>segmented</th><th>used</th><th>2D RMS mm</th><th>2D RMS px</th>
<th>common shift mm</th><th>rest mm</th><th>PRE3D mm (PLUS)</th><th>PRE3D untrimmed</th>
<th>along wire</th><th>across wire</th></tr>{"".join(rows)}</table>
{cv_html}
<p>PRE3D (as PLUS: mean and population SD of the lowest 95 %) uses only the middle wires and
amplifies their noise along the wire; the 2D figure barely sees an error of the image plane's
position along the wires. Neither is an accuracy on its own. The common shift is the mean
residual of a frame's wires: pose or registration error no calibration removes.</p>
<ul>{notes}</ul>
{figures}
</body></html>
"""
    index = out / "index.html"
    with atomic_output(index) as handle:
        handle.write(page)
    return index
