"""Output files of a run: committed together, after the work, or not at all.

The rule (README, "Errors"): what existed before a failed run is byte-identical
afterwards, no new file remains, and an output never replaces an input.

The mechanism is an **output transaction**, :class:`OutputSet`, opened with
:func:`outputs`:

1. *Declare.* A command names its inputs, its output files and its output
   folders (reports) before any work. Each output is checked at once: not one of
   the inputs (same resolved path, or the same file through a link), not an
   existing folder where a file is expected, not a file where a folder is
   expected, not given twice, and its folder can be written (a temporary file is
   created there and kept for the output). Missing parent folders are created
   and remembered.
2. *Stage.* Every writer of the library goes through :func:`atomic_output`,
   :func:`atomic_path`, :func:`write_json` or :func:`output_folder`. Inside a
   transaction these write a file's content to its temporary file next to the
   target, and a folder's files into a temporary folder next to it
   (``output_folder`` returns that temporary folder, so a writer may read back
   or test what it wrote). A path nobody declared is declared when first
   written, with the same checks.
3. *Commit* when the block ends without an exception: the temporary files are
   renamed over their targets and each staged folder is renamed into place (or,
   when the folder existed, its files are moved in). A failing rename undoes the
   renames done so far (replaced files are restored from hard links).
   *Abort* on any exception (``KeyboardInterrupt`` too): only this run's
   temporary files and the folders it created are removed; no file that existed
   before is touched.

Transactions nest: an inner :func:`outputs` (or a function decorated with
:func:`all_or_nothing`) joins the active one, so a library writer that writes
several files is all-or-nothing on its own and, inside a command, commits with
the command's other outputs. The active transaction is held in a
:class:`contextvars.ContextVar` rather than passed down, so that the writers
deep in the library (report figures, sequence writers) keep their signatures.

Adopting it in a command (``uscal/_commands/<name>.py``)::

    from uscal._files import Paths

    def paths(args: argparse.Namespace) -> Paths:
        return Paths(inputs=(args.capture, args.config), files=(args.output,),
                     folders=(args.report,))

    parser.set_defaults(run=run, paths=paths)

:func:`uscal.cli.main` opens the transaction around ``run`` with these
declarations (``None`` entries are skipped). ``run`` writes through the
functions above and prints paths with :func:`final_path` (a staged folder's
files live in its temporary folder until the commit).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import IO, Any, TypeVar

from uscal._errors import InputError

__all__ = [
    "OutputSet",
    "Paths",
    "all_or_nothing",
    "atomic_output",
    "atomic_path",
    "final_path",
    "json_text",
    "output_folder",
    "outputs",
    "write_json",
]

PathLike = str | os.PathLike[str]
F = TypeVar("F", bound=Callable[..., Any])

_ACTIVE: ContextVar[OutputSet | None] = ContextVar("uscal_output_set", default=None)


@dataclasses.dataclass(frozen=True, slots=True)
class Paths:
    """What a command reads and writes, declared before its work (``None`` = not given)."""

    inputs: tuple[PathLike | None, ...] = ()
    files: tuple[PathLike | None, ...] = ()
    folders: tuple[PathLike | None, ...] = ()


@dataclasses.dataclass(slots=True)
class _File:
    target: Path
    temp: Path
    written: bool = False


@dataclasses.dataclass(frozen=True, slots=True)
class _Folder:
    target: Path
    staging: Path


def _key(path: PathLike) -> str:
    """The resolved absolute path (links followed), the identity of a target."""
    return os.path.realpath(os.fspath(path))


def _under(key: str, folder_key: str) -> bool:
    return key.startswith(folder_key.rstrip(os.sep) + os.sep)


def _same_file(a: Path, b: Path) -> bool:
    if _key(a) == _key(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _shareable(path: Path, *, folder: bool = False) -> None:
    """Give a temporary file (0600) or folder (0700) the mode of a normally created one."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if folder else 0o666) & ~umask)


class OutputSet:
    """The outputs of one run, staged until :meth:`commit` (see the module docstring)."""

    def __init__(self) -> None:
        self._inputs: list[Path] = []
        self._files: dict[str, _File] = {}
        self._folders: dict[str, _Folder] = {}
        self._created: list[Path] = []  # folders this run made, in creation order

    # -- declaration -------------------------------------------------------------

    def declare(
        self,
        inputs: Iterable[PathLike | None] = (),
        files: Iterable[PathLike | None] = (),
        folders: Iterable[PathLike | None] = (),
    ) -> None:
        """Declare inputs and outputs; InputError on the first output that cannot be."""
        ins = [Path(p) for p in inputs if p is not None]
        outs = [(Path(p), False) for p in files if p is not None]
        outs += [(Path(p), True) for p in folders if p is not None]
        for path in ins:
            self.add_input(path)
        seen: set[str] = set()
        for path, _ in outs:
            if _key(path) in seen:
                raise InputError(f"{path}: given for two outputs; give each output its own path")
            seen.add(_key(path))
        for path, _ in outs:  # the worst mistake first: an output that is an input
            self._check_output(path)
        for path, is_folder in outs:
            if is_folder:
                self.add_folder(path)
            else:
                self.add_file(path)

    def add_input(self, path: PathLike) -> None:
        """Declare an input: no output of this run may be the same file."""
        given = Path(path)
        for output in [f.target for f in self._files.values()]:
            self._refuse_input(output, given)
        self._inputs.append(given)

    def _refuse_input(self, output: Path, input_path: Path) -> None:
        if _same_file(output, input_path):
            raise InputError(
                f"{output}: is also an input of this command ({input_path}); an output "
                "never replaces an input: give another output path"
            )

    def _check_output(self, path: Path) -> None:
        for given in self._inputs:
            self._refuse_input(path, given)

    def _make_parents(self, folder: Path, target: Path, what: str) -> None:
        """Create ``folder`` and its missing parents, remembering each one created."""
        missing: list[Path] = []
        probe = folder
        while not probe.exists():
            if probe.is_symlink():  # a dangling link: mkdir would fail on it
                raise InputError(f"{target}: {what}: {probe} is a broken link")
            missing.append(probe)
            if probe.parent == probe:
                break
            probe = probe.parent
        if probe.exists() and not probe.is_dir():
            raise InputError(f"{target}: {what}: {probe}: exists and is not a folder")
        for created in reversed(missing):
            try:
                created.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                raise InputError(f"{target}: {what} ({_reason(exc)})") from None
            self._created.append(created)

    def add_file(self, path: PathLike) -> Path:
        """Declare an output file; create its temporary file next to it (idempotent)."""
        target = Path(path)
        key = _key(target)
        if key in self._files:
            return self._files[key].target
        if key in self._folders:
            raise InputError(f"{target}: given as an output folder and as an output file")
        if target.is_dir():
            raise InputError(f"{target}: is a folder; give a file name for this output")
        if target.exists() and not target.is_file():
            # a device or pipe (/dev/null, /dev/stdout) would be replaced by the rename
            raise InputError(f"{target}: is not a regular file; give a file name for this output")
        self._check_output(target)
        self._make_parents(target.parent, target, "cannot write here")
        suffix = "".join(target.suffixes) or ".tmp"
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
        except OSError as exc:
            raise InputError(f"{target}: cannot write here ({_reason(exc)})") from None
        os.close(fd)
        self._files[key] = _File(target, Path(tmp))
        return target

    def add_folder(self, path: PathLike) -> Path:
        """Declare an output folder; create its staging folder next to it (idempotent)."""
        target = Path(path)
        key = _key(target)
        if key in self._folders:
            return self._folders[key].staging
        if key in self._files:
            raise InputError(f"{target}: given as an output file and as an output folder")
        if target.exists() and not target.is_dir():
            raise InputError(f"{target}: exists and is not a folder")
        self._check_output(target)
        if target.is_dir() and not os.access(target, os.W_OK | os.X_OK):
            raise InputError(f"{target}: cannot write into this folder (permission denied)")
        self._make_parents(target.parent, target, "cannot create the folder")
        try:
            staging = tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        except OSError as exc:
            raise InputError(f"{target}: cannot create the folder ({_reason(exc)})") from None
        self._folders[key] = _Folder(target, Path(staging))
        return Path(staging)

    # -- staging -----------------------------------------------------------------

    def _staging_of(self, key: str) -> tuple[Path, str] | None:
        """(staging folder, relative path) when ``key`` is in or under a staged folder."""
        for folder_key, folder in self._folders.items():
            staging_key = _key(folder.staging)
            for base, root in ((staging_key, folder.staging), (folder_key, folder.staging)):
                if key == base:
                    return root, ""
                if _under(key, base):
                    return root, os.path.relpath(key, base)
        return None

    def folder(self, path: PathLike) -> Path:
        """Where a writer puts the files of output folder ``path`` (its staging folder)."""
        key = _key(path)
        found = self._staging_of(key)
        if found is None:
            return self.add_folder(path)
        root, rel = found
        inside = root / rel if rel else root
        inside.mkdir(parents=True, exist_ok=True)  # within this run's staging folder
        return inside

    @contextmanager
    def temp_path(self, path: PathLike) -> Iterator[Path]:
        """A temporary path that becomes ``path`` (at the commit, or in a staging folder)."""
        key = _key(path)
        found = self._staging_of(key)
        if found is not None or any(_key(f.temp) == key for f in self._files.values()):
            # this run's own staging: a writer handed a staged name writes it at once
            root, rel = found if found is not None else (Path(path), "")
            with _direct_path(root / rel if rel else root) as tmp:
                yield tmp
            return
        entry = self._files[_key(self.add_file(path))]
        entry.written = False
        yield entry.temp
        entry.written = True

    # -- the end -----------------------------------------------------------------

    def final(self, path: PathLike) -> Path:
        """``path`` as it is named after the commit (a staged folder's file -> its target)."""
        key = _key(path)
        for folder in self._folders.values():
            staging_key = _key(folder.staging)
            if key == staging_key:
                return folder.target
            if _under(key, staging_key):
                return folder.target / os.path.relpath(key, staging_key)
        return Path(path)

    def _moves(self) -> list[tuple[Path, Path, bool]]:
        """(source, target, is_folder) renames of the commit, checked before any is done."""
        moves: list[tuple[Path, Path, bool]] = []
        for entry in self._files.values():
            if entry.written:
                moves.append((entry.temp, entry.target, False))
        for folder in self._folders.values():
            if not folder.target.exists():
                moves.append((folder.staging, folder.target, True))
                continue
            if not folder.target.is_dir():
                raise InputError(f"{folder.target}: exists and is not a folder")
            for root, _, names in os.walk(folder.staging):
                for name in sorted(names):
                    source = Path(root) / name
                    rel = source.relative_to(folder.staging)
                    moves.append((source, folder.target / rel, False))
        for _, target, is_folder in moves:
            if not is_folder and target.is_dir():
                raise InputError(f"{target}: is a folder; give a file name for this output")
            self._check_output(target)
        return moves

    def commit(self) -> None:
        """Rename every staged output into place; undo the renames done if one fails."""
        moves = self._moves()
        done: list[tuple[Path, Path | None, bool]] = []  # (target, backup, is_folder)
        try:
            for source, target, is_folder in moves:
                _shareable(source, folder=is_folder)
                if is_folder:
                    os.rename(source, target)
                    done.append((target, None, True))
                    continue
                self._make_parents(target.parent, target, "cannot write here")
                backup = _backup(target)
                try:
                    os.replace(source, target)
                except BaseException:
                    if backup is not None:
                        backup.unlink(missing_ok=True)
                    raise
                done.append((target, backup, False))
        except BaseException as exc:
            for target, backup, is_folder in reversed(done):
                _undo(target, backup, is_folder)
            if isinstance(exc, OSError):
                raise InputError(f"cannot move the outputs into place ({_reason(exc)})") from None
            raise
        for _, backup, _ in done:
            if backup is not None:
                backup.unlink(missing_ok=True)
        self._finish()

    def abort(self) -> None:
        """Remove this run's temporary files and staging folders and the folders it created."""
        for entry in self._files.values():
            entry.temp.unlink(missing_ok=True)
        self._finish()
        for folder in reversed(self._created):
            try:
                folder.rmdir()  # only if empty: never remove what someone else put there
            except OSError:
                pass

    def _finish(self) -> None:
        for entry in self._files.values():
            entry.temp.unlink(missing_ok=True)
        for folder in self._folders.values():
            if folder.staging.exists():
                shutil.rmtree(folder.staging, ignore_errors=True)


def _backup(target: Path) -> Path | None:
    """A hard link to the file ``target`` replaces, to restore it if the commit fails."""
    if not target.is_file():
        return None
    backup = target.with_name(f".{target.name}.{os.getpid()}.uscal-backup")
    try:
        backup.unlink(missing_ok=True)
        os.link(target, backup)
    except OSError:
        return None  # a file system without hard links: no undo for this file
    return backup


def _undo(target: Path, backup: Path | None, is_folder: bool) -> None:
    try:
        if is_folder:
            shutil.rmtree(target, ignore_errors=True)
        elif backup is not None:
            os.replace(backup, target)
        else:
            target.unlink(missing_ok=True)
    except OSError:
        pass


@contextmanager
def _direct_path(target: Path) -> Iterator[Path]:
    """Temporary path renamed to ``target`` at once (inside this run's staging folder)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    suffix = "".join(target.suffixes) or ".tmp"
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def outputs(
    *,
    inputs: Iterable[PathLike | None] = (),
    files: Iterable[PathLike | None] = (),
    folders: Iterable[PathLike | None] = (),
) -> Iterator[OutputSet]:
    """Open an output transaction (or join the active one); commit when the block succeeds.

    Raises
    ------
    InputError
        An output cannot be declared (see :meth:`OutputSet.declare`), before the
        block runs; or the commit fails (nothing is then changed).
    """
    active = _ACTIVE.get()
    if active is not None:
        active.declare(inputs, files, folders)
        yield active
        return
    out = OutputSet()
    token = _ACTIVE.set(out)
    try:
        out.declare(inputs, files, folders)
        yield out
        out.commit()
    except BaseException:
        out.abort()
        raise
    finally:
        _ACTIVE.reset(token)


def _map_paths(value: Any, final: Callable[[Path], Path]) -> Any:
    """``value`` with every Path in it (list, tuple, dataclass fields) passed through ``final``."""
    if isinstance(value, Path):
        return final(value)
    if isinstance(value, list):
        return [_map_paths(v, final) for v in value]
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(_map_paths(v, final) for v in value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        changes = {
            f.name: final(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if isinstance(getattr(value, f.name), Path)
        }
        return dataclasses.replace(value, **changes) if changes else value
    return value


def all_or_nothing(func: F) -> F:
    """Decorator: every file ``func`` writes is committed when it returns, or none is.

    Inside an active transaction the call joins it (and returns staged paths,
    which the caller may read); otherwise it runs in its own transaction and
    the paths it returns are mapped to their final names.
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if _ACTIVE.get() is not None:
            return func(*args, **kwargs)
        with outputs() as out:
            value = func(*args, **kwargs)
            finals = _map_paths(value, out.final)
        return finals

    return wrapper  # type: ignore[return-value]


def declare_input(path: PathLike) -> None:
    """Declare a file the run reads beyond its command line (a header's detached data file).

    Inside a transaction no output of the run may then be that file: ``uscal
    convert a.mhd b.mhd``, whose ``a.mhd`` keeps its pixels in ``b.zraw``, is
    refused instead of replacing the pixels it reads. Outside one it does nothing.
    """
    active = _ACTIVE.get()
    if active is not None:
        active.add_input(path)


def final_path(path: PathLike) -> Path:
    """``path`` as it will be named once the active transaction commits (for messages)."""
    active = _ACTIVE.get()
    return active.final(path) if active is not None else Path(path)


def output_folder(path: PathLike) -> Path:
    """The folder to write the files of output folder ``path`` into.

    In a transaction: its staging folder (``path`` is declared if it was not).
    Outside one: ``path`` itself, created with its parents if missing.

    Raises
    ------
    InputError
        ``path`` is a file, or the folder cannot be created (a file in the way,
        no permission); the message starts with the path.
    """
    active = _ACTIVE.get()
    if active is not None:
        return active.folder(path)
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create the folder ({_reason(exc)})") from None
    return folder


@contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path that becomes ``path`` (for writers that need a file name).

    For libraries such as cadquery, trimesh or matplotlib that write to a name
    themselves. The suffixes of ``path`` are kept. Committed with the active
    transaction, or at once when there is none; removed when the block fails.
    """
    with outputs() as out, out.temp_path(path) as tmp:
        yield tmp


@contextmanager
def atomic_output(path: PathLike, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file that becomes ``path``; see :func:`atomic_path`.

    Parameters
    ----------
    path : target file; its folder is created if missing.
    mode : ``"w"`` (text, UTF-8) or ``"wb"`` (binary).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    kwargs: dict[str, Any] = {"encoding": "utf-8", "newline": ""} if mode == "w" else {}
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as handle:
        yield handle


def _non_finite(data: Any, where: str) -> tuple[str, float] | None:
    """The first number in ``data`` that is NaN or infinite, with its place (``a.b[3]``)."""
    if isinstance(data, float):
        return None if math.isfinite(data) else (where, data)
    if isinstance(data, dict):
        items: Iterable[tuple[str, Any]] = (
            (f"{where}.{k}" if where else str(k), v) for k, v in data.items()
        )
    elif isinstance(data, (list, tuple)):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(data))
    else:
        return None
    for place, value in items:
        found = _non_finite(value, place)
        if found is not None:
            return found
    return None


def json_text(data: Any, *, name: PathLike = "result") -> str:
    """``data`` as indented JSON text; InputError naming the field of a NaN or infinity.

    A result whose figures are not finite is not a result: it is refused before
    anything is written (``name`` starts the message).
    """
    found = _non_finite(data, "")
    if found is not None:
        place, value = found
        raise InputError(
            f"{name}: {place or 'the value'} is {value}, not a finite number: the run "
            "produced no usable result (nothing written)"
        )
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


def write_json(path: PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON via :func:`atomic_output` (no NaN or infinity)."""
    text = json_text(data, name=path)
    with atomic_output(path) as handle:
        handle.write(text)
