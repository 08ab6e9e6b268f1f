"""Tracker exports (CSV / TSV tables) as tracker-only :class:`TrackedSequence` objects.

A tracker export has one row per sample: a time column, a position (mm) and a
rotation, either as a quaternion or as three Euler angles. Columns are mapped
by name (exact, else ignoring case and surrounding spaces). The rotation
parameterisation is never guessed:

* quaternions: the four column names are given in the order named by
  ``quaternion_order`` (``"wxyz"``: scalar first, as NDI exports ``Q0 Qx Qy Qz``;
  ``"xyzw"``: scalar last);
* Euler angles: the three columns are the angles about x, y and z
  (``alpha = Rx``, ``beta = Ry``, ``gamma = Rz``) and ``euler_convention``
  names how they compose: ``"rz_ry_rx"`` is ``Rz(gamma) Ry(beta) Rx(alpha)``
  (seed thesis eq. 4.1), ``"rx_ry_rz"`` is ``Rx(alpha) Ry(beta) Rz(gamma)``
  (the ``transl * trotx * troty * trotz`` of the seed thesis's appendix code).

A missing or non-numeric value in a pose column marks that sample invalid; a
row without a usable time is dropped (and counted in ``notes``). Other columns
are kept verbatim as per-frame fields.
"""

from __future__ import annotations

import csv
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError, SequenceFormatError
from uscal._options import with_fields
from uscal._readers import check_regular_file
from uscal._validation import check_choice
from uscal.trackers.formats import table_suffixes
from uscal.trackers.repository import split_transform_name
from uscal.trackers.se3 import (
    EULER_CONVENTIONS,
    QUATERNION_ORDERS,
    pose_from_euler,
    pose_from_quaternion,
    project_rigid,
)
from uscal.trackers.sequence import TrackedSequence

__all__ = ["TRACKER_TABLE_SUFFIXES", "TrackerTableOptions", "read_tracker_csv"]

logger = logging.getLogger(__name__)

TRACKER_TABLE_SUFFIXES = table_suffixes()
"""File name endings read as tracker tables."""


def _resolve(columns: Sequence[str], wanted: str, path: str, role: str) -> str:
    if wanted in columns:
        return wanted
    folded = {c.strip().lower(): c for c in columns}
    key = wanted.strip().lower()
    if key in folded:
        return folded[key]
    raise SequenceFormatError(
        f"{path}: no {role} column {wanted!r}; columns are: {', '.join(map(str, columns))}"
    )


@dataclass(frozen=True, slots=True)
class TrackerTableOptions:
    """How :func:`read_tracker_csv` reads a tracker table: its columns and units.

    Attributes
    ----------
    name : str
        PLUS name of the transform the rows hold, ``<From>To<To>``
        (e.g. ``"ProbeToTracker"``, or ``"ProbeToReference"`` for a tracker
        that reports the probe relative to a reference body).
    time_column : str or None
        Column of sample times (in s after ``time_scale``). None: times are
        ``row / frame_rate_hz``.
    frame_rate_hz : float, optional
        Sample rate when there is no time column.
    position_columns : 3 str
        Columns of x, y, z in mm.
    quaternion_columns : 4 str, optional
        Quaternion columns, listed in ``quaternion_order``.
    quaternion_order : {"wxyz", "xyzw"}
        Required with ``quaternion_columns``.
    euler_columns : 3 str, optional
        Columns of the angles about x, y and z, in this order.
    euler_convention : {"rz_ry_rx", "rx_ry_rz"}
        Required with ``euler_columns`` (no default).
    angle_unit : {"deg", "rad"}
        Unit of the Euler angle columns.
    time_scale : float
        Factor to seconds (1e-3 for a millisecond column).
    sep : str, optional
        Column delimiter.

    Raises
    ------
    InputError
        Neither or both of quaternion and Euler columns, a missing order or
        convention, a bad name (checked when the options are made).
    """

    name: str = "ProbeToTracker"
    time_column: str | None = "timestamp"
    frame_rate_hz: float | None = None
    position_columns: Sequence[str] = ("x", "y", "z")
    quaternion_columns: Sequence[str] | None = None
    quaternion_order: str | None = None
    euler_columns: Sequence[str] | None = None
    euler_convention: str | None = None
    angle_unit: str = "deg"
    time_scale: float = 1.0
    sep: str | None = None

    def __post_init__(self) -> None:
        split_transform_name(self.name)
        if (self.quaternion_columns is None) == (self.euler_columns is None):
            raise InputError(
                "give either quaternion_columns (with quaternion_order) or euler_columns "
                "(with euler_convention)"
            )
        if self.quaternion_columns is not None:
            if self.quaternion_order is None:
                raise InputError(
                    f"quaternion_order is required with quaternion columns: one of "
                    f"{', '.join(QUATERNION_ORDERS)}"
                )
            check_choice(self.quaternion_order, QUATERNION_ORDERS, "quaternion order")
            if len(self.quaternion_columns) != 4:
                raise InputError(
                    f"quaternion_columns must name 4 columns, got {len(self.quaternion_columns)}"
                )
        if self.euler_columns is not None:
            if self.euler_convention is None:
                choices = "; ".join(f"{k}: {v[1]}" for k, v in EULER_CONVENTIONS.items())
                raise InputError(f"euler_convention is required with Euler columns ({choices})")
            check_choice(self.euler_convention, tuple(EULER_CONVENTIONS), "Euler convention")
            check_choice(self.angle_unit, ("deg", "rad"), "angle unit")
            if len(self.euler_columns) != 3:
                raise InputError(
                    f"euler_columns must name 3 columns, got {len(self.euler_columns)}"
                )
        if len(self.position_columns) != 3:
            raise InputError(
                f"position_columns must name 3 columns, got {len(self.position_columns)}"
            )
        if self.time_column is None and not (self.frame_rate_hz and self.frame_rate_hz > 0):
            raise InputError("without a time column, give frame_rate_hz > 0")

    @property
    def rotation_columns(self) -> Sequence[str]:
        """The quaternion or the Euler angle columns."""
        return self.quaternion_columns if self.quaternion_columns is not None else (
            self.euler_columns  # type: ignore[return-value]
        )


def read_tracker_csv(
    path: str | os.PathLike[str],
    options: TrackerTableOptions | None = None,
    **fields: Any,
) -> TrackedSequence:
    """Read a tracker CSV/TSV export into a tracker-only sequence.

    Parameters
    ----------
    path : str or path-like
        A delimited text table with a header row. ``.tsv``/``.tab`` are read
        tab-separated; otherwise the delimiter is detected (comma, semicolon,
        tab) unless ``sep`` is given.
    options : TrackerTableOptions, optional
        The columns (the transform's ``name``, time, position, rotation) and units.
    **fields
        Fields of :class:`TrackerTableOptions` that replace those of ``options``.

    Returns
    -------
    TrackedSequence
        No images; ``timestamps_s`` (N,); ``transforms[name]`` (N, 4, 4) in mm
        with ``transform_valid[name]`` False where a value was missing or
        non-numeric, a quaternion was zero or the rotation failed the checks;
        other columns in ``frame_fields``; what was dropped in ``notes``.

    Raises
    ------
    InputError
        Neither or both of quaternion and Euler columns, a missing order or
        convention, a bad name.
    SequenceFormatError
        Unreadable file, a named column that is absent, no rows.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "probe.csv"
    >>> _ = path.write_text("t,x,y,z,Rx,Ry,Rz\\n0.0,10,20,30,0,0,90\\n0.1,11,20,30,0,0,90\\n")
    >>> columns = TrackerTableOptions(name="ProbeToReference", time_column="t",
    ...     euler_columns=("Rx", "Ry", "Rz"), euler_convention="rz_ry_rx")
    >>> seq = read_tracker_csv(path, columns)
    >>> seq.timestamps_s, seq.transforms["ProbeToReference"][1].round(6)
    (array([0. , 0.1]), array([[ 0., -1.,  0., 11.],
           [ 1.,  0.,  0., 20.],
           [ 0.,  0.,  1., 30.],
           [ 0.,  0.,  0.,  1.]]))
    """
    opts = with_fields(options, TrackerTableOptions, fields)
    source = str(path)
    table = _read_table(source, opts.sep)
    cols = list(table.columns)
    pos_cols = [_resolve(cols, c, source, "position") for c in opts.position_columns]
    rot_cols = [_resolve(cols, c, source, "rotation") for c in opts.rotation_columns]
    time_column = opts.time_column
    time_col = _resolve(cols, time_column, source, "time") if time_column is not None else None
    notes: list[str] = []
    table, times = _timed_rows(table, time_col, opts, source, notes)
    poses, ok, defect = _poses(_numeric(table, pos_cols), _numeric(table, rot_cols), opts, notes)
    used = set(pos_cols) | set(rot_cols) | ({time_col} if time_col else set())
    frame_fields = {
        str(c): tuple(table[c].astype(str).tolist()) for c in table.columns if c not in used
    }
    for note in notes:
        logger.info("%s: %s", source, note)
    rotation_text = (
        f"quaternion {opts.quaternion_order} from {', '.join(rot_cols)}"
        if opts.quaternion_columns is not None
        else f"Euler {opts.euler_convention} ({opts.angle_unit}) from {', '.join(rot_cols)}"
    )
    name = opts.name
    return TrackedSequence(
        timestamps_s=times,
        images=None,
        transforms={name: poses},
        transform_valid={name: ok},
        rotation_defects={name: defect},
        frame_fields=frame_fields,
        header_fields={"TrackerExportRotation": rotation_text},
        notes=tuple(notes),
        source=source,
    )


def _read_table(source: str, sep: str | None) -> Any:
    """The table (pandas DataFrame of str, stripped column names, >= 1 row)."""
    import pandas as pd

    suffix = Path(source).suffix.lower()
    delimiter = sep if sep is not None else ("\t" if suffix in (".tsv", ".tab") else None)
    check_regular_file(source, error=SequenceFormatError)  # a FIFO or /dev/zero never ends
    try:
        table = pd.read_csv(
            source,
            sep=delimiter,
            engine="python" if delimiter is None else "c",
            dtype=str,
            keep_default_na=False,
            skipinitialspace=True,
        )
    except FileNotFoundError:
        raise SequenceFormatError(f"{source}: file not found") from None
    except OSError as exc:
        raise SequenceFormatError(f"{source}: cannot open: {exc.strerror or exc}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, csv.Error) as exc:
        raise SequenceFormatError(f"{source}: not a readable table ({exc})") from None
    table.columns = [str(c).strip() for c in table.columns]
    if len(table) == 0:
        raise SequenceFormatError(f"{source}: the table has no rows")
    return table


def _numeric(table: Any, columns: list[str]) -> np.ndarray:
    """The columns as floats (NaN where a value is not a number)."""
    import pandas as pd

    return table[columns].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=np.float64)


def _timed_rows(
    table: Any, time_col: str | None, options: TrackerTableOptions, source: str, notes: list[str]
) -> tuple[Any, NDArray[np.float64]]:
    """The rows with a numeric time, and their times (s)."""
    if time_col is not None:
        times = _numeric(table, [time_col])[:, 0] * options.time_scale
    else:
        times = np.arange(len(table), dtype=np.float64) / float(options.frame_rate_hz)  # type: ignore[arg-type]
    keep = np.isfinite(times)
    if not keep.all():
        notes.append(f"{int(np.sum(~keep))} rows without a numeric time dropped")
    if not keep.any():
        raise SequenceFormatError(f"{source}: no row has a numeric time in column {time_col!r}")
    return table[keep].reset_index(drop=True), times[keep]


def _poses(
    positions: NDArray[np.float64],
    rotations: NDArray[np.float64],
    options: TrackerTableOptions,
    notes: list[str],
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Rigid poses (N, 4, 4), their validity and rotation defects (as read) of the rows."""
    name = options.name
    ok = np.all(np.isfinite(positions), axis=1) & np.all(np.isfinite(rotations), axis=1)
    n = len(positions)
    poses = np.tile(np.eye(4), (n, 1, 1))
    if options.quaternion_columns is not None:
        with np.errstate(over="ignore"):  # a 1e300 component overflows: invalid below
            norms = np.linalg.norm(np.where(np.isfinite(rotations), rotations, 0.0), axis=1)
        zero = ok & ((norms < 1e-9) | ~np.isfinite(norms))
        if zero.any():
            notes.append(
                f"{name}: {int(zero.sum())} samples with a zero or overflowing quaternion "
                "marked invalid"
            )
        ok &= ~zero
        if ok.any():
            poses[ok] = pose_from_quaternion(
                rotations[ok], positions[ok], order=options.quaternion_order  # type: ignore[arg-type]
            )
    elif ok.any():
        angles = rotations[ok] if options.angle_unit == "rad" else np.deg2rad(rotations[ok])
        poses[ok] = pose_from_euler(angles, positions[ok], convention=options.euler_convention)  # type: ignore[arg-type]
    missing = int(
        np.sum(~np.all(np.isfinite(positions), axis=1) | ~np.all(np.isfinite(rotations), axis=1))
    )
    if missing:
        notes.append(
            f"{name}: {missing} samples with a missing or non-numeric value marked invalid"
        )
    poses, defect, rigid_ok, reasons = project_rigid(poses)
    bad = np.flatnonzero(ok & ~rigid_ok)
    if len(bad):
        notes.append(
            f"{name}: {len(bad)} samples marked invalid: frame {bad[0]}: {reasons[bad[0]]}"
        )
    return poses, ok & rigid_ok, defect
