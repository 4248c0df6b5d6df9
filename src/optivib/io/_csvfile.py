"""Reading the CSV tables optivib and its users write: one reader, one set of one-line errors."""

from __future__ import annotations

import csv
import os
from pathlib import Path

from .._errors import OptivibError

__all__ = ["read_csv_rows"]


def read_csv_rows(path: str | os.PathLike, *, what: str = "", pad_short_rows: bool = False
                  ) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header (names stripped) and ``(file line, fields)`` of the non-blank rows of a CSV text file.

    Parameters
    ----------
    path : path
    what : str, optional
        What the file is, for the messages (``"vision"`` gives "vision file not found").
    pad_short_rows : bool, default False
        Pad rows with fewer fields than the header with empty strings (spreadsheets
        drop trailing empty cells); by default a row of another width is an error.

    Raises
    ------
    OptivibError
        One line naming the file (and the line): not found, a folder, empty, a row
        of the wrong width, not UTF-8 text or not CSV, unreadable.
    """
    path = Path(path)
    kind = f"{what} " if what else ""
    if not path.exists():
        raise OptivibError(f"{path}: {kind}file not found")
    if path.is_dir():
        raise OptivibError(f"{path}: is a folder, expected a {kind}CSV file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise OptivibError(f"{path}: empty file, expected a CSV header row")
            header = [h.strip() for h in header]
            width = len(header)
            rows = []
            for r in reader:
                if not r or all(not c.strip() for c in r):
                    continue
                if len(r) < width and pad_short_rows:
                    r = r + [""] * (width - len(r))
                if len(r) != width:
                    raise OptivibError(f"{path} line {reader.line_num}: {len(r)} fields, the header has {width}")
                rows.append((reader.line_num, r))
    except OSError as exc:
        raise OptivibError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise OptivibError(f"{path}: not a readable CSV text file ({exc})") from None
    return header, rows
