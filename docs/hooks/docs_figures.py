"""Helpers for the executed code blocks of the documentation (imported by them, not part of passivempc).

``show(figure_or_dict)`` saves matplotlib figures as PNG files beside the page being built and
prints ``<figure>`` tags for them; ``show_file(path)`` does the same for a PNG file written by the
command line; ``table(rows, header)`` prints a Markdown table.
"""

from __future__ import annotations

import html
import inspect
import shutil
from pathlib import Path

SITE_DIR: Path | None = None  # set by the build hook
PAGE_DIR: Path | None = None  # the folder of the page being rendered, inside the site
PAGE: str = ""


def _emit(text: str) -> None:
    """Print into the page: markdown-exec captures the ``print`` of the block's own namespace."""
    frame = inspect.currentframe()
    while frame is not None and frame.f_globals.get("__name__") == __name__:
        frame = frame.f_back
    out = frame.f_globals.get("print", print) if frame is not None else print
    out(text)


def _target(name: str) -> Path:
    if PAGE_DIR is None:
        raise RuntimeError("docs_figures.show() runs only inside the MkDocs build (the hook sets the page folder)")
    PAGE_DIR.mkdir(parents=True, exist_ok=True)
    return PAGE_DIR / name


def _figure_tag(name: str, caption: str) -> str:
    cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
    return f'<figure class="pm-figure"><img src="{html.escape(name)}" alt="{html.escape(caption or name)}">{cap}</figure>'


def show(figures, name: str | None = None, caption: str = "", *, dpi: int = 100) -> None:
    """Save one Figure (``name`` required) or a ``{filename: Figure}`` dict; print the image tags."""
    if isinstance(figures, dict):
        items = list(figures.items())
    else:
        if name is None:
            raise ValueError("show(fig, name): give the file name of a single figure")
        items = [(name, figures)]
    tags = []
    for fname, fig in items:
        fig.savefig(_target(fname), dpi=dpi)
        tags.append(_figure_tag(fname, caption if len(items) == 1 else (fig.axes[0].get_title() if fig.axes else fname)))
    _emit("\n" + "\n".join(tags) + "\n")


def show_file(path, caption: str = "") -> None:
    """Copy a PNG written elsewhere (e.g. by ``passivempc robot``) beside the page; print its tag."""
    path = Path(path)
    shutil.copyfile(path, _target(path.name))
    _emit("\n" + _figure_tag(path.name, caption) + "\n")


def table(rows, header) -> None:
    """Print rows as a Markdown table (numbers formatted with 4 significant digits)."""

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    _emit("\n".join(lines) + "\n")
