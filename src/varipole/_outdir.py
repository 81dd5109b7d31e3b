"""Output folders: which ones varipole may replace, and how it replaces them without losing data.

Rules (:class:`OutputFolder` checks them before anything is simulated):

* varipole replaces only a folder it wrote itself: such a folder holds a
  manifest, :data:`MANIFEST`, listing every file with its size and SHA-256.
  Any other non-empty folder, or one in which a file was added or changed
  since, is refused unless ``overwrite``; an empty folder may be used.
* Never replaced, not even with ``overwrite``: the current folder or one of
  its parents, and a folder holding an input file (the scenario) or one of
  its parents.
* A symbolic link is refused (varipole does not write through links), and so
  are a target that is a file, an unwritable parent or a name too long for
  the file system.
* One writer per folder: an exclusive ``flock`` on ``.NAME.varipole.lock``
  beside it; a second writer is refused.

The run is written into a temporary sibling ``.NAME.varipole-<pid>-<hex>.tmp``
which is swapped with the target in one ``renameat2(RENAME_EXCHANGE)`` where
Linux allows, else by two renames through ``.NAME.varipole-<pid>.old``;
SIGINT and SIGTERM are blocked meanwhile. What a killed process leaves (its
temporary folders, an old copy without the target beside it, scratch
folders ``varipole-<pid>-XXXXXXXX`` in the temporary directory) is cleaned or
restored by the next run, matching these exact names and dead pids only.
"""

from __future__ import annotations

import ctypes
import errno
import functools
import hashlib
import json
import os
import re
import secrets
import shlex
import shutil
import signal
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator

from . import __version__
from ._errors import OutputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows
    fcntl = None  # type: ignore[assignment]

__all__ = ["MANIFEST", "OutputFolder", "Interrupted", "Terminated", "catch_signals", "check_signals", "scratch_folder"]

#: The manifest varipole writes into each output folder.
MANIFEST = ".varipole-output.json"
#: Bytes the temporary sibling ``.NAME.varipole-<pid>-<hex>.tmp`` adds to NAME (a pid has at most 7 digits).
NAME_OVERHEAD = len("..varipole--.tmp") + 7 + 8
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


# --- signals ------------------------------------------------------------------------------------

class Terminated(BaseException):
    """SIGTERM, raised like :class:`KeyboardInterrupt` is for SIGINT."""


class Interrupted(KeyboardInterrupt):
    """SIGINT. A subclass, not ``KeyboardInterrupt`` itself: once that exact type has gone through
    one of CPython's ``PyRun_*`` calls (an import the signal cut short), ``python -m`` ends by
    SIGINT whatever exit status the program returns."""


_received: int | None = None


def _on_signal(signum: int, frame: Any) -> None:
    global _received
    _received = _received or signum
    raise Interrupted() if signum == signal.SIGINT else Terminated()


@contextmanager
def catch_signals() -> Iterator[None]:
    """Within the block SIGINT raises :class:`Interrupted` and SIGTERM :class:`Terminated`; both are recorded.

    The record (:func:`received`) outlives an exception a library swallows,
    so :func:`check_signals` at a safe point still stops the run. Where
    Python itself swallows it (a callback, a ``__del__``: "Exception
    ignored in ..."), nothing is printed.
    """
    global _received
    _received = None
    previous = {s: signal.signal(s, _on_signal) for s in _STOP_SIGNALS}
    hook = sys.unraisablehook

    def quiet(unraisable: Any) -> None:
        if not (_received is not None and issubclass(unraisable.exc_type, (KeyboardInterrupt, Terminated))):
            hook(unraisable)

    sys.unraisablehook = quiet
    try:
        yield
    finally:
        sys.unraisablehook = hook
        for s, handler in previous.items():
            signal.signal(s, handler)


def received() -> int | None:
    """The first SIGINT or SIGTERM recorded by :func:`catch_signals`, if any."""
    return _received


def check_signals() -> None:
    """Raise again a recorded SIGINT or SIGTERM (one that a library may have swallowed)."""
    if _received is not None:
        raise Interrupted() if _received == signal.SIGINT else Terminated()


@contextmanager
def _signals_blocked() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block ends (a swap or a clean-up is never cut in half)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# --- leftovers of dead processes ---------------------------------------------------------------

def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False
    return True


def _dead_matches(folder: Path, pattern: re.Pattern[str]) -> list[Path]:
    """Sub-folders (not links) of ``folder`` whose name matches ``pattern`` exactly, of a dead pid (group 1)."""
    found = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    for entry in sorted(entries, key=lambda e: e.name):
        match = pattern.fullmatch(entry.name)
        if match and entry.is_dir(follow_symlinks=False) and not _alive(int(match[1])):
            found.append(Path(entry.path))
    return found


def _remove(folder: Path) -> None:
    with _signals_blocked():
        shutil.rmtree(folder, ignore_errors=True)


@contextmanager
def scratch_folder() -> Iterator[Path]:
    """A private scratch folder ``varipole-<pid>-XXXXXXXX`` in the temporary directory, removed after.

    First removes such folders of this user whose process is dead (a SIGKILL leaves them).
    """
    top = Path(tempfile.gettempdir())
    for stale in _dead_matches(top, re.compile(r"varipole-(\d+)-[a-z0-9_]{8}")):
        if stale.stat().st_uid == os.getuid():
            _remove(stale)
    path = None
    try:
        with _signals_blocked():  # a signal cannot fall between creating it and knowing to remove it
            path = Path(tempfile.mkdtemp(prefix=f"varipole-{os.getpid()}-", dir=top))
        yield path
    finally:
        if path is not None:
            _remove(path)


# --- the swap ------------------------------------------------------------------------------------

_AT_FDCWD, _RENAME_EXCHANGE = -100, 2


@functools.lru_cache(maxsize=None)
def _renameat2() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # glibc < 2.28, musl without it
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one step; False where the OS or the file system cannot."""
    fn = _renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap(new: Path, target: Path, old: Path) -> Path | None:
    """Put ``new`` at ``target``; return where the previous target now is (to delete), if there was one.

    With signals blocked by the caller, the target is never missing: either
    one atomic exchange, or two renames through ``old`` (which the next run
    renames back if a SIGKILL falls between them).
    """
    if not os.path.lexists(target):
        os.rename(new, target)
        return None
    if _exchange(new, target):
        return new
    os.rename(target, old)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(old, target)
        raise
    return old


# --- the manifest -------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _walk(folder: Path, prefix: str = "") -> Iterator[tuple[str, os.DirEntry[str]]]:
    """Every entry below ``folder`` (relative POSIX path, entry), sorted, depth first, not following links."""
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        yield prefix + entry.name, entry
        if entry.is_dir(follow_symlinks=False):
            yield from _walk(Path(entry.path), prefix + entry.name + "/")


def write_manifest(folder: Path, command: str) -> None:
    """Write :data:`MANIFEST` into ``folder``: every file with its size and SHA-256, every sub-folder."""
    files, folders = {}, []
    for rel, entry in _walk(folder):
        if entry.is_dir(follow_symlinks=False):
            folders.append(rel)
        elif rel != MANIFEST:
            files[rel] = {"size": entry.stat(follow_symlinks=False).st_size, "sha256": _sha256(Path(entry.path))}
    data = {"written_by": "varipole", "varipole": __version__, "command": command,
            "folders": sorted(folders), "files": dict(sorted(files.items()))}  # fmt: skip
    (folder / MANIFEST).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")


def _foreign(folder: Path) -> str | None:
    """Why ``folder`` is not varipole's alone (naming its first foreign entry), or None if it is."""
    entries = [(rel, e) for rel, e in _walk(folder) if rel != MANIFEST]
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        files, folders = dict(data["files"]), set(data["folders"])
    except FileNotFoundError:
        return f"holds {entries[0][0]!r}, which varipole did not write" if entries else None
    except (OSError, ValueError, KeyError, TypeError):
        return f"has an unreadable {MANIFEST}"
    for rel, entry in entries:
        if entry.is_dir(follow_symlinks=False):
            if rel not in folders:
                return f"holds {rel + '/'!r}, which varipole did not write"
        elif rel not in files or not entry.is_file(follow_symlinks=False):
            return f"holds {rel!r}, which varipole did not write"
        elif entry.stat().st_size != files[rel].get("size") or _sha256(Path(entry.path)) != files[rel].get("sha256"):
            return f"holds {rel!r}, changed since varipole wrote it"
    return None


# --- the folder ---------------------------------------------------------------------------------

def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def _not_writable(folder: Path) -> str | None:
    """Why ``folder`` cannot be written in, or None."""
    if os.access(folder, os.W_OK | os.X_OK):
        return None
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "it is on a read-only file system"
    except OSError:
        pass
    return "no permission to write there, or it is immutable"


class OutputFolder:
    """An output folder reserved for one writer: checked, locked, and cleaned of dead runs' leftovers.

    Entering checks the target against the rules of this module (nothing is
    simulated yet, nothing is changed if it is refused), creates its missing
    parents, takes the lock and restores or removes what dead varipole
    processes left beside it. Leaving releases the lock (and removes the
    parents it created if nothing was written). :func:`varipole.export.atomic_folder`
    fills and swaps it in.

    Parameters
    ----------
    path : str or path-like
        The folder to write.
    overwrite : bool
        Replace a non-empty folder that varipole did not write (or that was
        changed since). Never the protected folders.
    protect : iterable of path-like
        Input files: neither their folders nor those folders' parents may be the target.
    field : str
        The argument named in error messages, e.g. ``"--out"``.
    overwrite_option : str
        How the caller spells ``overwrite`` in messages, e.g. ``"--overwrite"``.
    command : str, optional
        What wrote the folder, for the manifest (default: this process's command line).

    Raises
    ------
    OutputError
        On entering, if the folder is refused.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        protect: Iterable[str | os.PathLike[str]] = (),
        field: str = "out_dir",
        overwrite_option: str = "overwrite=True",
        command: str | None = None,
    ) -> None:
        self.shown = os.fspath(path)
        self.overwrite = overwrite
        self.protect = [os.fspath(p) for p in protect]
        self.field = field
        self.overwrite_option = overwrite_option
        self.command = command if command is not None else shlex.join(sys.argv)
        self.path = self._target()
        self._fd: int | None = None
        self._made: list[Path] = []

    def __fspath__(self) -> str:
        return str(self.path)

    def _refuse(self, message: str) -> OutputError:
        return OutputError(self.field, message)

    @property
    def lock_path(self) -> Path:
        return self.path.with_name(f".{self.path.name}.varipole.lock")

    def temporary_path(self) -> Path:
        """A fresh name for the temporary sibling."""
        return self.path.with_name(f".{self.path.name}.varipole-{os.getpid()}-{secrets.token_hex(4)}.tmp")

    @property
    def old_path(self) -> Path:
        return self.path.with_name(f".{self.path.name}.varipole-{os.getpid()}.old")

    # -- checks before the run

    def _target(self) -> Path:
        """The absolute target (parents resolved, the last component not), after the checks on paths."""
        shown = self.shown
        if not shown:
            raise self._refuse("must name a folder; got an empty string.")
        given = Path(shown)
        if given.name in ("", ".."):  # ".", "/", "..", "a/..": what they resolve to
            target = Path(os.path.realpath(given))
        else:
            target = Path(os.path.realpath(given.parent)) / given.name
        if os.path.islink(target):
            kind = ("a dangling symbolic link" if not target.exists()
                    else "a symbolic link to a folder" if target.is_dir() else "a symbolic link")  # fmt: skip
            raise self._refuse(f"{shown!r} is {kind}; varipole does not write through links: "
                               f"give the folder itself, or another name.")  # fmt: skip
        never = f"varipole never replaces it, not even with {self.overwrite_option}"
        try:
            cwd = Path(os.getcwd())
        except OSError:
            cwd = None
        if cwd is not None and _within(cwd, target):
            raise self._refuse(f"{shown!r} is the current folder or one of its parents; {never}: "
                               f"give a folder inside it.")  # fmt: skip
        for source in self.protect:
            if _within(Path(os.path.realpath(source)).parent, target):
                raise self._refuse(f"{shown!r} holds the input file {source!r}; {never}: give another folder.")
        if os.path.lexists(target) and not target.is_dir():
            raise self._refuse(f"{shown!r} exists and is not a folder.")
        existing = target.parent
        while not existing.exists():
            existing = existing.parent
        if not existing.is_dir():
            raise self._refuse(f"cannot create {shown!r}: {str(existing)!r} is a file, not a folder.")
        why = _not_writable(existing)
        if why:
            raise self._refuse(f"cannot write {shown!r}: {str(existing)!r} is not writable ({why}).")
        try:
            limit = os.pathconf(existing, "PC_NAME_MAX")
        except (OSError, ValueError):
            limit = 255
        size = len(os.fsencode(target.name))
        if size + NAME_OVERHEAD > limit:
            name = target.name if len(target.name) <= 40 else target.name[:40] + "..."
            raise self._refuse(f"the folder name {name!r} is {size} bytes long; at most {limit - NAME_OVERHEAD} fit "
                               f"(the file system allows {limit}, varipole's temporary copy adds {NAME_OVERHEAD}).")  # fmt: skip
        return target

    def check_contents(self) -> None:
        """Refuse a folder that is not varipole's alone (unless ``overwrite``) or that cannot be emptied."""
        if not self.path.is_dir():
            return
        if not self.overwrite:
            why = _foreign(self.path)
            if why:
                raise self._refuse(f"{self.shown!r} {why}; choose another folder, or add {self.overwrite_option} "
                                   f"to replace it whole.")  # fmt: skip
        for rel, entry in [(".", None), *_walk(self.path)]:
            if entry is None or entry.is_dir(follow_symlinks=False):
                folder = self.path / rel
                why = _not_writable(folder)
                if why:
                    raise self._refuse(f"cannot replace {self.shown!r}: {str(folder)!r} is not writable ({why}).")

    # -- the reservation

    def __enter__(self) -> OutputFolder:
        try:
            with _signals_blocked():  # what is created is recorded for removal before a signal can stop us
                self._make_parents()
                self._lock()
            self._recover()
            self.check_contents()
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, *exc: Any) -> None:
        self._release()

    def _make_parents(self) -> None:
        missing = [p for p in [self.path.parent, *self.path.parent.parents] if not p.exists()]
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except OSError as e:
                raise self._refuse(f"cannot create {str(folder)!r}: {e.strerror or e}.") from None
            self._made.append(folder)

    def _lock(self) -> None:
        if fcntl is None:  # pragma: no cover
            return
        for _ in range(10):
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = os.pread(fd, 16, 0).decode("ascii", "replace").strip()
                os.close(fd)
                by = f" (pid {pid})" if pid.isdigit() else ""
                raise self._refuse(f"{self.shown!r} is being written by another varipole process{by}; "
                                   f"wait for it to end, or choose another folder.") from None  # fmt: skip
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.lock_path))
            except FileNotFoundError:
                same = False
            if same:  # not a file the previous holder unlinked after we opened it
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                self._fd = fd
                return
            os.close(fd)
        raise self._refuse(f"could not lock {str(self.lock_path)!r}.")  # pragma: no cover

    def _recover(self) -> None:
        """Restore an old copy a dead run left without the target beside it; remove the rest of its leftovers."""
        name = re.escape(self.path.name)
        parent = self.path.parent
        old = re.compile(rf"\.{name}\.varipole-(\d+)\.old")
        legacy = re.compile(rf"\.{name}\.(\d+)\.old")  # what varipole 0.1 left between its two renames
        for stale in _dead_matches(parent, old) + _dead_matches(parent, legacy):
            if not os.path.lexists(self.path):
                os.rename(stale, self.path)
            elif old.fullmatch(stale.name):
                _remove(stale)
        for stale in _dead_matches(parent, re.compile(rf"\.{name}\.varipole-(\d+)-[0-9a-f]{{8}}\.tmp")):
            _remove(stale)

    def _release(self) -> None:
        with _signals_blocked():
            if self._fd is not None:
                try:
                    os.unlink(self.lock_path)
                except FileNotFoundError:
                    pass
                os.close(self._fd)
                self._fd = None
            for folder in reversed(self._made):
                try:
                    folder.rmdir()
                except OSError:
                    break
            self._made = []

    # -- the write

    @contextmanager
    def replacing(self) -> Iterator[Path]:
        """A new temporary sibling to fill; it replaces the folder whole when the block succeeds.

        Before the swap: a recorded signal stops it (:func:`check_signals`),
        and the target is checked again (a file added meanwhile is refused).
        On any exception the temporary folder is removed and the target is
        left as it was.
        """
        tmp = self.temporary_path()
        made = swapped = False
        try:
            with _signals_blocked():
                tmp.mkdir()  # not mkdtemp: the folder gets the mode the umask gives, as any other
                made = True
            yield tmp
            check_signals()
            write_manifest(tmp, self.command)
            with _signals_blocked():
                check_signals()
                self.check_contents()
                previous = _swap(tmp, self.path, self.old_path)
                swapped = True
                self._made = []
                if previous is not None:
                    shutil.rmtree(previous, ignore_errors=True)
        finally:
            if made and not swapped:
                _remove(tmp)
