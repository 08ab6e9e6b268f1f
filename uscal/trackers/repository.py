"""The named transform repository: frames, edges, inverses, chains and validity.

A :class:`TransformRepository` holds transforms between named coordinate
frames the way PLUS's ``vtkPlusTransformRepository`` does: each stored
transform ``AToB`` is an edge of an undirected tree of frames; ``BToA`` comes
free as its inverse; any ``XToY`` between connected frames is the product of
the edges along the unique path, and it is valid only when every edge on the
path is valid. An edge that would connect two frames already connected
through other edges (a cycle: two ways to get from one to the other that may
disagree) is refused.

Stored transforms may be single ``(4, 4)`` matrices or per-frame ``(N, 4, 4)``
stacks with ``(N,)`` validity; chains broadcast, so a static
``PhantomToReference`` composes with a tracked ``ProbeToTracker`` stack.

The PLUS ``<CoordinateDefinitions>`` element (``<Transform From= To= Matrix=
Error= Date=/>``) is read by :func:`read_coordinate_definitions` and written
by :func:`write_coordinate_definitions` / :func:`coordinate_definitions_element`
(:mod:`uscal.trackers.coordinate_definitions`, re-exported here).
"""

from __future__ import annotations

import itertools
import logging
import re
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import (
    InputError,
    NoTransformPathError,
    TransformCycleError,
)
from uscal.trackers._rigid import invert
from uscal.trackers.coordinate_definitions import (
    config_transform,
    coordinate_definitions_element,
    read_coordinate_definitions,
    write_coordinate_definitions,
)
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "TransformRecord",
    "TransformRepository",
    "config_transform",
    "coordinate_definitions_element",
    "frame_transforms",
    "join_transform_name",
    "read_coordinate_definitions",
    "sequence_repository",
    "split_transform_name",
    "write_coordinate_definitions",
]

logger = logging.getLogger(__name__)

_FRAME_NAME = re.compile(r"^[A-Z][A-Za-z0-9_]*$")


def split_transform_name(name: str) -> tuple[str, str]:
    """``"ProbeToTracker"`` -> ``("Probe", "Tracker")``.

    The split is at the one ``"To"`` followed by an upper-case letter, as in
    PLUS (``"StylusTipToStylus"`` -> ``("StylusTip", "Stylus")``; ``"ToolToTracker"``
    -> ``("Tool", "Tracker")``). A trailing ``"Transform"`` is dropped.

    Raises
    ------
    InputError
        No such ``To`` or more than one (ambiguous), or frame names that do
        not start with an upper-case letter.
    """
    base = name[: -len("Transform")] if name.endswith("Transform") and name != "Transform" else name
    cuts = [m.start() for m in re.finditer(r"To(?=[A-Z])", base) if m.start() > 0]
    if len(cuts) != 1:
        what = "no" if not cuts else "an ambiguous"
        raise InputError(
            f"transform name {name!r} has {what} 'To' between two frame names "
            "(expected <From>To<To>, e.g. ProbeToTracker)"
        )
    frm, to = base[: cuts[0]], base[cuts[0] + 2 :]
    for frame in (frm, to):
        if not _FRAME_NAME.match(frame):
            raise InputError(f"transform name {name!r}: bad frame name {frame!r}")
    return frm, to


def join_transform_name(from_frame: str, to_frame: str) -> str:
    """``("Probe", "Tracker")`` -> ``"ProbeToTracker"``."""
    return f"{from_frame}To{to_frame}"


@dataclass(frozen=True, slots=True)
class TransformRecord:
    """One stored edge ``from_frame -> to_frame``.

    Attributes
    ----------
    from_frame, to_frame : str
    matrix : (4, 4) or (N, 4, 4) ndarray of float, mm
        ``p_to = matrix @ p_from``.
    valid : bool or (N,) ndarray of bool
    error : float or None
        PLUS ``Error`` attribute (the calibration's error, in mm for PLUS
        calibrations), kept for round trips.
    date : str or None
        PLUS ``Date`` attribute, verbatim.
    persistent : bool
        Written by :func:`write_coordinate_definitions` (per-frame tracker
        transforms are not).
    """

    from_frame: str
    to_frame: str
    matrix: NDArray[np.float64]
    valid: bool | NDArray[np.bool_]
    error: float | None = None
    date: str | None = None
    persistent: bool = True

    @property
    def name(self) -> str:
        return join_transform_name(self.from_frame, self.to_frame)


class TransformRepository:
    """Transforms between named frames with automatic inverses and path finding.

    Examples
    --------
    >>> from uscal.trackers.se3 import pose_from_rotvec
    >>> repo = TransformRepository()
    >>> _ = repo.set_transform("ProbeToTracker", pose_from_rotvec([0, 0, 0.3], [1, 2, 3]))
    >>> _ = repo.set_transform("ReferenceToTracker", pose_from_rotvec([0.2, 0, 0], [4, 5, 6]))
    >>> probe_to_reference, valid = repo.get_transform("ProbeToReference")
    >>> repo.path("Probe", "Reference")
    ['Probe', 'Tracker', 'Reference']
    """

    def __init__(self) -> None:
        self._edges: dict[tuple[str, str], TransformRecord] = {}
        self._neighbours: dict[str, set[str]] = {}
        self._path_cache: dict[tuple[str, str], list[str]] = {}

    # ---------------------------------------------------------------- content
    def set_transform(
        self,
        name: str,
        matrix: ArrayLike,
        *,
        valid: bool | ArrayLike = True,
        error: float | None = None,
        date: str | None = None,
        persistent: bool = True,
    ) -> TransformRepository:
        """Store ``name`` = ``"AToB"`` (replacing ``AToB`` or ``BToA`` if present).

        Parameters
        ----------
        name : str
            ``<From>To<To>`` (see :func:`split_transform_name`).
        matrix : (4, 4) or (N, 4, 4) array_like of float
            Affine transform(s), ``p_B = matrix @ p_A``; copied.
        valid : bool or (N,) array_like of bool
        error, date, persistent : see :class:`TransformRecord`.

        Returns
        -------
        TransformRepository
            ``self``, so calls chain.

        Raises
        ------
        InputError
            Bad name, shape, non-finite values, a last row other than ``0 0 0 1``.
        TransformCycleError
            ``A`` and ``B`` are already connected through other transforms.
        """
        frm, to = split_transform_name(name)
        return self.set(frm, to, matrix, valid=valid, error=error, date=date, persistent=persistent)

    def set(
        self,
        from_frame: str,
        to_frame: str,
        matrix: ArrayLike,
        *,
        valid: bool | ArrayLike = True,
        error: float | None = None,
        date: str | None = None,
        persistent: bool = True,
    ) -> TransformRepository:
        """Store the transform ``from_frame -> to_frame`` (see :meth:`set_transform`)."""
        if from_frame == to_frame:
            raise InputError(
                f"a transform needs two different frames, got {from_frame}To{to_frame}"
            )
        arr = np.array(matrix, dtype=np.float64)
        if arr.shape != (4, 4) and (arr.ndim != 3 or arr.shape[1:] != (4, 4)):
            raise InputError(
                f"{from_frame}To{to_frame} must have shape (4, 4) or (N, 4, 4), got {arr.shape}"
            )
        valid_arr = np.array(valid, dtype=bool)
        if arr.ndim == 3:
            if valid_arr.ndim == 0:
                valid_arr = np.full(len(arr), bool(valid_arr))
            if valid_arr.shape != (len(arr),):
                raise InputError(
                    f"{from_frame}To{to_frame}: validity must have shape ({len(arr)},), "
                    f"got {valid_arr.shape}"
                )
        elif valid_arr.ndim != 0:
            raise InputError(f"{from_frame}To{to_frame}: a single matrix needs a single validity")
        finite = np.all(np.isfinite(arr), axis=(-2, -1))
        if arr.ndim == 2 and not finite:
            raise InputError(f"{from_frame}To{to_frame} must be finite")
        if arr.ndim == 3 and not finite.all():
            # keep the frame, mark it invalid; never propagate NaN into valid results
            arr[~finite] = np.eye(4)
            valid_arr = valid_arr & finite
        last = arr[..., 3, :]
        if not np.allclose(last, [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise InputError(f"{from_frame}To{to_frame} must have last row 0 0 0 1")
        key = (from_frame, to_frame)
        reverse = (to_frame, from_frame)
        if arr.ndim == 3:
            for other in self._edges.values():
                same_edge = (other.from_frame, other.to_frame) in (key, reverse)
                if other.matrix.ndim == 3 and len(other.matrix) != len(arr) and not same_edge:
                    raise InputError(
                        f"{from_frame}To{to_frame} has {len(arr)} frames but {other.name} has "
                        f"{len(other.matrix)}: per-frame transforms must share their frames"
                    )
        if key not in self._edges and reverse not in self._edges:
            if self._connected(from_frame, to_frame):
                route = " -> ".join(self.path(from_frame, to_frame))
                raise TransformCycleError(
                    f"cannot add {from_frame}To{to_frame}: {from_frame} and {to_frame} are "
                    f"already connected ({route}); adding it would close a cycle"
                )
            self._neighbours.setdefault(from_frame, set()).add(to_frame)
            self._neighbours.setdefault(to_frame, set()).add(from_frame)
            self._path_cache.clear()
        self._edges.pop(reverse, None)
        self._edges[key] = TransformRecord(
            from_frame=from_frame,
            to_frame=to_frame,
            matrix=arr,
            valid=bool(valid_arr) if valid_arr.ndim == 0 else valid_arr,
            error=error,
            date=date,
            persistent=persistent,
        )
        return self

    def remove_transform(self, name: str) -> TransformRepository:
        """Remove the stored edge ``AToB`` (or ``BToA``); KeyError-like if absent."""
        frm, to = split_transform_name(name)
        key = (frm, to) if (frm, to) in self._edges else (to, frm)
        if key not in self._edges:
            raise NoTransformPathError(f"{name} is not stored in the repository")
        del self._edges[key]
        self._neighbours[frm].discard(to)
        self._neighbours[to].discard(frm)
        self._path_cache.clear()
        return self

    # ---------------------------------------------------------------- queries
    @property
    def frames(self) -> tuple[str, ...]:
        """All frame names, sorted."""
        return tuple(sorted(self._neighbours))

    @property
    def records(self) -> tuple[TransformRecord, ...]:
        """The stored edges in insertion order."""
        return tuple(self._edges.values())

    def __iter__(self) -> Iterator[TransformRecord]:
        return iter(self._edges.values())

    def __len__(self) -> int:
        return len(self._edges)

    def __contains__(self, name: object) -> bool:
        if not isinstance(name, str):
            return False
        try:
            frm, to = split_transform_name(name)
        except InputError:
            return False
        return self._connected(frm, to)

    def record(self, name: str) -> TransformRecord:
        """The stored edge ``AToB`` as stored (not inverted), or NoTransformPathError."""
        frm, to = split_transform_name(name)
        rec = self._edges.get((frm, to)) or self._edges.get((to, frm))
        if rec is None:
            raise NoTransformPathError(f"{name} is not stored in the repository")
        return rec

    def _connected(self, a: str, b: str) -> bool:
        if a == b:
            return a in self._neighbours
        try:
            self.path(a, b)
        except NoTransformPathError:
            return False
        return True

    def path(self, from_frame: str, to_frame: str) -> list[str]:
        """Frames on the chain from ``from_frame`` to ``to_frame`` (both included).

        Raises
        ------
        NoTransformPathError
            Unknown frame, or no chain of stored transforms connects the two.
        """
        cached = self._path_cache.get((from_frame, to_frame))
        if cached is not None:
            return list(cached)
        for frame in (from_frame, to_frame):
            if frame not in self._neighbours:
                known = ", ".join(self.frames) or "none"
                raise NoTransformPathError(
                    f"no transform {from_frame}To{to_frame}: frame {frame} is unknown "
                    f"(known frames: {known})"
                )
        previous: dict[str, str | None] = {from_frame: None}
        queue = deque([from_frame])
        while queue:
            frame = queue.popleft()
            if frame == to_frame:
                break
            for nxt in sorted(self._neighbours[frame]):
                if nxt not in previous:
                    previous[nxt] = frame
                    queue.append(nxt)
        if to_frame not in previous:
            raise NoTransformPathError(
                f"no transform {from_frame}To{to_frame}: no chain of known transforms "
                f"connects {from_frame} and {to_frame}"
            )
        route = [to_frame]
        while route[-1] != from_frame:
            step = previous[route[-1]]
            assert step is not None
            route.append(step)
        route.reverse()
        self._path_cache[(from_frame, to_frame)] = route
        return list(route)

    def _edge(self, a: str, b: str) -> tuple[NDArray[np.float64], bool | NDArray[np.bool_]]:
        rec = self._edges.get((a, b))
        if rec is not None:
            return rec.matrix, rec.valid
        rec = self._edges[(b, a)]
        return invert(rec.matrix), rec.valid

    def get_transform(
        self, name: str, to_frame: str | None = None
    ) -> tuple[NDArray[np.float64], bool | NDArray[np.bool_]]:
        """The transform ``AToB`` through the repository and its validity.

        Parameters
        ----------
        name : str
            ``"AToB"``, or the from-frame when ``to_frame`` is given.
        to_frame : str, optional

        Returns
        -------
        matrix : (4, 4) or (N, 4, 4) ndarray of float
            ``p_B = matrix @ p_A``: the product of the stored transforms (or
            their inverses) along the path; (N, 4, 4) when any part is per-frame.
        valid : bool or (N,) ndarray of bool
            True where every part is valid. ``AToA`` is the identity, valid.

        Raises
        ------
        NoTransformPathError
            No chain connects the frames.
        """
        frm, to = (name, to_frame) if to_frame is not None else split_transform_name(name)
        route = self.path(frm, to)
        result: NDArray[np.float64] = np.eye(4)
        valid: bool | NDArray[np.bool_] = True
        # A_to_B = (X_to_B) @ ... @ (A_to_X): multiply edges in order along the route
        for a, b in itertools.pairwise(route):
            edge, edge_valid = self._edge(a, b)
            result = np.matmul(edge, result)
            valid = np.logical_and(valid, edge_valid)
        if np.ndim(valid) == 0:
            valid = bool(valid)
        return result, valid

    def is_valid(self, name: str) -> bool | NDArray[np.bool_]:
        """Validity of ``AToB`` through the repository (see :meth:`get_transform`)."""
        return self.get_transform(name)[1]

    def copy(self) -> TransformRepository:
        """A repository with the same edges (matrices shared, never mutated)."""
        other = TransformRepository()
        for rec in self._edges.values():
            other._edges[(rec.from_frame, rec.to_frame)] = rec
            other._neighbours.setdefault(rec.from_frame, set()).add(rec.to_frame)
            other._neighbours.setdefault(rec.to_frame, set()).add(rec.from_frame)
        return other

    def to_dict(self) -> dict[str, object]:
        """Primitives: ``{"schema": "uscal.transforms/1", "transforms": [...]}`` (static edges)."""
        items = []
        for rec in self._edges.values():
            if rec.matrix.ndim != 2:
                continue
            item: dict[str, object] = {
                "from": rec.from_frame,
                "to": rec.to_frame,
                "matrix": rec.matrix.tolist(),
                "valid": bool(rec.valid),
            }
            if rec.error is not None:
                item["error"] = rec.error
            if rec.date is not None:
                item["date"] = rec.date
            items.append(item)
        return {"schema": "uscal.transforms/1", "transforms": items}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> TransformRepository:
        """Inverse of :meth:`to_dict`."""
        if data.get("schema") != "uscal.transforms/1":
            raise InputError(f"expected schema uscal.transforms/1, got {data.get('schema')!r}")
        repo = cls()
        for item in data.get("transforms", []):  # type: ignore[union-attr]
            repo.set(
                item["from"],
                item["to"],
                item["matrix"],
                valid=item.get("valid", True),
                error=item.get("error"),
                date=item.get("date"),
            )
        return repo


def sequence_repository(
    sequence: TrackedSequence,
    static: TransformRepository | None = None,
    *,
    prefer: str | None = None,
) -> TransformRepository:
    """A repository with ``static``'s edges plus every per-frame transform of ``sequence``.

    Per-frame edges are (N, 4, 4) stacks with their validity, not persistent
    (they are not written to ``CoordinateDefinitions``). A per-frame
    transform replaces a static one of the same frames (with a warning).
    Files often record redundant transforms (``ProbeToTracker``,
    ``ReferenceToTracker`` *and* ``ProbeToReference``): a per-frame
    transform that would close a cycle is left out with a warning, never
    mixed in; ``prefer`` (a transform name) is added first so that a
    transform recorded in the file is used as recorded. A name that is not
    ``<From>To<To>`` is skipped with a warning.

    Parameters
    ----------
    sequence : TrackedSequence
    static : TransformRepository, optional
        Copied, not modified.
    prefer : str, optional
        ``"AToB"`` to add before the others when the sequence records it
        (or its inverse).

    Returns
    -------
    TransformRepository
    """
    repo = static.copy() if static is not None else TransformRepository()
    names = list(sequence.transforms)
    if prefer is not None:
        try:
            frm, to = split_transform_name(prefer)
        except InputError:
            frm = to = ""
        first = [n for n in names if n in (prefer, join_transform_name(to, frm))]
        names = first + [n for n in names if n not in first]
    for tname in names:
        try:
            frm, to = split_transform_name(tname)
        except InputError:
            logger.warning("%s: transform %r is not <From>To<To>; skipped", sequence.source, tname)
            continue
        if static is not None and ((frm, to) in repo._edges or (to, frm) in repo._edges):
            logger.warning("%s: the per-frame transform replaces the static one", tname)
        try:
            repo.set(
                frm,
                to,
                sequence.transforms[tname],
                valid=sequence.transform_valid[tname],
                persistent=False,
            )
        except TransformCycleError as exc:
            logger.warning("%s: %s not used: %s", sequence.source, tname, exc)
    return repo


def frame_transforms(
    sequence: TrackedSequence,
    name: str,
    static: TransformRepository | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per-frame ``AToB`` of a sequence through the repository.

    Parameters
    ----------
    sequence : TrackedSequence
        Its per-frame transforms are added to a copy of ``static``.
    name : str
        ``"AToB"``, e.g. ``"ProbeToReference"`` (= ``inv(ReferenceToTracker) @
        ProbeToTracker``) or ``"ProbeToPhantom"`` with ``PhantomToReference`` in ``static``.
    static : TransformRepository, optional
        Constant transforms (``PhantomToReference``, ``ImageToProbe`` ...) from a
        config; a per-frame transform of the same name in the sequence wins
        over a static one with a warning.

    Returns
    -------
    matrices : (N, 4, 4) ndarray of float
    valid : (N,) ndarray of bool
        True where every transform on the chain is valid in that frame.

    Raises
    ------
    NoTransformPathError
        The frames are not connected by the sequence's and ``static``'s transforms.
    """
    n = sequence.n_frames
    matrices, valid = sequence_repository(sequence, static, prefer=name).get_transform(name)
    matrices = np.broadcast_to(matrices, (n, 4, 4)).copy() if matrices.ndim == 2 else matrices
    valid_arr = np.broadcast_to(np.asarray(valid, dtype=bool), (n,)).copy()
    return matrices, valid_arr
