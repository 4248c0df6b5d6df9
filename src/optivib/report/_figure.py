"""Figures without pyplot: an Agg canvas per figure, checked output path, atomic save."""

from __future__ import annotations

from pathlib import Path

from .._errors import OptivibError

__all__ = ["new_figure", "save_figure", "figure_format"]


def new_figure(figsize: tuple[float, float], path=None):
    """A constrained-layout :class:`matplotlib.figure.Figure` on its own Agg canvas.

    When ``path`` is given its format (from the suffix, default PNG) and
    folder are checked first, so a bad path fails before any drawing.

    Returns
    -------
    fig : matplotlib.figure.Figure
    fmt : str
        Format to save in (``"png"``, ``"pdf"``, ``"svg"``, ...).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    fmt = "png"
    if path is not None:
        path = Path(path)
        fmt = path.suffix.lstrip(".").lower() or "png"
        if fmt not in canvas.get_supported_filetypes():
            raise OptivibError(f"{path}: unsupported figure format '.{fmt}' (expected e.g. .png, .pdf, .svg)")
        if not path.parent.is_dir():
            raise OptivibError(f"{path}: output folder {path.parent} does not exist")
    return fig, fmt


def save_figure(fig, path, fmt: str = "png", dpi: int = 120) -> None:
    """Write ``fig`` to ``path`` atomically (temporary name, then rename)."""
    from ..io import atomic_path

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi)


def figure_format(path, option: str = "--plot") -> str:
    """The figure format of ``path``'s suffix (default ``png``), checked against what matplotlib writes.

    Raises
    ------
    OptivibError
        An unsupported suffix, naming ``option`` and the file.
    """
    from pathlib import Path

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from .._errors import OptivibError

    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    if fmt not in FigureCanvasAgg.get_supported_filetypes():
        raise OptivibError(f"{option} {path}: unsupported figure format '.{fmt}' (expected e.g. .png, .pdf, .svg)")
    return fmt

