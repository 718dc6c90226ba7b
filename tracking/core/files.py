"""Writing output files safely.

* An ordinary file is written through a temporary file beside it and a rename, so a reader
  never sees a half-written file, with ordinary permissions (``mkstemp`` makes 0600;
  results, policies and videos are the user's ordinary files). A symbolic link is
  followed: the file it names is replaced, the link is kept.
* A stream is written in place and never replaced: ``-`` (standard output), an existing
  character device (``/dev/null``, a terminal) or FIFO, or a path through ``/proc``
  (``/dev/stdout``, ``/dev/fd/N``). Block devices, sockets, folders and other files under
  ``/proc`` or ``/sys`` are refused.

Failures to write are :class:`OutputError`: a user's mistake (one line, exit 2) that is
also an ``OSError``.
"""

from __future__ import annotations

import fcntl
import json
import logging
import math
import os
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from tracking.core.errors import UserError

STDOUT = "-"  # an output path that means standard output
_FD_LINK = re.compile(r"^/(dev/fd|proc/[^/]+/fd)/\d+$")  # /dev/stdout leads to these
_KERNEL_FILES = ("/proc/", "/sys/")  # kernel interfaces, not places for a result


class OutputError(UserError, OSError):
    """An output path that cannot be written, named with the reason."""


def _link_chain(path: str | Path) -> list[str]:
    """``path`` and every path its symbolic links lead to, absolute (at most 40 links)."""
    chain = [os.path.abspath(path)]
    for _ in range(40):
        p = chain[-1]
        if not os.path.islink(p):
            break
        chain.append(os.path.abspath(os.path.join(os.path.dirname(p), os.readlink(p))))
    return chain


def in_place(path: str | Path) -> bool:
    """True when ``path`` is a stream, written directly and never replaced (see above)."""
    if str(path) == STDOUT:
        return True
    if any(_FD_LINK.match(p) for p in _link_chain(path)):
        return True
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def output_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot take an output file, or None. Checked before any work: a
    stream must be writable, an ordinary file's folder must exist and take a new file."""
    if str(path) == STDOUT:
        return None
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        return f"cannot use it: {exc.strerror or exc}"
    if mode is not None and stat.S_ISDIR(mode):
        return "is a directory"
    if mode is not None and (stat.S_ISBLK(mode) or stat.S_ISSOCK(mode)):
        return "is a block device or socket, not a file or stream this tool writes"
    stream = in_place(path)
    if not stream and os.path.realpath(path).startswith(_KERNEL_FILES):
        return "is a kernel interface (/proc, /sys), not a place for an output file"
    if stream:
        if mode is not None and stat.S_ISFIFO(mode):
            return None  # opening a FIFO to probe it would wait for a reader
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError as exc:
            return f"cannot write to it: {exc.strerror or exc}"
        return None
    folder = Path(os.path.realpath(path)).parent
    if not folder.is_dir():
        return f"the folder {folder} does not exist"
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return f"cannot create a file in {folder}: {exc.strerror or exc}"
    return None


def temp_beside(path: str | Path, suffix: str = ".tmp") -> Path:
    """A new empty temporary file in the folder of the file ``path`` names, created when
    missing (a stream's temporary file goes to the system's temporary folder)."""
    try:
        if in_place(path):
            fd, tmp = tempfile.mkstemp(prefix=".tracking.", suffix=suffix)
        else:
            real = Path(os.path.realpath(path))
            real.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=real.parent, prefix=f".{real.stem}.", suffix=suffix)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    return Path(tmp)


def publish(tmp: str | Path, path: str | Path) -> None:
    """Move the finished ``tmp`` to ``path``: copied into a stream, else given the
    permissions of an ordinary new file and renamed onto the file ``path`` names."""
    try:
        if in_place(path):
            with open(tmp, "rb") as src:
                if str(path) == STDOUT:
                    sys.stdout.flush()
                    shutil.copyfileobj(src, sys.stdout.buffer)
                    sys.stdout.buffer.flush()
                else:
                    with open(path, "wb") as dst:
                        shutil.copyfileobj(src, dst)
            os.unlink(tmp)
            return
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, os.path.realpath(path))
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OutputError):
            raise
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None


@contextmanager
def atomic_output(path: str | Path, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Open ``path`` for writing (``open_kwargs`` as for ``open``). An ordinary file goes
    through a temporary file that replaces it on success and is removed on any error,
    leaving ``path`` as it was; a stream is written directly."""
    if str(path) == STDOUT:
        stream = sys.stdout.buffer if "b" in mode else sys.stdout
        try:
            yield stream
            stream.flush()
        except OSError as exc:  # a closed pipe, a full disk
            raise OutputError(f"standard output: cannot write: {exc.strerror or exc}") from None
        return
    if in_place(path):
        try:
            fh = open(path, mode, **open_kwargs)
        except OSError as exc:
            raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
        try:
            with fh:
                yield fh
        except OSError as exc:
            raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
        return
    tmp = temp_beside(path)
    try:
        with open(tmp, mode, **open_kwargs) as fh:
            yield fh
        publish(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def nulled_non_finite(data: Any, where: str = "") -> tuple[Any, list[str]]:
    """``data`` with every NaN or infinite number replaced by ``None`` (JSON ``null``), and
    the dotted keys where that happened: result files are strict JSON."""
    found: list[str] = []

    def walk(obj: Any, key: str) -> Any:
        if isinstance(obj, dict):
            return {k: walk(v, f"{key}.{k}" if key else str(k)) for k, v in obj.items()}
        if isinstance(obj, list | tuple):
            return [walk(v, f"{key}[{i}]") for i, v in enumerate(obj)]
        if isinstance(obj, float | np.floating) and not math.isfinite(obj):
            found.append(key)
            return None
        return obj

    return walk(data, where), found


def check_outputs(paths: dict[str, str | None], force: bool) -> None:
    """Before any work: refuse to overwrite a user's existing file without ``--force``, to
    write two outputs to one path, or to write where no file can be made. A missing folder
    is created, with a message saying so; ``-`` (stdout), a
    character device or a FIFO is written in place (see :mod:`tracking.core.files`)."""
    seen: dict[str, str] = {}
    for flag, path in paths.items():
        if path is None:
            continue
        p = Path(path)
        key = "stdout" if path == STDOUT else str(p.resolve())
        if key in seen:
            raise UserError(f"{flag} {path}: the same file as {seen[key]}")
        seen[key] = flag
        if path != STDOUT and not in_place(path):
            if p.is_dir():
                raise UserError(f"{flag} {path}: is a directory")
            if p.exists() and not force:
                raise UserError(f"{flag} {path}: file exists (pass --force to overwrite)")
            folder = p.resolve().parent
            if not folder.exists():
                try:
                    folder.mkdir(parents=True)
                except OSError as exc:
                    raise UserError(f"{flag} {path}: cannot create the folder {folder}: "
                                    f"{exc.strerror or exc}") from None
                logging.getLogger("tracking").info(f"created the folder {folder} for {flag}")
        problem = output_problem(path)
        if problem:
            raise UserError(f"{flag} {path}: {problem}")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write strict JSON (a non-finite number becomes null) through a temporary file and
    a rename: never a half-written result."""
    data, _ = nulled_non_finite(data)
    with atomic_output(path) as fh:
        json.dump(data, fh, indent=2, allow_nan=False)
        fh.write("\n")


@contextmanager
def exclusive(lock_path: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on ``lock_path`` (created if missing) for the block: one
    process at a time makes a cached file, the others wait and then find it made."""
    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
