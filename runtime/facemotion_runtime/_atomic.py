"""Atomic file and folder writes: write to a temporary sibling, then rename into place.

A crash or an error half-way leaves the destination untouched and no temporary behind; parent folders a
write created are removed again if it fails. :class:`AtomicFile` and :class:`AtomicDir` are the open /
commit / abort objects the chunk writers (:mod:`facemotion_runtime.writers`) hold across many calls;
:func:`atomic_path` is a file as a ``with`` block.

A folder replaces an existing folder in one step on Linux (``renameat2(RENAME_EXCHANGE)``, then the old
copy is removed from its temporary name), so concurrent writers of one folder never see it absent and
never collide. Elsewhere (or on a filesystem without ``renameat2``) the old folder is first renamed to a
unique hidden sibling: the folder is absent for a moment, and a concurrent writer may then fail with an
:class:`OutputError` (it never deletes anything it did not write).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import secrets
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from .errors import OutputError


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once at import: os.umask is process-wide and not thread-safe


def _publish(tmp: Path, mode: int) -> None:
    """mkstemp/mkdtemp create owner-only entries: give the result the usual permissions."""
    os.chmod(tmp, mode & ~_UMASK)


def os_error(path: Path | str, exc: OSError) -> OutputError:
    """The one-line :class:`OutputError` for an OS failure while writing ``path``."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    hint = "free some disk space or choose another path" if exc.errno in (errno.ENOSPC, errno.EDQUOT) \
        else "choose a writable path"
    return OutputError(f"cannot write {path}: {reason}; {hint}")


@contextlib.contextmanager
def abort_on_error(path: Path | str, abort: Callable[[], None]) -> Iterator[None]:
    """Run the block; on any exception call ``abort()`` first (nothing is left behind), and turn an
    ``OSError`` into the one-line :class:`OutputError` of :func:`os_error`."""
    try:
        yield
    except OSError as exc:
        abort()
        raise os_error(path, exc) from None
    except BaseException:
        abort()
        raise


def absolute(path: str | os.PathLike) -> Path:
    """``path`` made absolute and normalised (``a/..`` folded) without resolving symbolic links."""
    return Path(os.path.abspath(os.fspath(path)))


def prepare_parent(path: str | os.PathLike) -> list[Path]:
    """Create the parent folders of ``path``; return those it created (outermost first).

    Raises :class:`OutputError` if a folder cannot be created or the parent is not writable.
    """
    parent = absolute(path).parent
    missing = []
    p = parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    missing.reverse()
    created = []
    try:
        for p in missing:
            try:
                p.mkdir()
                created.append(p)
            except FileExistsError:
                if not p.is_dir():
                    raise
    except OSError as exc:
        remove_created(created)
        raise OutputError(f"cannot create output folder {parent}: {exc.strerror}; choose a writable path") from None
    if not os.access(parent, os.W_OK):
        remove_created(created)
        raise OutputError(f"output folder {parent} is not writable; choose a writable path")
    return created


def remove_created(created: list[Path]) -> None:
    """Remove folders :func:`prepare_parent` created, innermost first, where they are still empty."""
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            return


def remove_tree(path: Path, last: str | None = None) -> None:
    """Remove a file, a symbolic link or a folder tree; its entry ``last`` goes last (a marker that says
    what the folder is stays as long as anything else does, for a concurrent writer looking in)."""
    if path.is_symlink() or not path.is_dir():
        path.unlink(missing_ok=True)
        return
    if last is not None:
        with os.scandir(path) as entries:
            for e in entries:
                if e.name != last:
                    remove_tree(Path(e.path))
    shutil.rmtree(path, ignore_errors=True)


class AtomicFile:
    """A temporary file beside ``path`` (:attr:`tmp`); :meth:`commit` renames it onto ``path``."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        target = absolute(path)
        self._created = prepare_parent(target)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix,
                                       dir=target.parent)
        except OSError as exc:
            remove_created(self._created)
            raise os_error(self.path, exc) from None
        os.close(fd)
        self.tmp = Path(tmp)
        self._target = target

    def commit(self) -> Path:
        try:
            _publish(self.tmp, 0o666)
            os.replace(self.tmp, self._target)
        except OSError as exc:
            self.abort()
            raise os_error(self.path, exc) from None
        return self.path

    def abort(self) -> None:
        self.tmp.unlink(missing_ok=True)
        remove_created(self._created)
        self._created = []


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary file path next to ``path``; rename it onto ``path`` if the block succeeds."""
    f = AtomicFile(path)
    try:
        yield f.tmp
    except OSError as exc:
        f.abort()
        raise os_error(path, exc) from None
    except BaseException:
        f.abort()
        raise
    f.commit()


# ---------------------------------------------------------------------------------------- folders
RENAME_NOREPLACE, RENAME_EXCHANGE = 1, 2
_AT_FDCWD = -100


def _load_renameat2() -> Callable | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2  # glibc >= 2.28
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _load_renameat2()


def renameat2(src: Path, dst: Path, flags: int) -> bool:
    """Linux ``renameat2``; False where it is unavailable (other OS, old libc, filesystem without it)."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(dst))


def replace_dir(tmp: Path, target: Path, may_replace: Callable[[Path], None], last: str | None = None) -> None:
    """Move folder ``tmp`` to ``target``; an existing ``target`` is replaced after ``may_replace(target)``
    (which raises if it must not be) and removed (:func:`remove_tree`, entry ``last`` last).
    """
    for _ in range(100):  # retries only when another writer changes ``target`` between two steps
        if not os.path.lexists(target):
            try:
                if renameat2(tmp, target, RENAME_NOREPLACE):
                    return
                os.rename(tmp, target)  # no renameat2: atomic too, unless a folder appeared meanwhile
                return
            except FileExistsError:
                continue
            except OSError as exc:
                if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
                    continue
                raise
        may_replace(target)
        try:
            if renameat2(tmp, target, RENAME_EXCHANGE):
                remove_tree(tmp, last)  # ``tmp`` now names the old folder
                return
        except FileNotFoundError:
            continue
        old = target.with_name(f".{target.name}.{secrets.token_hex(4)}.old")  # unique: never a sibling's
        try:
            os.rename(target, old)
        except FileNotFoundError:
            continue
        try:
            os.rename(tmp, target)
        except OSError:
            with contextlib.suppress(OSError):
                os.rename(old, target)
            raise
        remove_tree(old, last)
        return
    raise OSError(errno.EBUSY, "the folder keeps changing under another writer", str(target))


class AtomicDir:
    """A temporary folder beside ``path`` (:attr:`tmp`); :meth:`commit` puts it in place of ``path``."""

    def __init__(self, path: str | os.PathLike, may_replace: Callable[[Path], None] | None = None,
                 last: str | None = None) -> None:
        self.path = Path(path)
        target = absolute(path)
        self._created = prepare_parent(target)
        try:
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
        except OSError as exc:
            remove_created(self._created)
            raise os_error(self.path, exc) from None
        self._target = target
        self._may_replace = may_replace or (lambda p: None)
        self._last = last

    def commit(self) -> Path:
        with abort_on_error(self.path, self.abort):
            _publish(self.tmp, 0o777)
            replace_dir(self.tmp, self._target, self._may_replace, self._last)
        self._created = []
        return self.path

    def abort(self) -> None:
        if self.tmp.exists():
            shutil.rmtree(self.tmp, ignore_errors=True)
        remove_created(self._created)
        self._created = []


class ClosingWriter:
    """``with`` support for a writer with ``close()``, ``abort()`` and a ``_closed`` flag: a normal exit closes
    (writes) it, an exception aborts it (nothing is left behind)."""

    _closed: bool

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.close()
