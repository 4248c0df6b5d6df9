"""Atomic file output: write to a temporary name in the same folder, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from .._errors import OptivibError

__all__ = ["atomic_path", "atomic_write", "check_creatable", "check_output_dir", "check_writable",
           "ensure_output_dir"]


def _file_mode() -> int:
    """The mode a newly created file gets (0o666 less the umask); ``mkstemp`` itself uses 0o600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _publish(tmp, path) -> None:
    os.chmod(tmp, _file_mode())
    os.replace(tmp, path)


def ensure_output_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) if needed and check that it is writable.

    Raises
    ------
    OptivibError
        If the folder cannot be created or written to.
    """
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OptivibError(f"{p}: cannot create output folder ({exc.strerror or exc})") from None
    if not p.is_dir():
        raise OptivibError(f"{p}: output path exists and is not a folder")
    check_writable(p, f"{p}: output folder")
    return p


def check_output_dir(path: str | os.PathLike) -> Path:
    """Check, before the long work, that ``path`` is a writable folder or can be created as one; create
    nothing (:func:`ensure_output_dir` creates it when the results are written, so a command that fails
    leaves no empty folder behind).

    Raises
    ------
    OptivibError
        ``path`` is a file, or its nearest existing parent is not a writable folder.
    """
    p = Path(os.path.expanduser(os.fspath(path)))
    if p.exists() and not p.is_dir():
        raise OptivibError(f"{p}: output path exists and is not a folder")
    check_creatable(p, str(p))
    return p


def check_creatable(folder: Path, what: str) -> None:
    """Raise ``OptivibError("<what>: ...")`` unless ``folder`` is a writable folder, or can be created as
    one (its nearest existing parent is a writable folder); create nothing."""
    if folder.is_dir():
        check_writable(folder, f"{what}: output folder" + ("" if what == str(folder) else f" {folder}"))
        return
    parent = folder.absolute()
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OptivibError(f"{what}: cannot create output folder ({parent} is not a folder)")
    check_writable(parent, f"{what}: cannot create output folder: {parent}")


def check_writable(folder: Path, what: str) -> None:
    """Raise ``OptivibError("<what> is not writable (...)")`` unless a file can be created in ``folder``."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".optivib-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OptivibError(f"{what} is not writable ({exc.strerror or exc})") from None


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kwargs):
    """Open a temporary file next to ``path``; rename it to ``path`` on success.

    On an exception inside the ``with`` block the temporary file is removed and
    ``path`` is left untouched, so a reader never sees a half-written file.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_write(d / "a.txt") as f:
    ...     _ = f.write("hello")
    >>> (d / "a.txt").read_text()
    'hello'
    """
    path = Path(path)
    if "b" not in mode:
        open_kwargs.setdefault("encoding", "utf-8")
        if "newline" not in open_kwargs:
            open_kwargs["newline"] = ""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as exc:
        raise OptivibError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, mode, **open_kwargs) as f:
            yield f
        _publish(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_path(path: str | os.PathLike):
    """Context manager yielding a temporary path; renamed to ``path`` on success.

    For writers that want a file name rather than a file object
    (``matplotlib.savefig``, ``cv2.FileStorage``).  The temporary name keeps
    the suffix of ``path`` so format detection by extension still works.
    """
    return _AtomicPath(Path(path))


class _AtomicPath:
    def __init__(self, path: Path):
        self.path = path
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.part.", suffix=self.path.suffix,
                                       dir=self.path.parent)
        except OSError as exc:
            raise OptivibError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        assert self.tmp is not None
        if exc_type is None:
            _publish(self.tmp, self.path)
        else:
            with contextlib.suppress(OSError):
                self.tmp.unlink()
        return False
