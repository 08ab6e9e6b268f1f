"""The registry of cross-section trackers ("shape filters"): name -> :class:`ShapeFilter`.

:data:`SHAPE_FILTERS` is the one place a tracker is added: :func:`make_tracker`,
:func:`uscal.shape.tracking.track_images`, :func:`uscal.shape.reconstruct.reconstruct`
and the ``--method`` choices and help of ``uscal shape`` all read it. A
tracker implements the :class:`uscal.shape.filters.Tracker` interface
(``reset``, ``predict``, ``update``, ``process_noise``, ``transition``).

Importing this module is cheap (no cv2, no scipy): the factories import
:mod:`uscal.shape.filters` when they run, so ``uscal --help`` stays fast.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from uscal.shape.filters import Tracker

__all__ = [
    "SHAPE_FILTERS",
    "ShapeFilter",
    "ShapeFilterName",
    "filter_names",
    "make_tracker",
    "shape_filter",
    "smoothable_names",
]

ShapeFilterName = str
"""A key of :data:`SHAPE_FILTERS` (checked at run time by :func:`shape_filter`: the
registry is open, so a ``Literal`` could not list its entries)."""


@dataclass(frozen=True, slots=True)
class ShapeFilter:
    """One tracker of the cross-section centre (image pixels).

    Attributes
    ----------
    factory : callable
        ``factory(seed=seed, **options) -> Tracker``: a fresh tracker; ``options``
        are the keyword arguments of its class (``dt_s``, ``process_noise``, ...),
        ``seed`` seeds its randomness (ignored by deterministic trackers).
    description : str
        What it is and where it comes from, for the CLI help (a few words).
    smoothable : bool
        Its track is Gaussian (means and covariances), so the Rauch-Tung-Striebel
        smoother (:func:`uscal.shape.filters.rts_smooth`) applies.
    """

    factory: Callable[..., Tracker]
    description: str
    smoothable: bool


def _kalman(*, seed: int | None = 0, **options: Any) -> Tracker:
    from uscal.shape.filters import KalmanFilter

    return KalmanFilter(**options)


def _adaptive_kalman(*, seed: int | None = 0, **options: Any) -> Tracker:
    from uscal.shape.filters import AdaptiveKalmanFilter

    return AdaptiveKalmanFilter(**options)


def _particle(*, seed: int | None = 0, **options: Any) -> Tracker:
    from uscal.shape.filters import ParticleFilter

    return ParticleFilter(seed=seed, **options)


SHAPE_FILTERS: dict[str, ShapeFilter] = {
    "kf": ShapeFilter(_kalman, "thesis Algorithm 3.1", smoothable=True),
    "akf": ShapeFilter(_adaptive_kalman, "adaptive, Myers-Tapley", smoothable=True),
    "pf": ShapeFilter(_particle, "condensation with ellipse fit", smoothable=False),
}
"""Every tracker by name, in the order the CLI lists them."""


def filter_names() -> tuple[str, ...]:
    """The registered tracker names, in registry order."""
    return tuple(SHAPE_FILTERS)


def smoothable_names() -> tuple[str, ...]:
    """The names of the trackers whose tracks the RTS smoother accepts."""
    return tuple(name for name, entry in SHAPE_FILTERS.items() if entry.smoothable)


def shape_filter(name: ShapeFilterName) -> ShapeFilter:
    """The registry entry of ``name``.

    Raises
    ------
    InputError
        ``name`` is not registered (the message lists the registered names).
    """
    from uscal._validation import check_choice  # numpy: not at import, for ``uscal --help``

    check_choice(name, filter_names(), "method")
    return SHAPE_FILTERS[name]


def make_tracker(method: ShapeFilterName, *, seed: int | None = 0, **options: Any) -> Tracker:
    """A fresh tracker of the registered ``method`` (``"kf"`` :class:`KalmanFilter`,
    ``"akf"`` :class:`AdaptiveKalmanFilter`, ``"pf"`` :class:`ParticleFilter`, ``seed``
    used by the particle filter); ``options`` go to its class."""
    return shape_filter(method).factory(seed=seed, **options)
