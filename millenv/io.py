"""Atomic file writes, the one writer of the project: a killed run never leaves a half-written
file, and readers see the old file or the new one.  Also the one file digest (model files in
resume settings and evaluation folders)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable


def atomic_write(path: str | os.PathLike, writer: Callable[[str], None]) -> None:
    """Call ``writer(tmp_path)`` then rename the temporary file onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        writer(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)        # mkstemp creates 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    def w(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
    atomic_write(path, w)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def file_digest(path: str | os.PathLike) -> str:
    """The SHA-1 hex digest of a file's bytes, read in 1 MiB blocks (a model zip can be large)."""
    import hashlib
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_out_dir(path: str | os.PathLike, name: str = "--out") -> Path:
    """ValueError naming ``name`` if ``path`` or one of its parents is a file (nothing created)."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists() and not q.is_dir():
            raise ValueError(f"{name} {p}: {q} exists and is not a directory")
    return p


def prepare_out_dir(path: str | os.PathLike, name: str = "--out") -> Path:
    """Create the output directory ``path`` (and its parents) before any work starts, or raise a
    ValueError naming ``name`` when that is impossible (a file in the way, no permission)."""
    p = check_out_dir(path, name)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{name} {p}: cannot create the directory ({e.strerror or e})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{name} {p}: the directory is not writable")
    return p


def command_line(module: str, argv: "list[str] | tuple[str, ...] | None") -> str:
    """The command a report was made with, as a user types it: ``python -m MODULE ARGS``
    (``argv`` None: this process's own arguments).  A report names it in its first line, so that
    every results table says how to make it again."""
    import shlex
    import sys
    args = list(sys.argv[1:] if argv is None else argv)
    return " ".join(["python", "-m", module, *(shlex.quote(str(a)) for a in args)])


def command_header(module: str, argv: "list[str] | tuple[str, ...] | None") -> str:
    """:func:`command_line` as a report's first line (a Markdown comment, invisible when rendered)."""
    return f"<!-- {command_line(module, argv)} -->\n"
