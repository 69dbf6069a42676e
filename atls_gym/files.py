"""File helpers shared by every part of the pipeline: atomic writes and TOML reading with clear errors.

A write goes to a temporary file beside the target and is renamed over it, so a crash or a bad value
never leaves half a file under the final name.
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["atomic_write_text", "atomic_write_json", "save_figure", "read_toml", "toml_string", "cache_root",
           "file_sha256"]


def cache_root() -> Path:
    """Where ATLS-Gym keeps what it compiles (the simulator's kernels, the planner's NLP functions):
    ``$ATLS_GYM_CACHE`` if set, else ``$XDG_CACHE_HOME/atls_gym`` (``~/.cache/atls_gym``)."""
    root = os.environ.get("ATLS_GYM_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(xdg) / "atls_gym"


def file_sha256(path: str | os.PathLike[str]) -> str:
    """The hex SHA-256 of the file at ``path`` (read in 1 MiB blocks): the checksums kept beside the
    compiled libraries of the kernel and planner caches."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _tmp(path: str, suffix: str = "") -> str:
    return f"{path}.tmp-{os.getpid()}{suffix}"


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename: never half a file."""
    path = os.fspath(path)
    tmp = _tmp(path)
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def atomic_write_json(path: str | os.PathLike[str], data: Any) -> None:
    """``data`` as indented JSON, written atomically."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def save_figure(fig: Any, path: str | os.PathLike[str]) -> None:
    """Save a matplotlib figure (format from the extension) atomically."""
    path = os.fspath(path)
    tmp = _tmp(path, os.path.splitext(path)[1])
    try:
        fig.savefig(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def read_toml(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The TOML file at ``path``; an unreadable or invalid file raises ``ValueError`` naming it and ``what``
    it was meant to be (e.g. "boat parameter file")."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ValueError(f"cannot read {what} {name!r}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {name!r} is not valid TOML: {exc}") from exc


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string: JSON's escapes are TOML's, plus DEL (which JSON leaves as is)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")
