"""Shared click options and argument helpers of the ``optivib`` commands.

Helpers raise :class:`optivib.OptivibError` (one line naming the argument)
rather than click's multi-line usage errors, so every bad input ends the same
way: ``optivib <command>: error: <message>``, exit status 1.
"""

from __future__ import annotations

import glob
import os
import re
from pathlib import Path

from .._errors import OptivibError
from ..io import IMAGE_SUFFIXES, natural_sort_key
from ..io._atomic import check_creatable, ensure_output_dir

__all__ = ["IMAGE_SUFFIXES", "check_output_file", "expand_images", "make_output_file_folder", "natural_key"]

_GLOB_CHARS = re.compile(r"[*?\[]")


def natural_key(path: str | os.PathLike) -> tuple:
    """Sort key that orders numbers by value: ``img2`` before ``img10`` (:func:`optivib.io.natural_sort_key`).

    >>> sorted(["v10.png", "v9.png", "V1.png"], key=natural_key)
    ['V1.png', 'v9.png', 'v10.png']
    """
    return natural_sort_key(os.fspath(path))


def expand_images(items, *, what: str = "IMAGES") -> list[Path]:
    """Expand image arguments: files, folders (their image files) and glob patterns.

    Each argument expands to its files in natural order (``jpeg5`` before
    ``jpeg10``); arguments keep their order and a file named twice is used
    once.  Folders are not searched recursively (use ``dir/**/*.png``).
    Patterns are expanded here, so quoting them (or a shell without
    globbing) works too.

    Raises
    ------
    OptivibError
        A path that does not exist, a pattern matching nothing, a folder with
        no images, or no arguments at all.
    """
    out: list[Path] = []
    seen: set[str] = set()

    def add(p: Path) -> None:
        key = os.path.normcase(os.path.abspath(p))
        if key not in seen:
            seen.add(key)
            out.append(p)

    for item in items:
        text = os.path.expanduser(os.fspath(item))
        p = Path(text)
        if p.is_dir():
            files = sorted((f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")
                            and f.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)
            if not files:
                raise OptivibError(f"{text}: folder contains no image files "
                                   f"(expected e.g. .png, .jpg, .tif)")
            for f in files:
                add(f)
        elif p.is_file():
            add(p)
        elif _GLOB_CHARS.search(text):
            matches = sorted((Path(m) for m in glob.glob(text, recursive=True) if os.path.isfile(m)),
                             key=natural_key)
            if not matches:
                raise OptivibError(f"{text}: no files match this pattern")
            for m in matches:
                add(m)
        else:
            raise OptivibError(f"{text}: image file not found")
    if not out:
        raise OptivibError(f"{what}: no images given")
    return out


def check_output_file(path: str | os.PathLike, option: str = "-o") -> Path:
    """Check, before any expensive work, that ``path`` can be written; create nothing.

    ``path`` must not be a folder, and its folder must exist or be creatable
    (its nearest existing parent a writable folder), as for the commands that
    write a folder (:func:`optivib.io.check_output_dir`).  The folder is made
    by :func:`make_output_file_folder` when the results are written, so a
    command that fails leaves no empty folder behind.  (A file at ``path`` is
    overwritten later, atomically.)

    Raises
    ------
    OptivibError
        Naming the option and the path.
    """
    p = Path(os.path.expanduser(os.fspath(path)))
    if p.is_dir():
        raise OptivibError(f"{option} {p}: is a folder, expected a file name")
    check_creatable(p.parent, f"{option} {p}")
    return p


def make_output_file_folder(path: Path) -> Path:
    """Create the folder of an output file checked by :func:`check_output_file`; return ``path``."""
    ensure_output_dir(path.parent)
    return path
