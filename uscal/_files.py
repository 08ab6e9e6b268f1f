"""Output files that appear whole or not at all.

Every file uscal writes goes through :func:`atomic_output`: the content is
written to a temporary file in the same folder and renamed over the target only
when writing succeeded, so an error never leaves a half-written result behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from uscal._errors import InputError


def _publish(tmp: str, target: Path) -> None:
    """Give ``tmp`` the permissions of a normally created file, then rename it to ``target``.

    ``mkstemp`` creates files with mode 0600; results are meant to be shared.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, target)


def output_folder(path: str | os.PathLike[str]) -> Path:
    """Create the output folder ``path`` (and its parents) if missing; return it.

    Raises
    ------
    InputError
        ``path`` is a file, or the folder cannot be created (a file in the way,
        no permission); the message starts with the path.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create the folder ({exc.strerror or exc})") from None
    return folder


def _temporary_next_to(target: Path, *, prefix: str, suffix: str) -> tuple[int, str]:
    """Create the target's folder and a temporary file in it.

    Raises
    ------
    InputError
        The folder cannot be created or written to (a file in the way, no
        permission): a bad output path, reported as ``<target>: cannot write ...``.
    """
    output_folder(target.parent)
    try:
        return tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=target.parent)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(f"{target}: cannot write here ({reason})") from None


@contextmanager
def atomic_output(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; rename it to ``path`` on success.

    Parameters
    ----------
    path : target file; its folder is created if missing.
    mode : ``"w"`` (text, UTF-8) or ``"wb"`` (binary).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    fd, tmp = _temporary_next_to(target, prefix=f".{target.name}.", suffix=".tmp")
    try:
        kwargs = {"encoding": "utf-8", "newline": ""} if mode == "w" else {}
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
        _publish(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` for writers that need a file name.

    The temporary file is renamed to ``path`` when the block succeeds and
    removed when it fails (for libraries such as cadquery or trimesh that
    write to a name themselves). The suffix of ``path`` is kept.
    """
    target = Path(path)
    suffix = "".join(target.suffixes) or ".tmp"
    fd, tmp = _temporary_next_to(target, prefix=f".{target.stem}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        _publish(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as indented JSON, atomically (see :func:`atomic_output`)."""
    with atomic_output(path) as handle:
        json.dump(data, handle, indent=2, allow_nan=False)
        handle.write("\n")
