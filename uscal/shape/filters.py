"""Trackers of the catheter's cross-section centre over a transverse sweep.

The model (seed thesis, section 3.1): the state of frame t is
``w_t = (u, v, du, dv)`` — the centre in image pixels and its rate in px/s —
with the constant-velocity ("extended Brownian motion") transition

    w_t = Psi w_{t-1} + eps_p,   Psi = [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]]
                                                                   (eqs. 3.1, 3.5-3.7)
    x_t = Phi w_t + eps_m,       Phi = [[1, 0, 0, 0], [0, 1, 0, 0]]      (eqs. 3.3, 3.9)

with eps_p ~ N(0, Sigma_p) and eps_m ~ N(0, Sigma_m). Three trackers share
one interface — ``predict()``, ``update(measurement)``, ``step(measurement)
-> FilterState`` and ``run(measurements) -> Track``, ``None`` meaning "no
measurement in this frame":

- :class:`KalmanFilter` — Algorithm 3.1 with the thesis's parameters as defaults;
- :class:`AdaptiveKalmanFilter` — the limited-memory process-noise estimator of
  Myers & Tapley (1976), which the thesis's eqs. 3.10-3.15 transcribe;
- :class:`ParticleFilter` — the condensation algorithm (Algorithm 3.2) over
  hypotheses of contour points, Kalman-corrected best particles and a direct
  least-squares ellipse fit (Fitzgibbon et al. 1999) whose centre is the estimate;

and :func:`rts_smooth` runs the Rauch-Tung-Striebel smoother over a KF/AKF
track (the whole sweep is available offline; none of the thesis's methods
used it).

References
----------
- S. J. D. Prince, *Computer Vision: Models, Learning and Inference*, CUP 2012,
  ch. 19 (the thesis's [122]: Algorithms 3.1 and 3.2).
- K. A. Myers, B. D. Tapley, "Adaptive sequential estimation with unknown noise
  statistics", IEEE Trans. Autom. Control 21(4):520-523, 1976. doi:10.1109/TAC.1976.1101260
- A. Fitzgibbon, M. Pilu, R. B. Fisher, "Direct least square fitting of ellipses",
  IEEE TPAMI 21(5):476-480, 1999. doi:10.1109/34.765658
- H. E. Rauch, F. Tung, C. T. Striebel, "Maximum likelihood estimates of linear
  dynamic systems", AIAA J. 3(8):1445-1450, 1965. doi:10.2514/3.3166
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._options import with_fields
from uscal.shape.tracks import (
    _NAN4,
    _NAN44,
    FilterState,
    Track,
    Tracker,
    _centre_of,
    _SequentialFilter,
    regularize_covariance,
    rts_smooth,
    transition_matrix,
)

__all__ = [
    "MEASUREMENT_EIGENVALUE_FLOOR_PX2",
    "OBSERVATION",
    "THESIS_DT_S",
    "THESIS_MEASUREMENT_NOISE_PX2",
    "AdaptiveKalmanFilter",
    "FilterState",
    "KalmanFilter",
    "ParticleFilter",
    "ParticleFilterOptions",
    "Track",
    "Tracker",
    "regularize_covariance",
    "rts_smooth",
    "transition_matrix",
]  # FilterState, Track, Tracker, rts_smooth and the matrices are uscal.shape.tracks'

THESIS_DT_S = 1.0 / 25.0
"""Frame interval of the thesis's scanner (25 Hz), s."""

THESIS_MEASUREMENT_NOISE_PX2 = np.array([[2.0, 2.0], [2.0, 2.0]])
"""Sigma_m as the thesis prints it (singular: eigenvalues 4 and 0)."""

MEASUREMENT_EIGENVALUE_FLOOR_PX2 = 1.0
"""Smallest eigenvalue Sigma_m is lifted to (1 px^2: the centroid's quantisation and
thresholding noise are of that order), which turns the printed [[2, 2], [2, 2]]
into [[2.5, 1.5], [1.5, 2.5]] (eigenvalues 4 and 1, same eigenvectors)."""

OBSERVATION = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
"""Phi, eq. 3.9."""


class KalmanFilter(_SequentialFilter):
    """Kalman filter of the cross-section centre, thesis Algorithm 3.1.

    Parameters
    ----------
    dt_s : float
        Frame interval in Psi (thesis: 1/25 s).
    process_noise : (4, 4) array_like
        Sigma_p (thesis: 0.01 I).
    measurement_noise : (2, 2) array_like
        Sigma_m, px^2 (thesis: [[2, 2], [2, 2]]); lifted to positive definite
        with :func:`regularize_covariance` and ``measurement_floor_px2``.
    measurement_floor_px2 : float
        Smallest eigenvalue of Sigma_m (default 1 px^2: the thesis's singular
        matrix becomes [[2.5, 1.5], [1.5, 2.5]]).
    initial_covariance : (4, 4) array_like
        Sigma_0 (thesis: 100 I).
    initial_px : (2,) array_like, optional
        mu_0's position, the insertion point (thesis: (60, 40)); when None the
        first measurement starts the filter (velocity 0).

    Notes
    -----
    Prediction ``mu+ = Psi mu``, ``Sigma+ = Psi Sigma Psi^T + Sigma_p``; update with
    ``K = Sigma+ Phi^T S^-1`` (``S = Phi Sigma+ Phi^T + Sigma_m``, solved, not
    inverted) and the Joseph form ``(I - K Phi) Sigma+ (I - K Phi)^T + K Sigma_m K^T``,
    which stays symmetric positive definite where the thesis's ``(I - K Phi) Sigma+``
    can drift. A missing measurement (``None``) keeps the prediction. The thesis's
    mu_p and mu_m are 0.

    Examples
    --------
    >>> import numpy as np
    >>> kf = KalmanFilter(initial_px=(60.0, 40.0))
    >>> track = kf.run([(60.0, 40.0), None, (60.0, 40.5)])
    >>> track.measured.tolist()
    [True, False, True]
    """

    method = "kf"

    def __init__(
        self,
        *,
        dt_s: float = THESIS_DT_S,
        process_noise: ArrayLike | None = None,
        measurement_noise: ArrayLike | None = None,
        measurement_floor_px2: float = MEASUREMENT_EIGENVALUE_FLOOR_PX2,
        initial_covariance: ArrayLike | None = None,
        initial_px: ArrayLike | None = None,
    ) -> None:
        if not dt_s > 0:
            raise InputError(f"dt_s must be > 0, got {dt_s}")
        if not measurement_floor_px2 > 0:
            raise InputError(f"measurement_floor_px2 must be > 0, got {measurement_floor_px2}")
        self.dt_s = float(dt_s)
        self.transition = transition_matrix(self.dt_s)
        q = 0.01 * np.eye(4) if process_noise is None else np.asarray(process_noise, float)
        r = THESIS_MEASUREMENT_NOISE_PX2 if measurement_noise is None else measurement_noise
        r = np.asarray(r, dtype=np.float64)
        p0 = 100.0 * np.eye(4) if initial_covariance is None else initial_covariance
        p0 = np.asarray(p0, dtype=np.float64)
        for name, m, shape in (("process_noise", q, (4, 4)), ("measurement_noise", r, (2, 2)),
                               ("initial_covariance", p0, (4, 4))):
            if m.shape != shape or not np.all(np.isfinite(m)):
                raise InputError(f"{name} must be a finite {shape} matrix, got shape {m.shape}")
        self.initial_process_noise = regularize_covariance(q, 0.0)
        self.measurement_noise = regularize_covariance(r, measurement_floor_px2)
        self.initial_covariance = regularize_covariance(p0, 1e-12)
        self._initial_px = None if initial_px is None else self._check_px(initial_px)
        self.reset()

    @staticmethod
    def _check_px(px: ArrayLike) -> NDArray[np.float64]:
        p = np.asarray(px, dtype=np.float64)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise InputError(f"initial_px must be a finite (u, v) pair, got {p!r}")
        return p

    # -- state ---------------------------------------------------------------------------
    def reset(self, initial_px: ArrayLike | None = None) -> None:
        """Forget the past; restart at ``initial_px`` (or the constructor's, or the next
        measurement)."""
        start = self._check_px(initial_px) if initial_px is not None else self._initial_px
        self.process_noise = self.initial_process_noise.copy()
        self.process_mean = np.zeros(4)
        self._mean: NDArray[np.float64] | None = None
        self._cov = self.initial_covariance.copy()
        if start is not None:
            self._mean = np.array([start[0], start[1], 0.0, 0.0])
        self._prior_mean = _NAN4
        self._prior_cov = _NAN44
        self._predicted = False
        self._reset_adaptation()

    def _reset_adaptation(self) -> None:
        """Hook for the AKF."""

    @property
    def started(self) -> bool:
        """True once the filter has a state (mu_0 given or first measurement seen)."""
        return self._mean is not None

    @property
    def prior_px(self) -> NDArray[np.float64]:
        """Predicted centre for the current frame (after :meth:`predict`), px."""
        return self._prior_mean[:2]

    # -- Algorithm 3.1 ---------------------------------------------------------------------
    def predict(self) -> NDArray[np.float64]:
        """Predict the current frame from the last posterior; return the predicted (u, v)."""
        if self._mean is None:
            self._prior_mean, self._prior_cov = _NAN4, _NAN44
        else:
            psi = self.transition
            self._prior_mean = self.process_mean + psi @ self._mean  # mu+ = mu_p + Psi mu_{t-1}
            self._prior_cov = psi @ self._cov @ psi.T + self.process_noise  # Sigma+
        self._predicted = True
        return self._prior_mean[:2].copy()

    def update(self, measurement: Any) -> FilterState:
        """Correct the prediction with ``measurement`` ((u, v), a CrossSection, or None)."""
        if not self._predicted:
            raise RuntimeError("update() needs predict() first")
        self._predicted = False
        z = _centre_of(measurement)
        just_started = False
        if self._mean is None:  # not started: the first measurement starts the filter
            if z is None:
                return FilterState(_NAN4, _NAN44, _NAN4, _NAN44, False)
            just_started = True
            self._mean = np.array([z[0], z[1], 0.0, 0.0])
            self._cov = self.initial_covariance.copy()
            self.predict()
            self._predicted = False
        prev_mean, prev_cov = self._mean, self._cov
        prior_mean, prior_cov = self._prior_mean, self._prior_cov
        if z is None:
            mean, cov = prior_mean, prior_cov
        else:
            r = self.measurement_noise
            s = prior_cov[:2, :2] + r  # S = Phi Sigma+ Phi^T + Sigma_m
            gain = np.linalg.solve(s, prior_cov[:2, :]).T  # K = Sigma+ Phi^T S^-1
            mean = prior_mean + gain @ (z - prior_mean[:2])  # mu_t = mu+ + K (x - Phi mu+)
            ikh = np.eye(4)
            ikh[:, :2] -= gain
            cov = ikh @ prior_cov @ ikh.T + gain @ r @ gain.T  # Joseph form
            cov = 0.5 * (cov + cov.T)
        self._mean, self._cov = mean, cov
        state = FilterState(mean, cov, prior_mean, prior_cov, z is not None)
        if z is not None and not just_started:  # a start from z is no process-noise sample
            self._adapt(prev_mean, prev_cov, mean, cov)
        return state

    def _adapt(self, prev_mean, prev_cov, mean, cov) -> None:
        """Hook for the AKF: called after every update that used a measurement."""



class AdaptiveKalmanFilter(KalmanFilter):
    """Kalman filter with the limited-memory process-noise estimator of Myers & Tapley.

    After each frame with a measurement, the process-noise sample
    ``q_k = mu_k - Psi mu_{k-1}`` (posterior means) and
    ``Delta_k = Psi Sigma_{k-1} Psi^T - Sigma_k`` (posterior covariances) join a
    window of the last ``window`` (N) samples, and once the window is full

        Sigma_p = 1/(N-1) sum_j [ (q_j - qbar)(q_j - qbar)^T - (N-1)/N Delta_j ]

    (Myers & Tapley 1976, the estimator eq. 3.10 transcribes), projected onto the
    positive semi-definite cone with an eigenvalue floor, and the sample mean
    ``qbar`` becomes the process noise's mean mu_p of eq. 3.1 (Myers & Tapley
    estimate both). Both are used from the next prediction on,
    ``mu+ = mu_p + Psi mu_{k-1}``, ``Sigma+ = Psi Sigma Psi^T + Sigma_p``.

    Deviations from the thesis (eqs. 3.10-3.15 and appendix B.3); 1-5 as DESIGN.md
    fixes them:

    1. The sample is ``q_k = mu_k - Psi mu_{k-1}``; eq. 3.12 prints "+" and the
       appendix code computes both and mixes them (``q_i`` with "-" for the mean,
       ``q_k`` with "+" for the covariance).
    2. The normaliser is ``1/(N-1)`` for the window (eq. 3.10 prints ``1/(k-1)``,
       which shrinks the estimate as the sweep goes on).
    3. Delta uses the posterior covariances Sigma_{k-1}, Sigma_k (the appendix code's
       ``P_stack`` of predictions and eq. 3.10's text "notated as Sigma+" disagree).
    4. Estimation starts only after N real samples; the thesis seeds ``q_1 = mu_0``
       and ``Delta_1 = -Sigma_0 = -100 I``, which drags the first estimates far off.
       Frames without a measurement add no sample (their q would be 0 by
       construction), nor does the frame whose measurement started the filter.
    5. The estimate is projected to positive semi-definite with a floor; eq. 3.11 can
       return an indefinite matrix (the Delta term), which breaks the next prediction.
       The floor (``process_noise_floor``, default 4 px^2) applies in frame units —
       px for the position, px/frame for the rate, where the two are comparable —
       and also to the starting Sigma_p (the thesis's 0.01 I becomes the floor).
    6. ``qbar`` is used as mu_p (the thesis sets mu_p = 0 and uses qbar only inside
       the covariance): on a curve the posterior corrections all point the same way,
       the mean-free covariance cannot see that, and without mu_p the filter keeps
       lagging (``estimate_mean=False`` gives the thesis's mu_p = 0).
    7. The window sums are recomputed from the stored N samples instead of the
       recursive update of eqs. 3.11 and 3.13: the same in exact arithmetic,
       without the rounding drift of adding and removing terms for a whole sweep.

    Parameters
    ----------
    window : int
        N, number of samples in the estimator (thesis: 5).
    process_noise_floor : float
        Smallest eigenvalue of Sigma_p in frame units (px^2, (px/frame)^2).
    estimate_mean : bool
        Use the window's mean sample qbar as mu_p.
    **kwargs
        As :class:`KalmanFilter`.

    References
    ----------
    Myers & Tapley 1976, doi:10.1109/TAC.1976.1101260; seed thesis eqs. 3.10-3.15, B.3.
    """

    method = "akf"

    def __init__(
        self,
        *,
        window: int = 5,
        process_noise_floor: float = 4.0,
        estimate_mean: bool = True,
        **kwargs: Any,
    ):
        if int(window) != window or window < 2:
            raise InputError(f"window must be an integer >= 2, got {window}")
        if not process_noise_floor >= 0:
            raise InputError(f"process_noise_floor must be >= 0, got {process_noise_floor}")
        self.window = int(window)
        self.process_noise_floor = float(process_noise_floor)
        self.estimate_mean = bool(estimate_mean)
        super().__init__(**kwargs)

    def _floored(self, matrix: NDArray[np.float64]) -> NDArray[np.float64]:
        """PSD projection with the floor, in frame units (px, px/frame) where position
        and rate are comparable."""
        scale = np.array([1.0, 1.0, self.dt_s, self.dt_s])
        outer = np.outer(scale, scale)
        return regularize_covariance(matrix * outer, self.process_noise_floor) / outer

    @property
    def n_samples(self) -> int:
        """Process-noise samples in the window (estimation runs once it holds N)."""
        return len(self._q)

    def _reset_adaptation(self) -> None:
        self.process_noise = self._floored(self.initial_process_noise)
        self._q: collections.deque = collections.deque(maxlen=self.window)
        self._delta: collections.deque = collections.deque(maxlen=self.window)
        self.process_mean = np.zeros(4)

    def _adapt(self, prev_mean, prev_cov, mean, cov) -> None:
        psi = self.transition
        self._q.append(mean - psi @ prev_mean)  # q_k = mu_k - Psi mu_{k-1}
        self._delta.append(psi @ prev_cov @ psi.T - cov)  # Delta_k
        n = self.window
        if len(self._q) < n:
            return
        q = np.array(self._q)
        dev = q - q.mean(axis=0)
        sample = dev.T @ dev / (n - 1)
        estimate = sample - np.sum(self._delta, axis=0) / n  # (N-1)/N * 1/(N-1) = 1/N
        self.process_noise = self._floored(estimate)
        if self.estimate_mean:
            self.process_mean = q.mean(axis=0)  # qbar, the process noise's mean (mu_p)


@dataclass(frozen=True, slots=True)
class ParticleFilterOptions:
    """Options of :class:`ParticleFilter`.

    Attributes
    ----------
    n_particles : int
        J (thesis: 400).
    dt_s : float
        Frame interval in Psi.
    process_noise : (4, 4) array_like
        Sigma_p of the particles (default diag(9 px^2, 9 px^2, 900, 900 (px/s)^2): 3 px
        and 1.2 px/frame per frame at 25 Hz; the thesis's 0.01 I freezes the particles,
        which B.4 makes up for by breeding in a +-30 px box).
    measurement_noise : (2, 2) array_like
        Sigma_m of a contour point, px^2 (thesis B.4: [[22.5, 15], [15, 10]]; default
        0.5 I: a boundary pixel is within half a pixel of the edge), lifted with
        ``measurement_floor_px2`` (default 0.25 px^2).
    weight_sigma_px : float
        sigma_w of the weights.
    initial_spread_px : float
        Half-width of the box the particles start in around the insertion point
        (thesis: 20 px).
    ellipse_points : int or None
        Number of angular sectors whose best particle goes into the ellipse fit
        (default 40 = 2 sqrt(J); None: sqrt(J) = 20, the thesis's number, which
        leaves the centre about 1.4 times noisier).
    initial_covariance : (4, 4) array_like, optional
        Sigma_0 (default 100 I).
    """

    n_particles: int = 400
    dt_s: float = THESIS_DT_S
    process_noise: ArrayLike | None = None
    measurement_noise: ArrayLike | None = None
    measurement_floor_px2: float = 0.25
    weight_sigma_px: float = 2.0
    initial_spread_px: float = 20.0
    initial_covariance: ArrayLike | None = None
    ellipse_points: int | None = 40


class ParticleFilter(_SequentialFilter):
    """Condensation tracker of the cross-section contour (thesis Algorithm 3.2).

    Each of the ``n_particles`` particles is a hypothesis ``(u, v, du, dv)`` of a
    point of the cross-section's contour. Per frame:

    1. every particle is drawn from the temporal model ``N(Psi w, Sigma_p)``
       (Algorithm 3.2, "draw sample from temporal update model"); the particles
       share one Kalman covariance, propagated as in Algorithm 3.1;
    2. its weight is ``exp(-d^2 / (2 sigma_w^2))`` with ``d`` its distance to the
       segmented contour (nearest contour pixel, cKDTree);
    3. the best particle of each of ``ellipse_points`` (40) angular sectors around the
       blob's centroid is Kalman-corrected towards the contour point at its own angle,
       and a direct least-squares ellipse (Fitzgibbon; OpenCV ``fitEllipseDirect``)
       is fitted to them: its centre is the estimate;
    4. three quarters of the particles are resampled systematically by weight and moved
       by the same Kalman correction, a quarter is bred anew on contour points drawn
       uniformly (the thesis "breeds" new particles around the corrected ones), so that
       the particles keep covering the whole contour;
    5. the ellipse centres feed a constant-velocity :class:`AdaptiveKalmanFilter`
       (measurement noise 0.25 px^2) whose prediction is the PF's prediction (gating)
       and its estimate in frames without a measurement (bridging); the particles take
       its rate (points of one contour move together), so the ring stays on the section
       when it moves faster than its own radius per frame.

    Deviations from the thesis's appendix B.4: weights from the distance to the
    contour (a Gaussian) instead of ``1/|median radius - particle radius|``, which
    is infinite on the contour; one best particle per sector (the thesis's best
    ``sqrt(J)`` overall can all sit on one side, and an ellipse through an arc is
    ill-conditioned), 40 sectors instead of ``sqrt(J)`` = 20; correction towards the
    contour point at the same angle (B.4 pairs the u and v of two different edge
    pixels); systematic resampling and breeding on the contour instead of breeding in
    a uniform +-30 px box; the particles take the section's rate from the centre
    filter; sampling noise and Kalman process noise are the same Sigma_p, so the
    covariance means what the particles do.

    Parameters
    ----------
    options : ParticleFilterOptions, optional
        J, Sigma_p, Sigma_m, the weights and the start (defaults:
        :class:`ParticleFilterOptions`).
    initial_px : (2,) array_like, optional
        The insertion point; when None the first measurement's centroid.
    seed : int or numpy Generator
        Randomness (reproducible).
    **fields
        Fields of :class:`ParticleFilterOptions` that replace those of ``options``.
    """

    method = "pf"

    def __init__(
        self,
        options: ParticleFilterOptions | None = None,
        *,
        initial_px: ArrayLike | None = None,
        seed: int | np.random.Generator | None = 0,
        **fields: Any,
    ) -> None:
        opts = with_fields(options, ParticleFilterOptions, fields)
        n_particles, ellipse_points, dt_s = opts.n_particles, opts.ellipse_points, opts.dt_s
        weight_sigma_px, initial_spread_px = opts.weight_sigma_px, opts.initial_spread_px
        if ellipse_points is not None and (int(ellipse_points) != ellipse_points
                                           or ellipse_points < 6):
            raise InputError(f"ellipse_points must be an integer >= 6, got {ellipse_points}")
        if int(n_particles) != n_particles or n_particles < 25:
            raise InputError(f"n_particles must be an integer >= 25, got {n_particles}")
        if not dt_s > 0:
            raise InputError(f"dt_s must be > 0, got {dt_s}")
        if not weight_sigma_px > 0 or not initial_spread_px > 0:
            raise InputError("weight_sigma_px and initial_spread_px must be > 0")
        self.n_particles = int(n_particles)
        self.n_best = int(ellipse_points) if ellipse_points else round(np.sqrt(self.n_particles))
        self.dt_s = float(dt_s)
        self.transition = transition_matrix(self.dt_s)
        q = np.diag([9.0, 9.0, 900.0, 900.0]) if opts.process_noise is None else opts.process_noise
        r = 0.5 * np.eye(2) if opts.measurement_noise is None else opts.measurement_noise
        p0 = 100.0 * np.eye(4) if opts.initial_covariance is None else opts.initial_covariance
        q, r, p0 = (np.asarray(m, dtype=np.float64) for m in (q, r, p0))
        for name, m, shape in (("process_noise", q, (4, 4)), ("measurement_noise", r, (2, 2)),
                               ("initial_covariance", p0, (4, 4))):
            if m.shape != shape or not np.all(np.isfinite(m)):
                raise InputError(f"{name} must be a finite {shape} matrix, got shape {m.shape}")
        self.process_noise = regularize_covariance(q, 0.0)
        self._noise_chol = np.linalg.cholesky(regularize_covariance(q, 1e-12))
        self.measurement_noise = regularize_covariance(r, opts.measurement_floor_px2)
        self.initial_covariance = regularize_covariance(p0, 1e-12)
        self.weight_sigma_px = float(weight_sigma_px)
        self.initial_spread_px = float(initial_spread_px)
        self._initial_px = None if initial_px is None else KalmanFilter._check_px(initial_px)
        self._seed = seed
        self.reset()

    def reset(self, initial_px: ArrayLike | None = None) -> None:
        """Restart: new random generator from the seed, particles around ``initial_px``."""
        self._rng = np.random.default_rng(self._seed)
        start = KalmanFilter._check_px(initial_px) if initial_px is not None else self._initial_px
        self._particles: NDArray[np.float64] | None = None
        # the ellipse centres feed a constant-velocity AKF: prediction, gating, bridging
        self._centre_filter = AdaptiveKalmanFilter(
            dt_s=self.dt_s,
            measurement_noise=0.25 * np.eye(2),
            measurement_floor_px2=0.01,
            initial_covariance=self.initial_covariance,
        )
        self._cov = self.initial_covariance.copy()
        self._prior_centre, self._prior_centre_cov = _NAN4, _NAN44
        self._predicted = False
        if start is not None:
            self._start(start)

    def _start(self, centre_px: NDArray[np.float64]) -> None:
        j = self.n_particles
        box = self._rng.uniform(-self.initial_spread_px, self.initial_spread_px, (j, 2))
        self._particles = np.zeros((j, 4))
        self._particles[:, :2] = centre_px + box
        self._cov = self.initial_covariance.copy()
        self._centre_filter.reset(centre_px)

    @property
    def started(self) -> bool:
        return self._particles is not None

    @property
    def particles(self) -> NDArray[np.float64] | None:
        """(J, 4) current particles (a copy), or None before the start."""
        return None if self._particles is None else self._particles.copy()

    @property
    def prior_px(self) -> NDArray[np.float64]:
        return self._prior_centre[:2]

    def predict(self) -> NDArray[np.float64]:
        """Draw every particle from the temporal model; return the predicted centre."""
        if self._particles is None:
            self._prior_centre, self._prior_centre_cov = _NAN4, _NAN44
        else:
            psi = self.transition
            noise = self._rng.standard_normal(self._particles.shape) @ self._noise_chol.T
            self._particles = self._particles @ psi.T + noise
            self._cov = psi @ self._cov @ psi.T + self.process_noise
            self._centre_filter.predict()
            self._prior_centre = self._centre_filter._prior_mean
            self._prior_centre_cov = self._centre_filter._prior_cov
        self._predicted = True
        return self._prior_centre[:2].copy()

    def update(self, measurement: Any) -> FilterState:
        """Weigh, correct and resample with a CrossSection (needs ``contour_px``), or None."""
        if not self._predicted:
            raise RuntimeError("update() needs predict() first")
        self._predicted = False
        if measurement is None:
            if self._particles is None:
                return FilterState(_NAN4, _NAN44, _NAN4, _NAN44, False)
            return self._centre_filter.update(None)
        contour = getattr(measurement, "contour_px", None)
        if contour is None:
            raise InputError("the particle filter needs cross-sections with contour_px")
        contour = np.asarray(contour, dtype=np.float64)
        centroid = np.asarray(measurement.centre_px, dtype=np.float64)
        if self._particles is None:
            self._start(centroid)
            self.predict()
            self._predicted = False
        axes = getattr(measurement, "axes_px", None)
        return self._correct(contour, centroid, None if axes is None else np.asarray(axes, float))

    def _correct(
        self,
        contour: NDArray[np.float64],
        centroid: NDArray[np.float64],
        blob_axes_px: NDArray[np.float64] | None,
    ) -> FilterState:
        x = self._particles
        j = self.n_particles
        from scipy.spatial import cKDTree  # here: only the particle filter needs it

        # -- weights from the distance to the contour -------------------------------------
        dist, _ = cKDTree(contour).query(x[:, :2])
        logw = -0.5 * (dist / self.weight_sigma_px) ** 2
        w = np.exp(logw - logw.max())
        w /= w.sum()
        # -- Kalman gain (shared covariance), contour point at each particle's angle -------
        r = self.measurement_noise
        s = self._cov[:2, :2] + r
        gain = np.linalg.solve(s, self._cov[:2, :]).T
        contour_angle = np.arctan2(contour[:, 1] - centroid[1], contour[:, 0] - centroid[0])
        order = np.argsort(contour_angle)
        sorted_angle = contour_angle[order]
        sorted_pts = contour[order]

        def targets(points: NDArray[np.float64]) -> NDArray[np.float64]:
            ang = np.arctan2(points[:, 1] - centroid[1], points[:, 0] - centroid[0])
            idx = np.searchsorted(sorted_angle, ang) % len(sorted_angle)
            prev = (idx - 1) % len(sorted_angle)
            d_next = np.abs(np.angle(np.exp(1j * (sorted_angle[idx] - ang))))
            d_prev = np.abs(np.angle(np.exp(1j * (sorted_angle[prev] - ang))))
            return sorted_pts[np.where(d_next <= d_prev, idx, prev)]

        # -- best particle per angular sector -> corrected -> ellipse ----------------------
        ang = np.arctan2(x[:, 1] - centroid[1], x[:, 0] - centroid[0])
        sector = ((ang + np.pi) / (2 * np.pi) * self.n_best).astype(int)
        sector = np.minimum(sector, self.n_best - 1)
        best_of = np.full(self.n_best, -1)  # at most one per sector
        key = np.lexsort((w, sector))  # by sector, then weight ascending
        last = np.r_[sector[key][1:] != sector[key][:-1], True]
        best_of[sector[key][last]] = key[last]
        best = best_of[best_of >= 0]
        corrected = x[best] + (targets(x[best]) - x[best, :2]) @ gain.T
        centre_px, centre_var = _ellipse_centre(corrected[:, :2], centroid, blob_axes_px)
        # -- systematic resampling, same correction for everyone; a quarter is bred anew ----
        # on contour points drawn uniformly, so the particles keep covering the whole contour
        # (resampling alone gathers them on the part of the contour they reached first)
        n_bred = j // 4
        n_kept = j - n_bred
        positions = (self._rng.random() + np.arange(n_kept)) / n_kept
        idx = np.minimum(np.searchsorted(np.cumsum(w), positions), j - 1)
        kept = x[idx]
        kept = kept + (targets(kept) - kept[:, :2]) @ gain.T
        bred = np.empty((n_bred, 4))
        bred[:, :2] = contour[self._rng.integers(0, len(contour), n_bred)]
        bred[:, 2:] = kept[:, 2:].mean(axis=0)
        x = np.vstack([kept, bred])
        self._particles = x
        ikh = np.eye(4)
        ikh[:, :2] -= gain
        self._cov = ikh @ self._cov @ ikh.T + gain @ r @ gain.T
        # -- the estimate: the ellipse centre; its rate from the centre filter ---------------
        st = self._centre_filter.update(centre_px)
        # contour points move with the section: every particle takes the section's rate
        self._particles[:, 2:] = st.mean[2:]
        mean = np.array([centre_px[0], centre_px[1], st.mean[2], st.mean[3]])
        cov = st.covariance.copy()
        cov[:2, :2] = np.eye(2) * centre_var
        cov[:2, 2:] = cov[2:, :2] = 0.0
        return FilterState(mean, cov, st.prior_mean, st.prior_covariance, True)



def _ellipse_centre(
    points: NDArray[np.float64],
    fallback: NDArray[np.float64],
    blob_axes_px: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], float]:
    """Centre of the direct least-squares ellipse through ``points`` and its variance, px^2.

    The variance is that of a circle fit's centre, ``2 s^2 / n`` for ``n`` points
    spread round the circle with radial residual sd ``s`` (floored at 0.01 px^2).
    Fewer than 6 points, or a fit that is not plausible (centre farther from the
    blob's centroid than its larger radius, or axes outside 0.5-2 times the blob's
    equivalent ellipse): the blob's centroid with 1 px^2.
    """
    if len(points) >= 6:
        (cu, cv), (da, db), _ = cv2.fitEllipseDirect(points.astype(np.float32))
        centre = np.array([cu, cv], dtype=np.float64)
        axes = np.sort([da, db])[::-1]
        ok = bool(np.all(np.isfinite(centre)) and np.all(np.isfinite(axes)) and axes[1] > 0)
        if ok and blob_axes_px is not None and np.all(blob_axes_px > 0):
            ratio = axes / np.sort(blob_axes_px)[::-1]
            ok = bool(np.all((ratio > 0.5) & (ratio < 2.0)))
            ok = ok and float(np.linalg.norm(centre - fallback)) < 0.5 * float(blob_axes_px.max())
        elif ok:
            ok = float(np.linalg.norm(centre - fallback)) < 0.5 * float(axes[0])
        if ok:
            radius = 0.25 * (da + db)
            resid = np.linalg.norm(points - centre, axis=1) - radius
            return centre, max(2.0 * float(np.mean(resid**2)) / len(points), 0.01)
    return fallback.copy(), 1.0
