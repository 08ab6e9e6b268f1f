"""Read and write PLUS sequence files: ``.igs.mha``, ``.mhd`` + ``.raw``/``.zraw``, ``.igs.nrrd``.

PLUS stores a tracked recording as a MetaIO or NRRD image (``DimSize = W H N``
/ ``sizes: W H N``) whose header carries per-frame fields
``Seq_Frame<NNNN>_<name>``: ``<A>To<B>Transform`` (16 numbers, row major),
``<A>To<B>TransformStatus`` (``OK``/``INVALID``), ``Timestamp``,
``ImageStatus`` (NRRD: ``Status``) and any others, which are kept verbatim.

Reading
    * pixels are decoded once, straight into the final ``(N, H, W)`` uint8 array
      (zlib/gzip streams are inflated chunk by chunk into it);
    * an ``UltrasoundImageOrientation`` other than MF/MFA (MFA is the same 2D
      layout) is flipped to MF in place and recorded in ``notes``;
    * tracker-only files in the three forms PLUS writes are recognised:
      ``DimSize = 0 0 N`` with ``MET_OTHER`` and no pixel bytes, ``0 0 N`` with
      ``MET_UCHAR`` followed by stray bytes, and ``1 1 N`` (or ``1 1 1 N``)
      dummy images whose ``ImageStatus`` is never OK; a void element type
      (``MET_OTHER``) has no pixel bytes whatever the sizes; ``images`` is then
      None. Bytes after the pixel data are ignored and recorded; missing bytes
      are an error (checked before the pixel array is allocated);
    * 2D frames written with a z size of 1 (``NDims = 4``, ``DimSize = W H 1 N``)
      are read as 2D; RGB(A) frames are converted to grey (BT.601 luma) with a
      warning;
    * every transform's rotation is checked (finite, last row ``0 0 0 1``,
      orthonormal and det +1): real trackers write rotations orthonormal only
      to about 5e-4, so a rounding defect (up to 1e-2) is projected to the
      nearest rotation, which every computation uses, and the largest defect
      per tool is recorded; a gross defect (a scale, shear or reflection) or a
      non-finite value marks the frame invalid with its reason. The matrices
      as read are kept (``TrackedSequence.raw_transforms``) and written back
      unchanged, so a round trip stays lossless.

Writing
    Transforms and timestamps are written with the shortest decimal text that
    reads back to the same double (at most 17 significant digits), so a
    round trip is lossless; pixels are written bit-exact, compressed
    (zlib / gzip) unless ``compress=False``; images are written as MF.

All errors are :class:`uscal._errors.SequenceFormatError` with a message that
starts with the file name.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from uscal.trackers._frames import FrameCallback
from uscal.trackers._reading import PIXELS_NOT_KEPT, read_plus
from uscal.trackers._writing import (
    format_number,
    write_mha_sequence,
    write_mhd_sequence,
    write_nrrd_sequence,
    write_sequence,
)
from uscal.trackers.formats import sequence_format, sequence_suffixes
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "SEQUENCE_SUFFIXES",
    "format_number",
    "read_sequence",
    "sequence_kind",
    "write_sequence",
]

logger = logging.getLogger(__name__)

SEQUENCE_SUFFIXES = sequence_suffixes()
"""File name endings :func:`read_sequence` and :func:`write_sequence` understand."""

_WRITERS = (write_mha_sequence, write_mhd_sequence, write_nrrd_sequence)
"""Named by :data:`uscal.trackers.formats.SEQUENCE_FORMATS` as ``uscal.trackers.io:...``."""


# --------------------------------------------------------------------------- kinds


def sequence_kind(path: str | os.PathLike[str]) -> str:
    """The format of a sequence file from its name: ``"mha"``, ``"mhd"`` or ``"nrrd"``
    (the ``kind`` of its :data:`uscal.trackers.formats.SEQUENCE_FORMATS` entry).

    Raises
    ------
    SequenceFormatError
        The name does not end with one of :data:`SEQUENCE_SUFFIXES`.
    """
    return sequence_format(path).kind


# --------------------------------------------------------------------------- reading


def read_sequence(
    path: str | os.PathLike[str],
    *,
    allow_external_data: bool = False,
    on_frame: FrameCallback | None = None,
    keep_images: bool = True,
) -> TrackedSequence:
    """Read a PLUS sequence file into a :class:`TrackedSequence`.

    Parameters
    ----------
    path : str or path-like
        ``.igs.mha``/``.mha`` (header and data in one file), ``.mhd`` (data in
        the ``ElementDataFile`` next to it, ``.raw`` or ``.zraw``) or
        ``.igs.nrrd``/``.nrrd`` (``encoding: gz`` or ``raw``; ``data file:``
        for detached data).
    allow_external_data : bool
        Read a detached data file (``ElementDataFile``, NRRD ``data file:``)
        outside the header's folder. By default such a header is refused:
        captures are shared between sites, and a header naming ``/etc/passwd``
        must not make uscal read it.
    on_frame : callable, optional
        ``on_frame(index, image)`` is called with each frame, an MF grey
        ``(H, W)`` uint8 image, as soon as it is decoded (the pixels are
        inflated frame by frame), in frame order: work on the frames can start
        while the rest is being read. The image must be treated as read-only;
        with ``keep_images=False`` it is a new array the callee may keep.
    keep_images : bool
        False: no frame is kept (``images`` is None, ``image_valid`` the
        frames' status as with images): the pixels are never all in memory,
        for a capture processed frame by frame through ``on_frame``.

    Returns
    -------
    TrackedSequence
        Images ``(N, H, W)`` uint8 in MF orientation (None for a tracker-only
        file), timestamps (s), every ``<A>To<B>Transform`` as ``(N, 4, 4)`` mm
        with per-frame validity (status OK and the rotation checks passed),
        the other per-frame and global fields verbatim, and ``notes`` saying
        what was converted, ignored or marked invalid.

    Raises
    ------
    SequenceFormatError
        Missing or unreadable file, malformed header, missing
        ``ElementDataFile``, unknown or unsupported element type, header sizes
        or compression that do not match the bytes that follow, truncated
        data, malformed transform matrices or timestamps. The message starts
        with the file name.

    Examples
    --------
    The real PLUS capture shared beside the repository (``$USCAL_SHARED``):

    >>> import os
    >>> plus = Path(os.environ.get("USCAL_SHARED", "../shared")) / "data" / "plus"
    >>> seq = read_sequence(plus / "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha")
    >>> seq.images.shape, seq.transform_names
    ((190, 616, 820), ('ProbeToTracker', 'ReferenceToTracker', 'StylusToTracker'))
    """
    fmt = sequence_format(path)
    reader = fmt.load_reader()
    if on_frame is None and keep_images:  # the form every registered reader takes
        return reader(Path(path), allow_external_data=allow_external_data)
    if not fmt.streams:
        whole = reader(Path(path), allow_external_data=allow_external_data)
        return _hand_on(whole, on_frame, keep_images)
    return reader(
        Path(path),
        allow_external_data=allow_external_data,
        on_frame=on_frame,
        keep_images=keep_images,
    )


def _hand_on(
    sequence: TrackedSequence, on_frame: FrameCallback | None, keep_images: bool
) -> TrackedSequence:
    """``on_frame`` and ``keep_images`` for a reader that reads the whole file at once."""
    import dataclasses

    if sequence.images is None:
        return sequence
    if on_frame is not None:
        for index, frame in enumerate(sequence.images):
            on_frame(index, frame if keep_images else frame.copy())
    if keep_images:
        return sequence
    return dataclasses.replace(sequence, images=None, notes=(*sequence.notes, PIXELS_NOT_KEPT))


def read_metaio_sequence(
    path: Path,
    *,
    allow_external_data: bool = False,
    on_frame: FrameCallback | None = None,
    keep_images: bool = True,
) -> TrackedSequence:
    """:func:`read_sequence` of a MetaIO file (``.mha``, or ``.mhd`` + its data file)."""
    return read_plus(
        path,
        allow_external_data=allow_external_data,
        nrrd=False,
        on_frame=on_frame,
        keep_images=keep_images,
    )


def read_nrrd_sequence(
    path: Path,
    *,
    allow_external_data: bool = False,
    on_frame: FrameCallback | None = None,
    keep_images: bool = True,
) -> TrackedSequence:
    """:func:`read_sequence` of an NRRD file (``.nrrd``, or ``.nhdr`` + its data file)."""
    return read_plus(
        path,
        allow_external_data=allow_external_data,
        nrrd=True,
        on_frame=on_frame,
        keep_images=keep_images,
    )
