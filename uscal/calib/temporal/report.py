"""The temporal calibration's report: the aligned signals and the cost curve (PNG, HTML)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from uscal.calib.temporal.lag import TemporalCalibration


logger = logging.getLogger(__name__)


def write_temporal_report(result: TemporalCalibration, directory: str | Path) -> list[Path]:
    """Write the report figures of a temporal calibration into ``directory``.

    ``temporal_cost.png``: the coarse cost curves of both polarities, the fine
    curve and the estimate; ``temporal_signals.png``: the normalised signals
    before and after alignment.

    Returns
    -------
    list of Path : the files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uscal._files import atomic_path, output_folder

    out = output_folder(directory)
    written: list[Path] = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    ax.plot(1e3 * result.lags_s, result.cost[0], label="polarity +1")
    ax.plot(1e3 * result.lags_s, result.cost[1], label="polarity -1")
    ax.axvline(1e3 * result.tracker_lag_s, color="k", lw=0.8, ls="--")
    ax.set_xlabel("tracker lag (ms)")
    ax.set_ylabel(f"cost ({result.metric})")
    ax.set_title("coarse search")
    ax.legend()
    ax = axes[1]
    ax.plot(1e3 * result.fine_lags_s, result.fine_cost, color="C0" if result.polarity > 0 else "C1")
    ax.axvline(1e3 * result.tracker_lag_s, color="k", lw=0.8, ls="--")
    ax.set_xlabel("tracker lag (ms)")
    ax.set_title(f"refined: {1e3 * result.tracker_lag_s:.2f} ms (sd {1e3 * result.sd_s:.2f} ms)")
    fig.tight_layout()
    target = out / "temporal_cost.png"
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    written.append(target)

    v, t = result.video, result.tracker
    zv = (v.values_px - v.values_px.mean()) / v.values_px.std()
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, shift, title in (
        (axes[0], 0.0, "before alignment"),
        (
            axes[1],
            result.tracker_lag_s,
            f"after alignment (lag {1e3 * result.tracker_lag_s:.1f} ms)",
        ),
    ):
        xt = np.interp(v.timestamps_s + shift, t.timestamps_s, t.values_mm)
        inside = (v.timestamps_s + shift >= t.timestamps_s[0]) & (
            v.timestamps_s + shift <= t.timestamps_s[-1]
        )
        zt = result.polarity * (xt - xt[inside].mean()) / xt[inside].std()
        ax.plot(v.timestamps_s, zv, ".-", ms=2, lw=0.8, label="video")
        ax.plot(v.timestamps_s[inside], zt[inside], lw=0.8, label="tracker")
        ax.set_title(title)
        ax.set_ylabel("normalised")
        ax.legend(loc="upper right")
    axes[1].set_xlabel("video time (s)")
    fig.tight_layout()
    target = out / "temporal_signals.png"
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    written.append(target)
    return written
