"""Small file helpers shared by every writer: nothing is ever written half.

* :func:`atomic_write_bytes` / :func:`atomic_write_text`: one file through a temporary file in
  the same folder and a rename.
* :func:`write_all`: several files all-or-nothing.  Every file is first written in full to a
  temporary file beside its target; only when all of them are written are they renamed over
  the targets.  A failure before that leaves every target as it was (earlier files included);
  a failure during the renames (rare: the same folder, the same file system) puts back what
  was renamed so far from hard-linked copies of the old files.
* :func:`check_outputs`: refuse an output that is an input, two outputs that are one file, or
  an output that cannot be written, before any work is done.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import OutputError

__all__ = ["atomic_write_bytes", "atomic_write_text", "write_all", "check_outputs"]


def _file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask     # mkstemp creates 0600; give the usual file mode


def _make_parents(folder: Path) -> list[Path]:
    """mkdir -p ``folder``; the folders created, deepest last (so that they can be removed)."""
    missing = []
    probe = folder
    while not probe.exists() and probe != probe.parent:
        missing.append(probe)
        probe = probe.parent
    folder.mkdir(parents=True, exist_ok=True)
    return missing[::-1]


def _remove_folders(created: list[Path]) -> None:
    for folder in reversed(created):
        try:
            folder.rmdir()
        except OSError:
            pass


def _stage(path: Path, data: bytes) -> str:
    """Write ``data`` to a new temporary file beside ``path``; its name."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, _file_mode())
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    path = Path(path)
    created = _make_parents(path.parent)
    try:
        tmp = _stage(path, data)
        try:
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except BaseException:
        _remove_folders(created)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _problem(error: OSError) -> str:
    return error.strerror or str(error) or type(error).__name__


def write_all(outputs) -> list[Path]:
    """Write every ``(path, str | bytes)`` of ``outputs`` all-or-nothing (see the module doc).

    Pairs whose path or content is None are skipped.  Raises :class:`OutputError` naming the
    file that could not be written; then no target has changed.
    """
    items = [(Path(p), c.encode("utf-8") if isinstance(c, str) else bytes(c))
             for p, c in outputs if p is not None and c is not None]
    staged: list[tuple[Path, str]] = []
    created: list[Path] = []
    backups: dict[Path, str | None] = {}
    renamed: list[Path] = []
    current = None
    try:
        for path, data in items:
            current = path
            if path.is_dir():
                raise IsADirectoryError(21, "is a folder", str(path))
            created += _make_parents(path.parent)
            staged.append((path, _stage(path, data)))
        # keep the old files (hard links, no copy) so that a failed rename can be undone
        for path, _ in staged:
            backups[path] = None
            if path.exists():
                keep = tempfile.mktemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent)
                try:
                    os.link(path, keep)
                    backups[path] = keep
                except OSError:
                    pass
        for path, tmp in staged:
            current = path
            os.replace(tmp, path)
            renamed.append(path)
    except BaseException as error:               # an OSError, or an interrupt in the middle
        for path in renamed:                      # undo the renames done so far
            old = backups.get(path)
            try:
                os.replace(old, path) if old else path.unlink()
            except OSError:
                pass
            backups.pop(path, None)
        for _, tmp in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        _remove_folders(created)
        if not isinstance(error, OSError):
            raise
        raise OutputError(f"cannot write {current}: {_problem(error)}") from None
    finally:
        for old in backups.values():
            if old and os.path.exists(old):
                os.unlink(old)
    return [path for path, _ in items]


def _same_file(a: Path, b: Path) -> bool:
    if a == b:
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _writable(path: Path) -> str | None:
    """Why ``path`` cannot be written (None: it can), found by writing a probe beside it."""
    if path.is_dir():
        return "is a folder"
    if path.exists() and not os.access(path, os.W_OK):
        return "permission denied"
    try:
        created = _make_parents(path.parent)
    except OSError as error:
        return _problem(error)
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=path.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        return _problem(error)
    finally:
        _remove_folders(created)
    return None


def check_outputs(outputs: dict, inputs: dict | None = None) -> None:
    """Refuse bad outputs before any work: ``outputs`` and ``inputs`` map option names
    (``"--report"``) to paths (None: not given; an input option may give a list of paths).

    An output may not be one of the inputs (also through a symlink, a hard link or another
    spelling of the path), two outputs may not be one file, and every output must be writable
    (its folder is created when missing, and removed again by this check).  Raises
    :class:`OutputError` naming the option and the file.
    """
    for name, p in outputs.items():
        if p is not None and not str(p).strip():
            raise OutputError(f"{name}: the file name is empty")
    given_out = [(name, Path(p)) for name, p in outputs.items() if p is not None]
    given_in = [(name, Path(p)) for name, paths in (inputs or {}).items()
                for p in (paths if isinstance(paths, (list, tuple)) else [paths])   # --log may repeat
                if p is not None and str(p).strip()]
    resolved = {}
    for name, path in given_out + given_in:
        try:
            resolved[name] = path.resolve()
        except (OSError, RuntimeError) as error:   # a symlink loop
            raise OutputError(f"{name} {path}: cannot resolve the path ({error})") from None
    for name, path in given_out:
        for other, other_path in given_in:
            if _same_file(resolved[name], resolved[other]):
                raise OutputError(f"{name} {path} is the input {other} {other_path}: refusing to overwrite it")
    for i, (name, path) in enumerate(given_out):
        for other, other_path in given_out[:i]:
            if _same_file(resolved[name], resolved[other]):
                raise OutputError(f"{other} and {name} name the same file {path}: they must be different files")
    for name, path in given_out:
        why = _writable(path)
        if why:
            raise OutputError(f"cannot write {name} {path}: {why}")
