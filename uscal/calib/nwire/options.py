"""Options of the N-wire calibration: one frozen :class:`NWireOptions` for the API and the CLI.

:func:`uscal.calib.nwire.calibrate.calibrate_nwire` takes the data (capture, phantom,
PhantomToReference, optional dots and validation capture) and one ``NWireOptions``;
``uscal nwire`` builds the same object from its flags in one place
(:func:`uscal._commands.nwire.nwire_options`). The defaults below were chosen by
out-of-sample evidence (``benchmarks/bench_estimators.py``, ``docs/nwire.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from uscal._errors import InputError
from uscal._validation import check_choice

if TYPE_CHECKING:
    from uscal.calib.nwire.segmentation import SegmentationParameters

__all__ = [
    "DEFAULT_NOISE_MODEL",
    "DEFAULT_PHANTOM_CORRECTION",
    "LAG_NOISE_MODEL",
    "METHODS",
    "PHANTOM_CORRECTION_MODES",
    "NWireOptions",
]

METHODS = ("nonlinear", "linear", "besl")
"""Calibration methods: all-wire 2D refinement (default), PLUS's affine fit, Besl/Horn."""

DEFAULT_NOISE_MODEL = "rigid"
"""Residual model of the default nonlinear fit (``noise_model`` of
:func:`uscal.calib.nwire.nonlinear.refine_nonlinear`): generalised least squares with one
random rigid pose error per frame. Chosen by the truth error on simulations and the
held-out figures on the shared capture (``benchmarks/bench_estimators.py``,
``docs/nwire.md``), not by an in-sample figure."""

LAG_NOISE_MODEL = "pose"
"""Residual model of the nonlinear fit when the lag is estimated (``noise_model`` of
:func:`uscal.calib.nwire.nonlinear.refine_nonlinear`; see ``docs/temporal-uncertainty.md``)."""

PHANTOM_CORRECTION_MODES = ("auto", "on", "off")
"""``refine_phantom`` of :class:`NWireOptions`: decide by held-out data, always, never."""

DEFAULT_PHANTOM_CORRECTION = "off"
"""Default ``refine_phantom``, chosen by ``benchmarks/bench_estimators.py`` (truth on
simulations with an exact and a 0.66 mm-off PhantomToReference, held out on the shared
capture against PLUS's linear fit; ``docs/nwire.md``)."""

SPEED_OF_SOUND_RANGE_M_PER_S = (300.0, 3000.0)
"""Accepted speeds of sound (m/s): beyond any medium an N-wire phantom is scanned in."""


@dataclass(frozen=True, slots=True)
class NWireOptions:
    """How :func:`~uscal.calib.nwire.calibrate.calibrate_nwire` calibrates (``uscal nwire``).

    Checked on construction (``InputError`` naming the bad field).

    Attributes
    ----------
    method : {"nonlinear", "linear", "besl"}
        All-wire 2D refinement (default), PLUS's affine least squares, or the
        Besl/Horn rigid fit of the seed thesis.
    segmentation : SegmentationParameters, optional
        Detection parameters (default: PLUS's).
    isotropic : bool
        One pixel spacing for both axes (nonlinear).
    estimate_lag : bool
        Also estimate the tracker lag (nonlinear); refuses a sweep whose
        velocity never reverses.
    refine_phantom : {"auto", "on", "off"} or bool
        A small rigid correction of PhantomToReference (nonlinear): ``"on"``
        (or True) always estimates it, ``"off"`` (or False) never, ``"auto"``
        fits both and keeps the correction only when it predicts held-out
        contiguous blocks better on both the 2D and the PRE3D figure by more than
        :data:`~uscal.calib.nwire.phantom_correction.DECISION_MARGIN`
        (:data:`~uscal.calib.nwire.phantom_correction.DECISION_BLOCKS` blocks; a
        correction the frames do not determine keeps the uncorrected fit). The
        decision, with both candidates' held-out figures, is in the result's
        ``refinement``; with ``cross_validate`` it is made again inside each
        training fold (nested). Default :data:`DEFAULT_PHANTOM_CORRECTION`. Other
        methods: ``"auto"`` means ``"off"``. A bool is stored as ``"on"``/``"off"``.
    phantom_to_reference_error_mm : float, optional
        The stated error of PhantomToReference (the config's ``Error``), mm:
        ``"auto"`` refuses a correction larger than
        :data:`~uscal.calib.nwire.phantom_correction.MAX_CORRECTION_RATIO` times it
        (RMS displacement of the wire end points).
    tracker_lag_s : float
        Known lag (or the starting value when estimating it), s.
    noise_model : {"rigid", "pose", "frame", "independent"}, optional
        Residual model of the nonlinear fit (the ``noise_model`` of
        :func:`uscal.calib.nwire.nonlinear.refine_nonlinear`): generalised least
        squares with one random rigid pose error, 3D translation or in-plane
        shift per frame, or every residual alike (plain least squares). Default:
        :data:`DEFAULT_NOISE_MODEL` (plain least squares on fewer than
        ``MIN_GLS_FRAMES`` segmented frames), or :data:`LAG_NOISE_MODEL` when
        ``estimate_lag`` (the lag is seen only as a per-frame displacement, and
        a random rotation per frame competes with it; ``benchmarks/bench_temporal.py``).
    speed_of_sound_m_per_s : float
        Speed of sound in the phantom's medium during the calibration (e.g.
        1480 for water at room temperature), m/s.
    scanner_speed_of_sound_m_per_s : float
        Speed of sound the scanner assumes (1540), m/s. When the two differ the
        axial (v) column of the result is scaled by scanner / medium, so that
        the calibration maps tissue images at the scanner's speed.
    cross_validate : int, optional
        K for K-fold cross-validation over contiguous time blocks.

    Examples
    --------
    >>> NWireOptions(refine_phantom=True).refine_phantom
    'on'
    >>> NWireOptions(method="besl", estimate_lag=True)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    uscal._errors.InputError: --estimate-lag and --refine-phantom need the nonlinear method, ...
    """

    method: Literal["nonlinear", "linear", "besl"] = "nonlinear"
    segmentation: SegmentationParameters | None = None
    isotropic: bool = False
    estimate_lag: bool = False
    refine_phantom: bool | Literal["auto", "on", "off"] = DEFAULT_PHANTOM_CORRECTION
    phantom_to_reference_error_mm: float | None = None
    tracker_lag_s: float = 0.0
    noise_model: Literal["rigid", "pose", "frame", "independent"] | None = None
    speed_of_sound_m_per_s: float = 1540.0
    scanner_speed_of_sound_m_per_s: float = 1540.0
    cross_validate: int | None = None

    def __post_init__(self) -> None:
        check_choice(self.method, METHODS, "method")
        mode = self.refine_phantom
        if isinstance(mode, (bool, np.bool_)):
            object.__setattr__(self, "refine_phantom", "on" if mode else "off")
        check_choice(self.refine_phantom, PHANTOM_CORRECTION_MODES, "refine_phantom")
        object.__setattr__(self, "tracker_lag_s", float(self.tracker_lag_s))
        low, high = SPEED_OF_SOUND_RANGE_M_PER_S
        for name in ("speed_of_sound_m_per_s", "scanner_speed_of_sound_m_per_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or not low <= value <= high:
                raise InputError(f"{name} must be within 300..3000 m/s, got {value}")
        if self.method != "nonlinear" and (self.estimate_lag or self.refine_phantom == "on"):
            raise InputError(
                f"--estimate-lag and --refine-phantom need the nonlinear method, not {self.method}"
            )
        err = self.phantom_to_reference_error_mm
        if err is not None and not (np.isfinite(err) and err > 0.0):
            raise InputError(f"phantom_to_reference_error_mm must be > 0 mm, got {err}")
        k = self.cross_validate
        if k is not None and k < 2:
            raise InputError(f"cross_validate must be at least 2 blocks, got {k}")
