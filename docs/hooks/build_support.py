"""MkDocs hooks: let the executed code blocks save their figures next to the page being built.

The tutorials' ``python exec="on"`` blocks (markdown-exec) call :func:`docs_figures.show`, which
writes PNG files into the built site beside the current page's ``index.html`` and prints the
``<img>`` tags. This hook tells that module where the site is and which page is being rendered,
and makes it importable. Nothing is written into ``docs/``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import docs_figures  # noqa: E402

# the code blocks run in this process: one BLAS thread, no GUI backend (as the Makefile sets)
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

_start: dict[str, float] = {}


def on_config(config, **kwargs):
    docs_figures.SITE_DIR = Path(config.site_dir)
    return config


def on_page_markdown(markdown, page, config, files, **kwargs):
    dest = Path(page.file.dest_uri).parent
    docs_figures.PAGE_DIR = Path(config.site_dir) / dest
    docs_figures.PAGE = page.file.src_uri
    _start[page.file.src_uri] = time.perf_counter()
    return markdown


def on_page_content(html, page, config, files, **kwargs):
    took = time.perf_counter() - _start.pop(page.file.src_uri, time.perf_counter())
    if took > 1.0:
        import logging

        logging.getLogger("mkdocs.hooks.build_support").info("%s: code blocks ran in %.1f s", page.file.src_uri, took)
    return html
