"""Tracks of the cross-section centre: filter states, the tracker interface, RTS smoothing.

The state model (seed thesis, section 3.1) and the trackers are in
:mod:`uscal.shape.filters`; this module holds what they share: the
constant-velocity transition Psi, the per-frame :class:`FilterState`, the
:class:`Track` of a sequence, the :class:`Tracker` interface and the
Rauch-Tung-Striebel smoother :func:`rts_smooth` (Rauch, Tung & Striebel 1965,
doi:10.2514/3.3166).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError

__all__ = [
    "FilterState",
    "Track",
    "Tracker",
    "regularize_covariance",
    "rts_smooth",
    "transition_matrix",
]


def transition_matrix(dt_s: float) -> NDArray[np.float64]:
    """Psi of eq. 3.6 for the frame interval ``dt_s``."""
    psi = np.eye(4)
    psi[0, 2] = psi[1, 3] = dt_s
    return psi


def regularize_covariance(matrix: ArrayLike, floor: float) -> NDArray[np.float64]:
    """Symmetric matrix with its eigenvalues lifted to at least ``floor``.

    The eigenvectors are kept; eigenvalues below ``floor`` become ``floor``
    (the projection onto the positive-definite cone with a floor).
    """
    m = np.asarray(matrix, dtype=np.float64)
    m = 0.5 * (m + m.T)
    evals, evecs = np.linalg.eigh(m)
    return (evecs * np.maximum(evals, floor)) @ evecs.T


@dataclass(frozen=True, slots=True)
class FilterState:
    """The tracker's belief after one frame.

    Attributes
    ----------
    mean : (4,) ndarray of float
        Posterior ``(u, v, du, dv)`` in px and px/s (NaN before the tracker started).
    covariance : (4, 4) ndarray of float
        Posterior covariance (px^2, px^2/s, px^2/s^2).
    prior_mean, prior_covariance : (4,), (4, 4) ndarray of float
        The prediction for this frame before its measurement.
    measured : bool
        Whether a measurement was used in this frame.
    """

    mean: NDArray[np.float64]
    covariance: NDArray[np.float64]
    prior_mean: NDArray[np.float64]
    prior_covariance: NDArray[np.float64]
    measured: bool

    @property
    def position_px(self) -> NDArray[np.float64]:
        """Posterior centre ``(u, v)``, px."""
        return self.mean[:2]


@dataclass(frozen=True, slots=True)
class Track:
    """A tracker's output over a sequence of frames.

    Attributes
    ----------
    means, covariances : (N, 4), (N, 4, 4) ndarray of float
        Posterior (filtered, or smoothed after :func:`rts_smooth`) states.
    prior_means, prior_covariances : (N, 4), (N, 4, 4) ndarray of float
        One-step predictions.
    measured : (N,) ndarray of bool
        Frames whose measurement was used.
    process_noise : (N, 4, 4) ndarray of float
        Sigma_p used in each frame's prediction (constant for the KF, estimated by the AKF).
    transition : (4, 4) ndarray of float
        Psi.
    method : str
        "kf", "akf", "pf" (+ "+rts" when smoothed).
    """

    means: NDArray[np.float64]
    covariances: NDArray[np.float64]
    prior_means: NDArray[np.float64]
    prior_covariances: NDArray[np.float64]
    measured: NDArray[np.bool_]
    process_noise: NDArray[np.float64]
    transition: NDArray[np.float64]
    method: str

    @property
    def positions_px(self) -> NDArray[np.float64]:
        """(N, 2) posterior centres ``(u, v)``, px."""
        return self.means[:, :2]

    @property
    def prior_positions_px(self) -> NDArray[np.float64]:
        """(N, 2) predicted centres, px."""
        return self.prior_means[:, :2]

    @property
    def n_frames(self) -> int:
        return len(self.means)


class Tracker(Protocol):
    """What :func:`uscal.shape.track_images` needs from a tracker."""

    method: str

    def reset(self, initial_px: ArrayLike | None = None) -> None: ...
    def predict(self) -> NDArray[np.float64]: ...
    def update(self, measurement: Any) -> FilterState: ...
    def step(self, measurement: Any) -> FilterState: ...
    def run(self, measurements: Any) -> Track: ...


def _centre_of(measurement: Any) -> NDArray[np.float64] | None:
    """(2,) centre from a CrossSection-like object or an array; None for a missing one."""
    if measurement is None:
        return None
    centre = getattr(measurement, "centre_px", measurement)
    z = np.asarray(centre, dtype=np.float64)
    if z.shape != (2,):
        raise InputError(f"a measurement must be a (u, v) pair, got shape {z.shape}")
    if not np.all(np.isfinite(z)):
        return None
    return z


_NAN4 = np.full(4, np.nan)
_NAN44 = np.full((4, 4), np.nan)


class _SequentialFilter:
    """``step`` and ``run`` for a filter with ``reset``, ``predict`` and ``update``.

    Subclasses provide ``predict()``, ``update(measurement)``, ``reset()``, the
    ``process_noise`` used by the last prediction, ``transition`` and ``method``.
    """

    method: str
    transition: NDArray[np.float64]
    process_noise: NDArray[np.float64]

    def step(self, measurement: Any) -> FilterState:
        """Predict and update for one frame; ``None`` = no measurement."""
        self.predict()
        return self.update(measurement)

    def run(self, measurements: Any) -> Track:
        """Reset, then filter every frame of ``measurements`` (None = missing)."""
        self.reset()
        states, noises = [], []
        for m in measurements:
            self.predict()
            noises.append(self.process_noise.copy())
            states.append(self.update(m))
        return _stack(states, noises, self.transition, self.method)


def _stack(states: list[FilterState], noises: list, transition, method: str) -> Track:
    n = len(states)
    if n == 0:
        e4, e44 = np.empty((0, 4)), np.empty((0, 4, 4))
        return Track(e4, e44, e4, e44, np.empty(0, bool), e44, transition, method)
    return Track(
        means=np.array([s.mean for s in states]),
        covariances=np.array([s.covariance for s in states]),
        prior_means=np.array([s.prior_mean for s in states]),
        prior_covariances=np.array([s.prior_covariance for s in states]),
        measured=np.array([s.measured for s in states]),
        process_noise=np.array(noises),
        transition=transition,
        method=method,
    )


def rts_smooth(track: Track) -> Track:
    """Rauch-Tung-Striebel smoothing of a KF/AKF track (fixed-interval, offline).

    ``C_k = Sigma_k Psi^T (Sigma+_{k+1})^-1``,
    ``mu^s_k = mu_k + C_k (mu^s_{k+1} - mu+_{k+1})``,
    ``Sigma^s_k = Sigma_k + C_k (Sigma^s_{k+1} - Sigma+_{k+1}) C_k^T``.
    Frames before the filter started (NaN) are left as they are; the run of
    started frames is smoothed.

    Parameters
    ----------
    track : Track from :class:`KalmanFilter` or :class:`AdaptiveKalmanFilter`.

    Returns
    -------
    Track with smoothed ``means``/``covariances`` (priors unchanged), method "+rts".

    References
    ----------
    Rauch, Tung & Striebel 1965, doi:10.2514/3.3166.
    """
    if track.method.startswith("pf"):
        raise InputError("the RTS smoother applies to kf and akf tracks, not pf")
    means = track.means.copy()
    covs = track.covariances.copy()
    started = np.flatnonzero(np.all(np.isfinite(means), axis=1))
    if len(started) >= 2:
        psi = track.transition
        for k in started[::-1][1:]:
            if k + 1 > started[-1] or not np.all(np.isfinite(track.prior_means[k + 1])):
                continue
            prior_cov = track.prior_covariances[k + 1]
            gain = np.linalg.solve(prior_cov, psi @ covs[k]).T  # C = Sigma Psi^T Sigma+^-1
            means[k] = means[k] + gain @ (means[k + 1] - track.prior_means[k + 1])
            c = track.covariances[k] + gain @ (covs[k + 1] - prior_cov) @ gain.T
            covs[k] = 0.5 * (c + c.T)
    return Track(
        means=means,
        covariances=covs,
        prior_means=track.prior_means,
        prior_covariances=track.prior_covariances,
        measured=track.measured,
        process_noise=track.process_noise,
        transition=track.transition,
        method=track.method + "+rts",
    )
