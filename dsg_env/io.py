"""The project's one atomic file writer and JSON conversion (bottom layer: every layer may import it).

Every writer puts the bytes into a temporary file in the target's folder, flushes and (by default)
fsyncs it, then ``os.replace``-s it onto the target, so a reader never sees a half written file and
a failed write leaves the old file untouched.

The temporary file is created with ``os.open(..., O_CREAT | O_EXCL, 0o666)``, so the kernel applies
the process umask as for any ``open()``: a file ends up ``0o666 & ~umask`` (``0644`` under the usual
``022``), readable by a group or a container like any other file of the user. (``tempfile.mkstemp``
creates ``0600`` files, which made every dataset, cache and map private.)

:func:`jsonable` is the one conversion of numpy scalars / arrays, paths, tuples and objects with a
``to_dict`` into plain JSON types.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "fsync_dir",
    "json_default",
    "jsonable",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]

PathLike = str | os.PathLike


def _create_temp(path: Path, suffix: str = ".tmp") -> tuple[int, str]:
    """An exclusive new file beside ``path``, mode ``0o666`` minus the umask (applied by the kernel)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"could not create a temporary file beside {path}")


def fsync_dir(folder: PathLike) -> None:
    """fsync a folder so a rename inside it survives a crash (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: PathLike, fsync: bool = True, suffix: str = ".tmp") -> Iterator[str]:
    """A temporary file path beside ``path`` for a writer that wants a file name (open3d, ``np.savez``).

    The file exists (empty, umask-respecting mode) when the block starts; the block writes it; on a
    clean exit it is fsynced (``fsync=True``) and renamed onto ``path``; on an exception it is removed
    and ``path`` is left as it was. Parent folders are created. ``suffix`` ends the temporary name
    (a writer that picks its format by the extension needs the target's).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path, suffix)
    os.close(fd)
    try:
        yield tmp
        if fsync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes_atomic(path: PathLike, data: bytes, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` through a temp file in the same folder and a rename.

    Args:
        path: target file; parent folders are created.
        data: the bytes.
        fsync: flush the temp file to disk before the rename (crash safety; slower).

    Returns:
        The target path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text_atomic(path: PathLike, text: str, fsync: bool = True) -> Path:
    """UTF-8 text version of :func:`write_bytes_atomic`."""
    return write_bytes_atomic(path, text.encode("utf-8"), fsync=fsync)


def _convert(o: Any) -> Any:
    """One non-container object as a JSON type, or ``o`` itself when there is nothing to convert."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "to_dict") and not isinstance(o, type):
        return o.to_dict()
    return o


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars / arrays, paths, tuples and ``to_dict`` objects as plain JSON types.

    Dict keys become strings; anything else unknown is returned as is (``json.dumps`` names it).
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    y = _convert(x)
    return x if y is x else jsonable(y)


def json_default(o: Any) -> Any:
    """``default=`` hook of ``json.dumps`` doing what :func:`jsonable` does; TypeError for the rest."""
    y = _convert(o)
    if y is o:
        raise TypeError(f"object of type {type(o).__name__} is not JSON serialisable")
    return y


def write_json_atomic(path: PathLike, obj: Any, indent: int | None = 1, sort_keys: bool = True,
                      fsync: bool = True, **dumps_kwargs) -> Path:
    """Serialise ``obj`` (numpy arrays/scalars, paths and objects with ``to_dict`` allowed) atomically.

    NaN and inf are refused (``allow_nan=False``): they are not JSON and would not read back.
    Keys are sorted by default so the same content gives the same bytes; a final newline is added.

    Raises:
        ValueError: naming the file, when ``obj`` holds NaN / inf.
    """
    try:
        text = json.dumps(obj, indent=indent, sort_keys=sort_keys, default=json_default, allow_nan=False,
                          **dumps_kwargs)
    except ValueError as e:
        raise ValueError(f"{path}: cannot write JSON: {e}") from e
    return write_text_atomic(path, text + "\n", fsync=fsync)
