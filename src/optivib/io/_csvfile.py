"""Reading and writing the CSV tables optivib and its users write: one reader, one set of one-line errors.

:func:`csv_records` is the one place a CSV file is split by the standard library's
:mod:`csv` (quoted fields, blank and comment rows skipped, file line numbers);
:func:`read_csv_rows` adds the header and the row-width check, with a one-line
:class:`OptivibError` naming the file and the line for anything wrong.
:func:`read_csv_columns` gives the same table by column (:class:`CsvColumns`), with a
fast path: a plain file (no quotes, blank rows, comment rows or rows of another width)
is checked with a few vectorised scans and its numeric columns are parsed in C, by
:mod:`pyarrow.csv` when pyarrow is installed and by :func:`numpy.loadtxt` otherwise,
only the columns asked for (text columns are split on demand).  Any other file goes
through :func:`read_csv_rows`, and any cell the C parsers do not read is converted
cell by cell, so a bad file gets the same messages either way.
:func:`write_csv_table` writes a table with one printf operation per row, the bytes
:class:`csv.writer` would write.
"""

from __future__ import annotations

import codecs
import csv
import io
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["RAGGED", "CsvColumns", "csv_records", "first_failure", "mask_of", "match_words", "read_csv_columns",
           "read_csv_rows", "write_csv_table"]

#: a row of nothing but separators and blanks, between two line ends (the precise reader skips it)
_BLANK_ROW = re.compile(r"\n(?:[^\S\n]|,)*\n")


def _check_path(path: Path, what: str) -> None:
    kind = f"{what} " if what else ""
    if not path.exists():
        raise OptivibError(f"{path}: {kind}file not found")
    if path.is_dir():
        raise OptivibError(f"{path}: is a folder, expected a {kind}CSV file")


def csv_records(path: str | os.PathLike, text: str | None = None, *, comment: str | None = None
                ) -> Iterator[tuple[int, list[str]]]:
    """``(file line, fields)`` of the rows of a CSV file that are not blank (nor comments).

    The one place a CSV file is split by the standard library: quoted fields may hold
    separators, quotes and line ends; the line is the file line the row ends on
    (``csv.reader.line_num``: a row without quoted line ends is on one line).

    Parameters
    ----------
    path : path
        The file, read as UTF-8 (a byte-order mark is skipped) unless ``text`` is given;
        named in the messages.
    text : str, optional
        The file's text, when the caller has read it.
    comment : str, optional
        A row whose first field starts with this (after blanks) is skipped, like a blank row.

    Raises
    ------
    OptivibError
        One line naming the file: unreadable, not UTF-8 text, not CSV.
    """
    path = Path(path)
    try:
        with (io.StringIO(text, newline="") if text is not None
              else open(path, newline="", encoding="utf-8-sig")) as f:
            reader = csv.reader(f)
            for r in reader:
                if not r or all(not c.strip() for c in r) \
                        or (comment is not None and r[0].lstrip().startswith(comment)):
                    continue
                yield reader.line_num, r
    except OSError as exc:
        raise OptivibError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise OptivibError(f"{path}: not a readable CSV text file ({exc})") from None


#: what a reader does with a row of another width than the header
RAGGED = ("error", "pad", "fit")


def read_csv_rows(path: str | os.PathLike, *, what: str = "", text: str | None = None, comment: str | None = None,
                  ragged: str = "error") -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header (names stripped) and ``(file line, fields)`` of the non-blank rows of a CSV text file.

    Blank rows (and comment rows, :func:`csv_records`) are skipped, before the header too.

    Parameters
    ----------
    path : path
    what : str, optional
        What the file is, for the messages (``"vision"`` gives "vision file not found").
    text : str, optional
        The file's text, when the caller has read it (then ``path`` only names the file).
    comment : str, optional
        Skip rows whose first field starts with this (e.g. ``"#"``).
    ragged : {"error", "pad", "fit"}, default "error"
        A row of another width than the header: an error; ``"pad"``: short rows are
        padded with empty strings (spreadsheets drop trailing empty cells), long rows
        are an error; ``"fit"``: kept, for a caller that words its own message
        (returned as read here; :func:`read_csv_columns` pads or cuts them to the
        header's width and gives each row's width in :attr:`CsvColumns.n_fields`).

    Raises
    ------
    OptivibError
        One line naming the file (and the line): not found, a folder, empty, a row
        of the wrong width, not UTF-8 text or not CSV, unreadable.
    """
    _check_ragged(ragged)
    _, header, rows = _read_rows(Path(path), what, text, comment, ragged)
    return header, rows


def _check_ragged(ragged: str) -> None:
    if ragged not in RAGGED:
        raise ValueError(f"ragged={ragged!r}: expected one of {', '.join(RAGGED)}")


def _read_rows(path: Path, what: str, text: str | None, comment: str | None, ragged: str
               ) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """:func:`read_csv_rows`, with the file line of the header first."""
    if text is None:
        _check_path(path, what)
    records = csv_records(path, text, comment=comment)
    first = next(records, None)
    if first is None:
        raise OptivibError(f"{path}: empty file, expected a CSV header row")
    header = [h.strip() for h in first[1]]
    width = len(header)
    rows = []
    for line, r in records:
        if len(r) < width and ragged == "pad":
            r = r + [""] * (width - len(r))
        if len(r) != width and ragged != "fit":
            raise OptivibError(f"{path} line {line}: {len(r)} fields, the header has {width}")
        rows.append((line, r))
    return first[0], header, rows


class CsvColumns:
    """A CSV table by column: the result of :func:`read_csv_columns`.

    Attributes
    ----------
    path : Path
        File read.
    header : list of str
        Column names, stripped.
    header_line : int
        File line of the header.
    line : (n,) ndarray of int
        File line of each data row.
    n_fields : (n,) ndarray of int
        Number of fields of each data row (the header's width unless ``ragged="fit"``).
    fast : bool
        True when the file took the fast path (for benchmarks and tests).
    """

    def __init__(self, path: Path, header: list[str], header_line: int, line: np.ndarray, n_fields: np.ndarray,
                 *, text: str | None = None, data: bytes | None = None, rows: list[list[str]] | None = None):
        self.path, self.header, self.header_line, self.line, self.n_fields = path, header, header_line, line, n_fields
        self.fast = rows is None
        self._text = text          # fast path: the file's text (\n line ends), for numpy.loadtxt
        self._data = data          # ... and as UTF-8, for pyarrow.csv
        self._rows = rows          # precise reader: the fields of every row, as wide as the header
        self._lines: list[str] | None = None  # fast path: the data lines, split on demand
        self._floats: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._cells: dict[str, list[str]] = {}

    def __len__(self) -> int:
        return int(self.line.shape[0])

    def _index(self, name: str) -> int:
        try:
            return self.header.index(name)
        except ValueError:
            raise OptivibError(f"{self.path}: no column {name!r}; available: {', '.join(self.header)}") from None

    def text(self, name: str) -> list[str]:
        """The cells of column ``name`` as written (not stripped)."""
        if name not in self._cells:
            k = self._index(name)
            if self._rows is not None:
                self._cells[name] = [r[k] for r in self._rows]
            else:
                self._cells[name] = [s.split(",")[k] for s in self._data_lines()]
        return self._cells[name]

    def cell(self, name: str, row: int) -> str:
        """The cell of column ``name`` in data row ``row`` (0 = first), as written."""
        k = self._index(name)
        return self._rows[row][k] if self._rows is not None else self._data_lines()[row].split(",")[k]

    def groups(self, name: str) -> dict[str, np.ndarray]:
        """The values of column ``name`` (in the order they first appear) and the data rows holding each."""
        per_row = np.asarray(self.text(name), dtype=object)
        return {v: np.flatnonzero(per_row == v) for v in dict.fromkeys(per_row)}

    def _data_lines(self) -> list[str]:
        if self._lines is None:
            self._lines = self._text.split("\n")[1:len(self) + 1]
        return self._lines

    def floats(self, name: str) -> np.ndarray:
        """Column ``name`` as float64: NaN where the cell is blank (:meth:`blank`) or not a number (:meth:`bad`)."""
        return self._converted(name)[0]

    def blank(self, name: str) -> np.ndarray:
        """(n,) bool: the cells of column ``name`` that are empty or blank."""
        return self._converted(name)[1]

    def bad(self, name: str) -> np.ndarray:
        """Ascending indices of the rows whose cell in column ``name`` is neither blank nor a number."""
        return self._converted(name)[2]

    def checked(self, columns: Sequence[tuple[str, tuple | None]], rows: np.ndarray | None = None
                ) -> list[np.ndarray]:
        """Columns of the data rows ``rows``, checked in the order a row-by-row reader reads the cells.

        Parameters
        ----------
        columns : sequence of (str, None or (true, false))
            A column name and how its cells read: None, a number (a blank cell is NaN);
            two collections of lower-case words, a 1/0 flag (True for a word of ``true``).
        rows : (m,) int ndarray, optional
            Data rows to read (default: all).

        Returns
        -------
        list of (m,) ndarray
            float64 for a number column, bool for a flag column.

        Raises
        ------
        OptivibError
            At the first bad cell of the first row that holds one (in a row, in the order
            of ``columns``): ``"<file> line N: column 'x' is 'abc', expected a number"``,
            or ``"...; expected 1 or 0"`` for a flag.
        """
        rows = np.arange(len(self)) if rows is None else rows
        self.parse([name for name, words in columns if words is None])
        out, failing = [], []
        for name, words in columns:
            if words is None:
                out.append(self.floats(name)[rows])
                bad = self.bad(name)
            else:
                flags, bad = match_words(self.text(name), *words)
                out.append(flags[rows])
            failing.append(mask_of(bad, len(self))[rows])
        first = first_failure(failing)
        if first is not None:
            i, (name, words) = int(rows[first[0]]), columns[first[1]]
            expected = ", expected a number" if words is None else "; expected 1 or 0"
            raise OptivibError(f"{self.path} line {self.line[i]}: column {name!r} is {self.cell(name, i)!r}{expected}")
        return out

    def parse(self, names: Sequence[str]) -> None:
        """Convert columns ``names`` to numbers in one C pass, where the file took the fast path.

        :meth:`floats` then returns them without parsing again.  A column with a blank
        or non-numeric cell is left to :meth:`floats`, which converts it cell by cell.
        """
        todo = [n for n in dict.fromkeys(names) if n not in self._floats]
        if not todo or self._text is None or not len(self):
            return
        try:
            columns = _plain_numbers(self._text, self._data, [self._index(n) for n in todo], len(self.header))
        except ValueError:  # a blank or non-numeric cell in one of them: find which, column by column
            if len(todo) > 1:
                for n in todo:
                    self.parse([n])
            return
        clean = np.zeros(len(self), bool), np.empty(0, np.intp)
        self._floats.update((n, (v, *clean)) for n, v in zip(todo, columns))

    def _converted(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.parse([name])
        if name not in self._floats:
            self._floats[name] = _cells_to_floats(self.text(name))
        return self._floats[name]


def _pyarrow_csv():
    """:mod:`pyarrow.csv` if pyarrow is installed (``optivib[parquet]``), else None."""
    try:
        import pyarrow.csv
    except ImportError:
        return None
    return pyarrow.csv


def _plain_numbers(text: str, data: bytes, ks: list[int], width: int) -> list[np.ndarray]:
    """Columns ``ks`` of a plain CSV text (:func:`_fast_split`; ``data``: as UTF-8) as float64, parsed in C.

    By :mod:`pyarrow.csv` (multi-threaded) when it is installed, else by
    :func:`numpy.loadtxt`; both parse exactly what :func:`float` parses (correctly
    rounded), except that pyarrow also reads ``nan(...)``, so its NaN cells are checked.

    Raises
    ------
    ValueError
        When a cell of one of the columns is blank or not a number.
    """
    pc = _pyarrow_csv()
    if pc is None:
        return list(np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, usecols=ks, comments=None,
                               dtype=np.float64, ndmin=2).T.copy())
    import pyarrow as pa

    names = [f"c{k}" for k in range(width)]
    try:
        convert = pc.ConvertOptions(include_columns=[names[k] for k in ks],
                                    column_types={names[k]: pa.float64() for k in ks}, null_values=[],
                                    strings_can_be_null=False, quoted_strings_can_be_null=False)
        table = pc.read_csv(pa.py_buffer(data), read_options=pc.ReadOptions(skip_rows=1, column_names=names),
                            convert_options=convert)
    except pa.ArrowInvalid as exc:
        raise ValueError(str(exc)) from None
    columns = [table.column(names[k]).to_numpy() for k in ks]
    lines = None
    for k, v in zip(ks, columns):
        nan_rows = np.flatnonzero(np.isnan(v))
        if nan_rows.size:
            lines = text.split("\n")[1:] if lines is None else lines
            for i in nan_rows:
                float(lines[i].split(",")[k])  # a ValueError for what float() does not read
    return columns


def _cells_to_floats(cells: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(values, blank, bad rows)`` of text cells, the precise way (:func:`float` of the stripped cell)."""
    n = len(cells)
    try:
        return np.array(cells, dtype=np.float64), np.zeros(n, bool), np.empty(0, np.intp)
    except ValueError:
        pass
    out = np.full(n, np.nan)
    blank = np.zeros(n, bool)
    bad = []
    for i, text in enumerate(cells):
        s = text.strip()
        if s == "":
            blank[i] = True
            continue
        try:
            out[i] = float(s)
        except ValueError:
            bad.append(i)
    return out, blank, np.array(bad, dtype=np.intp)


def match_words(cells, true, false) -> tuple[np.ndarray, np.ndarray]:
    """Flags spelt as words: ``(flags, bad rows)``, ``flags`` True where the stripped, lower-case cell is in ``true``.

    Parameters
    ----------
    cells : sequence
        The cells (any objects: written as ``str``).
    true, false : collection of str
        The lower-case spellings of each value (e.g. ``{"1", "true"}`` and ``{"0", "false"}``).

    Returns
    -------
    flags : (n,) bool ndarray
    bad : ndarray of int
        Ascending indices of the cells that are in neither.
    """
    words = np.char.lower(np.char.strip(np.asarray([str(c) for c in cells], dtype=str)))
    flags = np.isin(words, list(true))
    return flags, np.flatnonzero(~flags & ~np.isin(words, list(false)))


def first_failure(masks: Sequence[np.ndarray]) -> tuple[int, int] | None:
    """``(row, check)`` of the first row failing one of the checks (``masks[check][row]`` True), or None.

    For readers that test the cells of a row in a fixed order and report the first
    failure in file order, as a row-by-row loop would.
    """
    failed = np.column_stack(masks)
    rows = np.flatnonzero(failed.any(axis=1))
    if not rows.size:
        return None
    return int(rows[0]), int(np.argmax(failed[rows[0]]))


def mask_of(rows: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool, True at ``rows``."""
    m = np.zeros(n, bool)
    m[rows] = True
    return m


def read_csv_columns(path: str | os.PathLike, *, what: str = "", text: str | None = None, comment: str | None = None,
                     ragged: str = "error") -> CsvColumns:
    """The table of a CSV text file by column, numeric columns parsed in C where the file allows it.

    The same table as :func:`read_csv_rows` (same header, rows, line numbers and errors):
    a file without quote characters, blank rows, comment rows, rows of another width,
    lone carriage returns or NUL bytes is split with :func:`numpy.loadtxt`; any other
    file is read by :func:`read_csv_rows`.  Numbers are parsed when asked for
    (:meth:`CsvColumns.floats`, :meth:`CsvColumns.parse`), only in the columns asked for.

    Parameters
    ----------
    path : path
    what, text, comment, ragged
        As in :func:`read_csv_rows`.

    Returns
    -------
    CsvColumns

    Raises
    ------
    OptivibError
        The messages of :func:`read_csv_rows`.
    """
    path = Path(path)
    if text is None:
        _check_path(path, what)
    _check_ragged(ragged)
    fast = _fast_split(path, text, comment)
    if fast is not None:
        header, n, fast_text, data = fast
        return CsvColumns(path, header, 1, np.arange(2, n + 2), np.full(n, len(header)), text=fast_text, data=data)
    header_line, header, numbered = _read_rows(path, what, text, comment, ragged)
    width = len(header)
    n_fields = np.array([len(r) for _, r in numbered], dtype=np.intp)
    rows = [r if len(r) == width else (r + [""] * width)[:width] for _, r in numbered]
    return CsvColumns(path, header, header_line, np.array([n for n, _ in numbered], dtype=np.intp), n_fields,
                      rows=rows)


def _blank(line: str) -> bool:
    return not line.replace(",", "").strip()


def _fast_split(path: Path, text: str | None, comment: str | None) -> tuple[list[str], int, str, bytes] | None:
    """``(header, number of data rows, text, its UTF-8 bytes)`` of a plain CSV file, or None (leave it to the
    precise reader).

    Plain: UTF-8, no quote character, no NUL byte, no carriage return but in CRLF line
    ends, no blank row (nor a blank first line), no ``comment`` character, every row as
    wide as the header.
    """
    if text is None:
        try:
            data = path.read_bytes()
        except OSError:
            return None
        if data.startswith(codecs.BOM_UTF8):
            data = data[len(codecs.BOM_UTF8):]
    else:
        data = text.encode("utf-8")
    if b'"' in data or b"\x00" in data or (comment is not None and comment.encode() in data):
        return None
    if b"\r" in data:
        if data.count(b"\r") != data.count(b"\r\n"):
            return None
        data = data.replace(b"\r\n", b"\n")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    head = text[:text.find("\n")] if "\n" in text else text
    tail = text[text.rfind("\n") + 1:]
    if _blank(head) or (tail and _blank(tail)) or _BLANK_ROW.search(text):
        return None
    # separators per line, in C: the positions of the commas between the line ends
    buf = np.frombuffer(data, np.uint8)
    ends = np.flatnonzero(buf == ord("\n"))
    if tail:
        ends = np.r_[ends, buf.size]
    if ends.size < 2:
        return None
    commas = np.diff(np.searchsorted(np.flatnonzero(buf == ord(",")), ends), prepend=0)
    if np.any(commas != head.count(",")):
        return None
    return [h.strip() for h in head.split(",")], int(ends.size - 1), text, data


#: rows formatted per write by :func:`write_csv_table`
_WRITE_CHUNK_ROWS = 65536


def write_csv_table(f, header: Sequence[str], columns: Sequence, formats: Sequence[str], *,
                    missing: str = "nan") -> None:
    """Write a header row and the rows of ``columns`` to the text file ``f``, as :class:`csv.writer` would.

    Each row is formatted by one printf-style operation (``"%.9g,%.9g,%d,%s\\n" % row``),
    so a table of a million rows takes a second rather than several.

    Parameters
    ----------
    f : text file
        Open for writing (``newline=""`` or as :func:`optivib.io.atomic_write` opens it).
    header : sequence of str
        Column names.
    columns : sequence of (n,) array_like
        The columns, all of one length.
    formats : sequence of str
        One printf conversion per column: a float conversion (``"%.9g"``, ``"%.6f"``, ...),
        ``"%d"`` (integers, booleans as 0/1) or ``"%s"`` (text, quoted where :mod:`csv`
        would quote it).
    missing : str, default "nan"
        What a non-finite value of a float column is written as (``""``: an empty cell;
        written as it is, not quoted).
    """
    csv.writer(f, lineterminator="\n").writerow(header)
    cells = []
    formats = list(formats)
    for i, (col, spec) in enumerate(zip(columns, formats, strict=True)):
        if spec == "%s":
            text = [str(v) for v in col]
            quote = {v: _csv_cell(v) for v in set(text) if _csv_cell(v) != v}
            cells.append([quote.get(v, v) for v in text] if quote else text)
        elif spec == "%d":
            cells.append(np.asarray(col).astype(np.int64).tolist())
        else:
            x = np.asarray(col, dtype=np.float64)
            finite = np.isfinite(x)
            if finite.all() or missing == "nan":  # printf writes NaN as nan
                cells.append(np.where(finite, x, np.nan).tolist())
            else:  # formatted here, the missing ones replaced
                cells.append([spec % v if ok else missing for v, ok in zip(x.tolist(), finite.tolist())])
                formats[i] = "%s"
    row = ",".join(formats) + "\n"
    rows = list(zip(*cells))
    for i in range(0, len(rows), _WRITE_CHUNK_ROWS):
        f.write("".join(map(row.__mod__, rows[i:i + _WRITE_CHUNK_ROWS])))


def _csv_cell(text: str) -> str:
    """``text`` as :class:`csv.writer` writes it in a row of several cells (quoted when it holds a comma,
    quote or line end)."""
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow([text, ""])
    return out.getvalue()[:-2]
