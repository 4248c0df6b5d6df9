"""The CSV reader: the fast (numpy) path gives exactly the table of the precise (csv module) reader."""

import io

import numpy as np
import pytest

from optivib._errors import OptivibError
from optivib.io import _csvfile as csvfile
from optivib.io._csvfile import read_csv_columns, read_csv_rows, write_csv_table

PLAIN = "t_s,ax,reason\n0.0,1.5,ok\n0.002,-2.25e-3,edge\n0.004,nan,ok\n"

CASES = {
    "plain": (PLAIN, True),
    "no final line end": (PLAIN.rstrip("\n"), True),
    "crlf": (PLAIN.replace("\n", "\r\n"), True),
    "bom": ("\ufeff" + PLAIN, True),
    "blanks around numbers": ("t_s, ax ,reason\n 0.0 , 1.5,ok\n0.002,2 ,ok\n", True),
    "empty cell": ("t_s,ax,reason\n0.0,,ok\n0.002,2,\n", True),
    "quoted": ('t_s,ax,reason\n0.0,1.5,"a, b"\n0.002,2,"two\nlines"\n', False),
    "blank rows": ("t_s,ax,reason\n\n0.0,1.5,ok\n , ,\n0.002,2,ok\n\n", False),
    "separator row": ("t_s,ax,reason\n0.0,1.5,ok\n,,\n0.002,2,ok\n", False),
    "lone cr": ("t_s,ax,reason\r0.0,1.5,ok\r0.002,2,ok\r", False),
    "text in a number column": ("t_s,ax,reason\n0.0,abc,ok\n0.002,2,ok\n", True),
    "what float() does not read": ("t_s,ax,reason\n0.0,nan(1),ok\n0.002,1_0,ok\n0.004,Infinity,ok\n", True),
}


@pytest.fixture(params=["pyarrow", "numpy"])
def backend(request, monkeypatch):
    """The C parser of the fast path: pyarrow.csv when installed, else numpy.loadtxt (both tested)."""
    if request.param == "pyarrow":
        pytest.importorskip("pyarrow")
    else:
        monkeypatch.setattr(csvfile, "_pyarrow_csv", lambda: None)
    return request.param


def _write(tmp_path, text, name="t.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8"))
    return p


@pytest.mark.parametrize("case", list(CASES))
def test_columns_are_the_rows_of_the_precise_reader(tmp_path, case, backend):
    text, fast = CASES[case]
    p = _write(tmp_path, text)
    header, rows = read_csv_rows(p)
    tab = read_csv_columns(p)
    assert tab.fast is fast
    assert tab.header == header and len(tab) == len(rows)
    assert list(tab.line) == [n for n, _ in rows]
    for k, name in enumerate(header):
        assert tab.text(name) == [r[k] for _, r in rows]
        assert [tab.cell(name, i) for i in range(len(rows))] == [r[k] for _, r in rows]
    tab.parse(["t_s", "ax"])
    assert np.array_equal(tab.floats("t_s"), [float(r[0]) for _, r in rows])
    cells = [r[1].strip() for _, r in rows]
    def number(c):
        try:
            return float(c) if c else np.nan
        except ValueError:
            return None

    assert np.array_equal(tab.floats("ax"), [np.nan if number(c) is None else number(c) for c in cells],
                          equal_nan=True)
    assert list(tab.blank("ax")) == [c == "" for c in cells]
    assert list(tab.bad("ax")) == [i for i, c in enumerate(cells) if number(c) is None]


def test_fast_path_numbers_equal_python_float(tmp_path, backend):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-12, 12, size=(500, 3))
    text = "a,b,c\n" + "".join(f"{float(r[0])!r},{r[1]:.17g},{r[2]:.6e}\n" for r in x)
    tab = read_csv_columns(_write(tmp_path, text))
    assert tab.fast
    tab.parse(["a", "b", "c"])
    for k, name in enumerate("abc"):
        assert np.array_equal(tab.floats(name), [float(r.split(",")[k]) for r in text.splitlines()[1:]])


@pytest.mark.parametrize("text, message", [
    ("", "empty file, expected a CSV header row"),
    ("a,b\n1,2\n3\n", "line 3: 1 fields, the header has 2"),
    ("a,b\n1,2,3\n", "line 2: 3 fields, the header has 2"),
])
def test_bad_files_get_the_precise_message(tmp_path, text, message):
    p = _write(tmp_path, text)
    with pytest.raises(OptivibError) as slow:
        read_csv_rows(p)
    with pytest.raises(OptivibError) as fast:
        read_csv_columns(p)
    expected = f"{p}: {message}" if message.startswith("empty") else f"{p} {message}"
    assert str(fast.value) == str(slow.value) == expected


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(OptivibError, match="vision file not found"):
        read_csv_columns(tmp_path / "nope.csv", what="vision")
    with pytest.raises(OptivibError, match="is a folder"):
        read_csv_columns(tmp_path)


def test_ragged_rows_padded_or_kept(tmp_path):
    p = _write(tmp_path, "a,b,c\n1,2\n3,4,5\n")
    tab = read_csv_columns(p, ragged="pad")
    assert tab.text("c") == ["", "5"] and list(tab.line) == [2, 3]
    with pytest.raises(OptivibError, match=r"line 2: 4 fields, the header has 3"):
        read_csv_columns(_write(tmp_path, "a,b,c\n1,2,3,4\n"), ragged="pad")
    tab = read_csv_columns(_write(tmp_path, "# note\na,b,c\n1,2,3,4\n\n5\n"), ragged="fit", comment="#")
    assert not tab.fast and tab.header_line == 2 and list(tab.line) == [3, 5]
    assert list(tab.n_fields) == [4, 1] and tab.text("c") == ["3", ""]


def test_text_given_and_comment_rows(tmp_path):
    text = "t_s,x\n0,1\n0.5,2\n"
    tab = read_csv_columns(tmp_path / "not-read.csv", text=text, comment="#")
    assert tab.fast and list(tab.floats("x")) == [1.0, 2.0] and tab.header_line == 1
    tab = read_csv_columns(tmp_path / "not-read.csv", text="#c\n" + text, comment="#")
    assert not tab.fast and tab.header_line == 2 and list(tab.line) == [3, 4]


def test_write_csv_table_is_what_csv_writer_writes():
    import csv
    import math

    t = np.array([0.0, 1 / 3, 2e-12, 1e17])
    v = np.array([np.nan, np.inf, -np.inf, -1.5])
    ok = np.array([True, False, True, False])
    why = ["ok", "a, b", 'say "x"', "line\nend"]
    out = io.StringIO()
    write_csv_table(out, ["t_s", "v", "valid", "reason"], (t, v, ok, why), ("%.9g", "%.9g", "%d", "%s"))
    ref = io.StringIO()
    w = csv.writer(ref, lineterminator="\n")
    w.writerow(["t_s", "v", "valid", "reason"])

    def g(x):
        return f"{x:.9g}" if math.isfinite(x) else "nan"

    w.writerows([g(a), g(b), str(int(c)), d] for a, b, c, d in zip(t, v, ok, why))
    assert out.getvalue() == ref.getvalue()


def test_write_csv_table_missing_and_empty_text():
    out = io.StringIO()
    write_csv_table(out, ["a", "b", "c"], ([1.0, np.nan], [np.inf, 2.5], ["", "x"]), ("%.3f", "%.10g", "%s"),
                    missing="")
    assert out.getvalue() == "a,b,c\n1.000,,\n,2.5,x\n"
