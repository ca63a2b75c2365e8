"""Files on disk, safely: atomic writes, bounded reads of regular files, output-path checks, run locks.

This module imports nothing of normsim, so that every other module may use it. Its refusals
are ``FileRefused`` (a ValueError with a one-line reason); callers put them into their own
error type, naming the file.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterator

Writer = Callable[[str], None]  # writes the file at the path it is given


class FileRefused(ValueError):
    """A path that cannot be read or written as asked; ``str`` is one line without the path."""


def _umask() -> int:
    """The process umask, read without changing it (Linux), else 022."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


def write_atomic(path: str | os.PathLike[str], content: str | bytes | Writer) -> None:
    """Write ``content`` (text, bytes, or a function that writes a given path) so that readers see
    the old file or the new one, never half of one. Missing parent folders are created.

    The temp file sits beside ``path`` and keeps its suffix (writers that infer the format from
    the name do the right thing); it gets the mode a plain ``open()`` would give, and is removed
    if anything fails.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{target.suffix}")
    try:
        if callable(content):
            os.close(fd)
            content(temp)
        else:
            with os.fdopen(fd, "wb") as handle:
                handle.write(content.encode("utf-8") if isinstance(content, str) else content)
                handle.flush()
                os.fsync(handle.fileno())
        try:
            mode = os.stat(target).st_mode & 0o777
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        os.chmod(temp, mode)
        os.replace(temp, target)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise


def read_regular(path: str | os.PathLike[str], limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes. FIFOs, devices, folders and symlink
    loops are refused without blocking (the file is opened non-blocking and checked before reading)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise FileRefused("no such file") from None
    except OSError as error:
        raise FileRefused(f"cannot read file: {error.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefused(f"not a regular file ({_kind(info.st_mode)})")
        if info.st_size > limit:
            raise FileRefused(f"file is {info.st_size} bytes, more than the {limit} allowed")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(limit + 1)
        if len(data) > limit:  # it grew while we read
            raise FileRefused(f"file is more than the {limit} bytes allowed")
        return data
    except OSError as error:
        raise FileRefused(f"cannot read file: {error.strerror}") from None
    finally:
        os.close(fd)


def check_regular(path: str | os.PathLike[str], limit: int | None = None) -> int:
    """The size of a regular file (following symlinks); the same refusals as ``read_regular``."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise FileRefused("no such file") from None
    except OSError as error:
        raise FileRefused(f"cannot read file: {error.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise FileRefused(f"not a regular file ({_kind(info.st_mode)})")
    if limit is not None and info.st_size > limit:
        raise FileRefused(f"file is {info.st_size} bytes, more than the {limit} allowed")
    return info.st_size


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a plain file"


def _existing_ancestor(path: Path) -> Path:
    """The nearest ancestor of ``path`` that exists; a file on the way is refused."""
    for parent in path.parents:
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                raise FileRefused(f"{parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise FileRefused(f"cannot write in {parent} (permission denied)")
            return parent
    raise FileRefused("no existing folder above it")  # (the root always exists)


def check_output_file(path: str | os.PathLike[str]) -> Path:
    """``path`` as an absolute path that a file can be written to (its missing folders made at
    write time); a folder there, a file where a folder is needed or no permission is refused."""
    target = Path(path).absolute()
    if target.is_dir():
        raise FileRefused("is a folder; a file is expected here")
    if target.exists() and not target.is_file():
        raise FileRefused("exists and is not a regular file")
    if target.exists() and not os.access(target, os.W_OK):
        raise FileRefused("cannot write the file (permission denied)")
    _existing_ancestor(target)
    return target


def check_output_folder(path: str | os.PathLike[str]) -> Path:
    """``path`` as an absolute path of a folder that can be made or written into."""
    target = Path(path).absolute()
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise FileRefused("is a file; a folder is expected here")
        if not os.access(target, os.W_OK | os.X_OK):
            raise FileRefused("cannot write in the folder (permission denied)")
        return target
    _existing_ancestor(target)
    return target


# --- model folders ---------------------------------------------------------------------------------
MODEL_FILES = ("model.json", "checkpoint.pt", "metrics.jsonl")  # a folder holding one of them holds a model


def holds_model(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` holds a model (one of MODEL_FILES, even a dangling link): only its run writes there."""
    folder = Path(folder)
    return any((folder / name).exists() or (folder / name).is_symlink() for name in MODEL_FILES)


# --- one run per folder --------------------------------------------------------------------------
LOCK_NAME = ".lock"


def lock_holder(folder: str | os.PathLike[str]) -> dict | None:
    """Who holds ``folder``'s lock (``{"pid", "host"}``), or None when it is free or its holder is gone."""
    path = Path(folder) / LOCK_NAME
    try:
        holder = json.loads(path.read_text(encoding="utf-8")[:1000])
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {"pid": None, "host": "?"}  # half-written by a starting run: treat as held
    if not isinstance(holder, dict):
        return {"pid": None, "host": "?"}
    if holder.get("host") == socket.gethostname() and isinstance(holder.get("pid"), int) and not _alive(holder["pid"]):
        return None  # stale: that process is gone
    return holder


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0
    return True


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str]) -> Iterator[None]:
    """Hold ``FOLDER/.lock`` (made with O_EXCL, holding the pid and host) while the block runs.

    A lock whose process is gone (same host) is stale and taken over; a live one is refused,
    naming its holder.
    """
    path = Path(folder) / LOCK_NAME
    me = {"pid": os.getpid(), "host": socket.gethostname()}
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            holder = lock_holder(folder)
            if holder is not None:
                raise FileRefused(f"in use by another run (pid {holder.get('pid')} on {holder.get('host')}); "
                                  f"if that run is gone, remove {path}") from None
            path.unlink(missing_ok=True)  # stale
    else:
        raise FileRefused(f"could not take the lock {path}")
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(json.dumps(me))
    try:
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            if json.loads(path.read_text(encoding="utf-8")) == me:
                path.unlink()
