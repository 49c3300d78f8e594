"""Atomic file writes: a reader (or a rerun after kill -9) sees the old file or the new one, never half of one.

Files get the permissions of an ordinary ``open(path, "w")`` (0666 less the umask), not ``mkstemp``'s private
0600: the robot's runtime user or another node of a job array on a shared file system must be able to read them.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from r2c.errors import R2CError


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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            os.fchmod(handle.fileno(), default_mode())  # mkstemp creates 0600
            handle.write(data)
            if fsync:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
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
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.new-", dir=path.parent))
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
