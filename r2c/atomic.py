"""Atomic file writes: a reader (or a rerun after kill -9) sees the old file or the new one, never half of one.

Files get the permissions of an ordinary ``open(path, "w")`` (0666 less the umask), not ``mkstemp``'s private
0600: the robot's runtime user or another node of a job array on a shared file system must be able to read them.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from r2c.errors import R2CError

# errno values that only a write gives: the disk is full (or the user's quota), read-only, or the file too large.
# The CLI turns an uncaught OSError with one of them into one sentence (EACCES and EIO can come from reads too).
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG})


def write_error(path: str | os.PathLike[str] | None, err: OSError) -> R2CError:
    """The one sentence for a failed write: the path the user asked for and the system's reason."""
    where = os.fspath(path) if path is not None else "an output file"
    return R2CError(f"cannot write {where}: {err.strerror or err}.")


@contextmanager
def writing(path: str | os.PathLike[str]) -> Iterator[None]:
    """Turn a full or read-only disk met in the block into :func:`write_error` naming ``path`` (an output folder
    whose staging copy the system error would name instead). Other errors pass unchanged."""
    try:
        yield
    except OSError as err:
        if err.errno not in WRITE_ERRNOS:
            raise
        raise write_error(path, err) from err


def _naming(err: OSError, path: str | os.PathLike[str]) -> OSError:
    """``err`` naming the file the caller asked for instead of our temporary (or nothing: a failed ``write``
    names no file), so that the message says which output could not be written."""
    if err.errno is None:
        return err
    return OSError(err.errno, err.strerror, os.fspath(path))  # the same subclass (PermissionError, ...)


def current_umask() -> int:
    """The process's file-creation mask. Read from /proc where it exists: setting and restoring it with
    ``os.umask`` is the only portable way, and it races with files other threads create meanwhile."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(folder: bool = False) -> int:
    """Permissions a new file (0666) or folder (0777) gets from ``open``/``mkdir`` under the current umask."""
    return (0o777 if folder else 0o666) & ~current_umask()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, fsync, then rename.

    ``fsync=False`` keeps the rename's all-or-nothing guarantee but leaves durability to the caller (who syncs
    many files at once, as the pair store does per shard).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise _naming(err, path) from err
    try:
        with os.fdopen(fd, "wb") as handle:
            os.fchmod(handle.fileno(), default_mode())  # mkstemp creates 0600
            handle.write(data)
            if fsync:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):  # a failing clean-up must not hide why the write failed
            Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and (named := _naming(err, path)) is not err:
            raise named from err
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON (stable bytes for the same content)."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def check_output_folder(path: str | os.PathLike[str], flag: str = "--out") -> None:
    """Refuse, with one sentence, an output folder that cannot be created: a file at ``path`` or above it, or a
    nearest existing folder that is not writable. Creates nothing; call it before any work."""
    path = Path(path).expanduser().absolute()
    if path.exists() and not path.is_dir():
        raise R2CError(f"{flag} {path} exists and is not a folder.")
    existing = path
    while not existing.exists():
        if existing.is_symlink():
            raise R2CError(f"{flag} {path} cannot be created: {existing} is a broken symbolic link.")
        existing = existing.parent
    if not existing.is_dir():
        raise R2CError(f"{flag} {path} cannot be created: {existing} is a file, not a folder.")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise R2CError(f"{flag} {path} cannot be created or written: {existing} is not writable.")


def check_output_file(path: str | os.PathLike[str] | None, flag: str = "--out") -> None:
    """Refuse, with one sentence and before any work, an output file that cannot be written: a folder at
    ``path``, a file above it, or a read-only or full disk (None, an output not asked for, passes). The disk is
    probed by writing one byte to a temporary file in the nearest existing folder (deleted at once):
    ``os.access`` cannot see a full disk, and for root it sees nothing but a read-only mount. A long run then
    fails at its start, not after it ran."""
    if path is None or os.fspath(path) == "":
        return
    path = Path(path).expanduser()
    if path.is_dir():
        raise R2CError(f"{flag} {path} is a folder; give a file name.")
    existing = path.absolute().parent
    check_output_folder(existing, flag)
    while not existing.exists():
        existing = existing.parent
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=existing)
        try:
            os.write(fd, b"\0")
        finally:
            os.close(fd)
    except OSError as err:
        raise write_error(path, err) from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


@contextmanager
def replaced_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Write a whole folder at once: yields a fresh temporary sibling of ``path``; when the block succeeds the
    sibling takes ``path``'s place (the previous folder, if any, is deleted), and when it raises the sibling is
    deleted and ``path`` is left as it was. A reader never sees a mix of the old and the new folder.

    On Linux the swap is one ``renameat2(RENAME_EXCHANGE)``; elsewhere two renames (a crash between them leaves
    the previous folder under a hidden ``.NAME.old-*`` name next to ``path``).
    """
    path = Path(path).expanduser().absolute()
    if path.is_symlink():  # replace the folder it points to, not the link
        path = path.resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(path)
    # The process id and host in the name let a later run tell a killed run's staging folder from a live one's.
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.new-{os.getpid()}@{_HOST}-", dir=path.parent))
    try:
        os.chmod(tmp, default_mode(folder=True))  # mkdtemp creates 0700
        yield tmp
        if not path.exists():
            os.replace(tmp, path)
            return
        if _exchange(tmp, path):
            shutil.rmtree(tmp)  # now the previous folder
            return
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
        os.replace(path, old / path.name)
        try:
            os.replace(tmp, path)
        except BaseException:
            os.replace(old / path.name, path)
            raise
        shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


_HOST = re.sub(r"[^A-Za-z0-9.]", "_", socket.gethostname()) or "localhost"
# When this process started, near enough: every command imports r2c.atomic as it starts.
_STARTED = time.time()


def remove_stale_staging(path: str | os.PathLike[str]) -> list[Path]:
    """Delete the staging folders (``.NAME.new-*``) that killed :func:`replaced_folder` runs left next to
    ``path``; returns them. One named with a process id is stale when it was made on this machine by a process
    that no longer runs (another machine's, on a shared file system, is left alone); one without (made before
    names had the id) when it is older than this process. A live run's staging folder is never touched."""
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.new-(?:(\d+)@([A-Za-z0-9._]*)-)?[a-z0-9_]{{8}}")
    removed: list[Path] = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = pattern.fullmatch(entry.name)
        if match is None or entry.is_symlink() or not entry.is_dir():
            continue
        pid, host = match.groups()
        if pid is None:
            try:
                stale = entry.stat().st_mtime < _STARTED
            except OSError:
                continue
        else:
            stale = host == _HOST and not _pid_running(int(pid))
        if stale:
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def _pid_running(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (a reused id counts as running: then nothing is deleted)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, OverflowError):  # PermissionError: it runs as another user
        return True
    return True


_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically with Linux's renameat2; False where the platform or file system lacks it."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0
