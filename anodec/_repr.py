"""Short reprs and Jupyter HTML for the result containers (``DesignResult``, ``Trial``, ...).

Plain helpers on numbers and strings: this module imports nothing of ``anodec``, so every module may use it.
The thumbnails draw on a bare :class:`matplotlib.figure.Figure` with the Agg canvas: matplotlib is imported
only when one is drawn, pyplot's figure list and the global backend are left alone.
"""

from __future__ import annotations

import base64
import html
import io
import math
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["num", "span", "html_summary", "thumbnail"]


def num(x: Any, digits: int = 4) -> str:
    """``x`` as a short plain number (``np.float64(1.5)`` -> ``1.5``; ``nan``, ``inf`` as words)."""
    x = float(x)
    return f"{x:.{digits}g}" if math.isfinite(x) else str(x)


def span(a: np.ndarray) -> str:
    """``[min, max]`` of an array in short numbers (``[]`` when empty)."""
    a = np.asarray(a, float)
    return f"[{num(np.nanmin(a))}, {num(np.nanmax(a))}]" if a.size and not np.isnan(a).all() else "[]"


def html_summary(title: str, rows: Sequence[tuple[str, str]], image: str | None = None) -> str:
    """A small HTML block: a bold title, a two-column table of ``rows`` and, if given, the ``<img>`` beside it."""
    cells = "".join(f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(k)}</th>"
                    f"<td style='text-align:left'>{html.escape(v)}</td></tr>" for k, v in rows)
    table = f"<table>{cells}</table>"
    body = (f"<div style='display:flex;gap:1em;align-items:flex-start'>{table}<div>{image}</div></div>"
            if image else table)
    return f"<div><b>{html.escape(title)}</b>{body}</div>"


def thumbnail(draw: Callable[[Any], None], *, size: tuple[float, float] = (4.2, 1.8), dpi: int = 72,
              alt: str = "thumbnail") -> str | None:
    """``draw(figure)`` on a new small figure; the figure as an inline base64 PNG ``<img>``, None without matplotlib."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - matplotlib is a dependency; the repr does without it
        return None
    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    try:
        draw(fig)
        for ax in fig.axes:
            ax.tick_params(labelsize=6, which="both")
            ax.xaxis.label.set_fontsize(7)
            ax.yaxis.label.set_fontsize(7)
            ax.title.set_fontsize(7)
        fig.tight_layout(pad=0.3)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        fig.clear()  # a bare Figure is in no pyplot list: clearing it is all the closing it needs
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f"<img src='data:image/png;base64,{data}' alt='{html.escape(alt)}'/>"
