"""Deterministic figure files: the same figure gives the same bytes.

Every figure the toolchain writes (sweep heatmaps and gain lines, simulate
responses, the report's images) goes through :func:`figure_bytes`, so the
output formats, the metadata that is left out (timestamps, software
version) and the fixed SVG id salt are defined once.
"""

from __future__ import annotations

import contextlib
import io

__all__ = ["PLOT_FORMATS", "STYLE", "figure_bytes", "pyplot", "style"]

#: Output formats of ``--plot-format`` (matplotlib backends Agg, SVG, PDF).
PLOT_FORMATS = ("png", "svg", "pdf")

# Metadata matplotlib would otherwise fill with the time of the run or its
# version string; None drops the key.
_METADATA = {
    "png": {"Software": None},
    "svg": {"Date": None, "Creator": None},
    "pdf": {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None},
}

#: Readable defaults for every figure: a screen or a printed A4 page.
STYLE = {
    "font.size": 10.0,
    "axes.titlesize": 11.0,
    "axes.labelsize": 10.0,
    "xtick.labelsize": 9.0,
    "ytick.labelsize": 9.0,
    "legend.fontsize": 9.0,
    "figure.titlesize": 12.0,
    # SVG element ids are hashes salted with this instead of a random uuid.
    "svg.hashsalt": "calib",
    "svg.fonttype": "path",
    "pdf.fonttype": 42,
    "path.simplify": True,
}


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def style():
    """Context in which figures are built and saved with :data:`STYLE`."""
    plt = pyplot()
    with plt.rc_context(STYLE):
        yield plt


def figure_bytes(fig, fmt: str = "png", dpi: float = 100.0) -> bytes:
    """The figure as ``fmt`` bytes, without timestamps or version strings; closes it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    fmt : {"png", "svg", "pdf"}
    dpi : float
        Pixels per inch of the PNG (vector formats ignore it), 1/in.

    Raises
    ------
    ValueError
        ``fmt`` is not one of :data:`PLOT_FORMATS`.
    """
    if fmt not in PLOT_FORMATS:
        raise ValueError(f"plot format must be one of {', '.join(PLOT_FORMATS)} (got {fmt!r})")
    plt = pyplot()
    buf = io.BytesIO()
    try:
        with plt.rc_context(STYLE):
            fig.savefig(buf, format=fmt, dpi=dpi, metadata=_METADATA[fmt])
    finally:
        plt.close(fig)
    return buf.getvalue()
