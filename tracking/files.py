"""Writing output files safely: through a temporary file beside the target and a rename,
so a reader never sees a half-written file, and with ordinary permissions (``mkstemp``
makes 0600; results, policies and videos are the user's ordinary files)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from tracking.errors import UserError


def temp_beside(path: str | Path, suffix: str = ".tmp") -> Path:
    """A new empty temporary file in ``path``'s folder (created when missing)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    return Path(tmp)


def publish(tmp: str | Path, path: str | Path) -> None:
    """Give ``tmp`` the permissions of an ordinary new file and rename it to ``path``."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


@contextmanager
def atomic_output(path: str | Path, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Open a temporary file for writing (``open_kwargs`` as for ``open``); on success it
    replaces ``path``, on any error it is removed and ``path`` is left as it was."""
    tmp = temp_beside(path)
    try:
        with open(tmp, mode, **open_kwargs) as fh:
            yield fh
        publish(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def check_outputs(paths: dict[str, str | None], force: bool) -> None:
    """Before any work: refuse to overwrite a user's existing file without ``--force``, to
    write two outputs to one path, or to write where no file can be made (the folder is
    created when missing, as writing would)."""
    seen: dict[Path, str] = {}
    for flag, path in paths.items():
        if path is None:
            continue
        p = Path(path)
        key = p.resolve()
        if key in seen:
            raise UserError(f"{flag} {path}: the same file as {seen[key]}")
        seen[key] = flag
        if p.is_dir():
            raise UserError(f"{flag} {path}: is a directory")
        if p.exists() and not force:
            raise UserError(f"{flag} {path}: file exists (pass --force to overwrite)")
        parent = p.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{flag} {path}: cannot create the folder {parent}: "
                            f"{exc.strerror or exc}") from None
        if not os.access(parent, os.W_OK | os.X_OK):
            raise UserError(f"{flag} {path}: the folder {parent} is not writable")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON through a temporary file and a rename: never a half-written result."""
    with atomic_output(path) as fh:
        json.dump(data, fh, indent=2)
        fh.write("\n")
