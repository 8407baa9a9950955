"""Argument checks shared by every ``dsg`` command: one error line, exit code 2, before any work.

The command modules (``dsg_env.cli.*``, and ``agents.commands`` above them) declare their options
with these ``type=`` functions, so a bad value is refused by argparse while the command line is
parsed: a negative seed, a ``1x1`` image, an output path that is a file or lies in a read-only
folder never reach hours of work. :class:`ArgParser` prints argparse's errors as one line, and
declares a command's options lazily when they need a heavy import. This module imports only the
standard library, so that ``dsg --help`` stays fast.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = [
    "MIN_IMAGE_SIDE",
    "ArgParser",
    "add_config_overrides",
    "assignment",
    "image_side",
    "image_size",
    "input_dir",
    "input_file",
    "int_at_least",
    "key_values",
    "non_negative_float",
    "non_negative_int",
    "output_dir",
    "output_file",
    "positive_float",
    "positive_int",
    "say_error",
]

MIN_IMAGE_SIDE = 16  # pixels; smaller images leave no object a mask and no SSIM window room


class ArgParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr (``prog: error: ...``), exit code 2.

    Subparsers made through ``add_subparsers`` inherit the class, so every command gets it.
    ``arguments=fn`` (e.g. ``sub.add_parser("run", help=..., arguments=fn)``) defers ``fn(parser)``,
    which adds the options, until the parser parses or prints its help: options whose choices come
    from a heavy module (the pipeline's method registry) cost nothing to commands that do not use them.
    """

    def __init__(self, *args, arguments=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._arguments = arguments

    def _declare(self) -> None:
        if self._arguments is not None:
            fn, self._arguments = self._arguments, None
            fn(self)

    def parse_known_args(self, args=None, namespace=None):
        self._declare()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._declare()
        return super().format_usage()

    def format_help(self) -> str:
        self._declare()
        return super().format_help()

    def error(self, message: str):
        say_error(self.prog, f"{message} (see {self.prog} --help)")
        self.exit(2)


def say_error(prog: str, message: object) -> None:
    """Print ``prog: error: message`` as one line on stderr (newlines in the message are folded)."""
    text = " ".join(str(message).split())
    print(f"{prog}: error: {text}", file=sys.stderr)


def _int(value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {value!r}") from None


def int_at_least(lo: int):
    """A ``type=`` that accepts integers ``>= lo``."""

    def parse(value: str) -> int:
        v = _int(value)
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    parse.__name__ = f"int>={lo}"  # argparse names the type in "invalid <name> value" messages
    return parse


non_negative_int = int_at_least(0)
positive_int = int_at_least(1)


def _float_where(ok, what: str):
    """A ``type=`` that accepts numbers for which ``ok(v)`` holds (``what`` names them in the error)."""

    def parse(value: str) -> float:
        try:
            v = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {value!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value!r}")
        return v

    parse.__name__ = what
    return parse


positive_float = _float_where(lambda v: v > 0, "a positive number")
non_negative_float = _float_where(lambda v: v >= 0, "a number >= 0")


def key_values(items, option: str = "--env") -> dict:
    """``KEY=VALUE`` items (e.g. repeated ``--env``) as a dict; a VALUE is JSON when it parses, else text.

    Raises:
        ValueError: an item without ``=`` or without a key (one line naming ``option``).
    """
    import json

    out = {}
    for it in items or []:
        key, sep, val = str(it).partition("=")
        if not sep or not key:
            raise ValueError(f"{option}: expected KEY=VALUE, got {it!r}")
        try:
            out[key] = json.loads(val)
        except ValueError:
            out[key] = val
    return out


def image_side(value: str) -> int:
    """An image width or height in pixels, at least :data:`MIN_IMAGE_SIDE`."""
    v = _int(value)
    if v < MIN_IMAGE_SIDE:
        raise argparse.ArgumentTypeError(f"image sides must be >= {MIN_IMAGE_SIDE} pixels, got {v}")
    return v


def image_size(value: str) -> tuple[int, int]:
    """``WxH`` (e.g. ``320x240``) -> ``(W, H)``, each side at least :data:`MIN_IMAGE_SIDE`."""
    w, sep, h = str(value).lower().partition("x")
    if not (sep and w.strip().isdigit() and h.strip().isdigit()):
        raise argparse.ArgumentTypeError(f"--size must look like 320x240, got {value!r}")
    W, H = int(w), int(h)
    if min(W, H) < MIN_IMAGE_SIDE:
        raise argparse.ArgumentTypeError(f"image sides must be >= {MIN_IMAGE_SIDE} pixels, got {W}x{H}")
    return W, H


def _can_write_in(folder: Path) -> bool:
    """Whether a folder can be created inside ``folder`` (tried, not guessed: root ignores mode bits
    but not a read-only mount)."""
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".dsg-write-check-", dir=folder))
    except OSError:
        return False
    return True


def _existing_ancestor(p: Path) -> Path:
    q = p.absolute()
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def _check_creatable(p: Path, what: str) -> None:
    """``p`` does not exist yet: the nearest existing folder above it must be a writable folder."""
    q = _existing_ancestor(p)
    if not q.is_dir():
        raise argparse.ArgumentTypeError(f"cannot create {what} {p}: {q} is a file, not a folder")
    if not _can_write_in(q):
        raise argparse.ArgumentTypeError(f"cannot create {what} {p}: {q} is not writable")


def output_dir(value: str) -> Path:
    """An output folder: an existing writable folder, or a path that can be created."""
    p = Path(value).expanduser()
    if p.exists():
        if not p.is_dir():
            raise argparse.ArgumentTypeError(f"{p} is a file, not a folder: choose a folder for the output")
        if not _can_write_in(p):
            raise argparse.ArgumentTypeError(f"output folder {p} is not writable")
        return p
    _check_creatable(p, "the output folder")
    return p


def output_file(value: str) -> Path:
    """An output file path (an existing folder is accepted: the command writes a named file inside it)."""
    p = Path(value).expanduser()
    if p.is_dir():
        return output_dir(value)
    if p.exists():
        if not os.access(p, os.W_OK) or not _can_write_in(p.parent):
            raise argparse.ArgumentTypeError(f"output file {p} is not writable")
        return p
    _check_creatable(p, "the output file")
    return p


def input_dir(value: str) -> Path:
    """An existing folder to read."""
    p = Path(value).expanduser()
    if not p.exists():
        raise argparse.ArgumentTypeError(f"folder not found: {p}")
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} is a file, not a folder")
    return p


def input_file(value: str) -> Path:
    """An existing file to read."""
    p = Path(value).expanduser()
    if not p.exists():
        raise argparse.ArgumentTypeError(f"file not found: {p}")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} is a folder, not a file")
    return p


def assignment(value: str) -> str:
    """A ``--set`` item: ``dotted.path=VALUE`` (the path is checked against the configuration by the command)."""
    path, sep, _ = value.partition("=")
    if not sep or not all(k.strip() for k in path.split(".")):
        raise argparse.ArgumentTypeError(f"expected PATH=VALUE, e.g. map.optim.iterations=20, got {value!r}")
    return value


def add_config_overrides(p: argparse.ArgumentParser) -> None:
    """``--set PATH=VALUE`` (repeatable): a field of the run's ``DSGConfig`` by its dotted path."""
    p.add_argument("--set", dest="overrides", action="append", default=[], type=assignment, metavar="PATH=VALUE",
                   help="set a DSGConfig field by its dotted path, e.g. --set map.optim.iterations=20 "
                        "(VALUE is JSON or text; repeatable; checked before any work)")
