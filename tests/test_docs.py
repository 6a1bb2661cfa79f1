"""The documentation builds with every tutorial executed (``mkdocs build --strict``), and its pages
hold their figures. About 60 s on 2 cores (so not marked slow); skipped when MkDocs is not installed (``pip install -e '.[docs]'``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("mkdocs", reason="MkDocs is not installed: pip install -e '.[docs]'")
for _plugin in ("material", "mkdocstrings", "markdown_exec", "pymdownx"):
    pytest.importorskip(_plugin, reason=f"{_plugin} (the docs extra) is not installed: pip install -e '.[docs]'")

# page -> figures it must show (file names written by its executed code)
PAGES = {
    "getting-started/index.html": ["fig3_q.png", "fig7_z_over_beta.png", "fig8_u.png"],
    "tutorials/paper-arm/index.html": ["fig3_q.png", "fig4_theta.png", "fig5_dq.png", "fig6_dtheta.png",
                                       "fig7_z_over_beta.png", "fig8_u.png"],
    "tutorials/own-model/index.html": ["own_states.png", "own_input.png", "own_z.png"],
    "tutorials/comparison/index.html": ["cmp_x3.png", "cmp_u.png", "cmp_z.png"],
    "tutorials/choosing-beta-gamma/index.html": ["cost_vs_beta.png"],
    "tutorials/terminal-sets/index.html": ["terminal_pos.png"],
    "tutorials/solvers/index.html": ["step_times.png"],
    "tutorials/hardware/index.html": ["hardware_loop.png"],
    "gallery/msd-chain/index.html": ["z_over_beta.png", "inputs.png"],
    "gallery/dc-motor/index.html": ["z_over_beta.png", "inputs.png"],
    "gallery/robot/index.html": ["fig3_q.png", "fig8_u.png"],
}


def test_docs_build(tmp_path):
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )
    assert done.returncode == 0, done.stdout[-5000:] + done.stderr[-5000:]
    for page, figures in PAGES.items():
        html = (site / page).read_text(encoding="utf-8")
        for fig in figures:
            assert f'src="{fig}"' in html, f"{page} does not show {fig}"
            png = (site / page).parent / fig
            assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{png} is not a PNG"
    # equations are marked for MathJax, which the site serves itself
    concepts = (site / "concepts/index.html").read_text(encoding="utf-8")
    assert concepts.count('class="arithmatex"') >= 60
    assert (site / "javascripts/mathjax/tex-svg.js").is_file()
    # every public name has its entry in the API reference
    import passivempc

    api = (site / "api/index.html").read_text(encoding="utf-8")
    missing = [n for n in passivempc.__all__ if not re.search(rf'id="passivempc\.{re.escape(n)}"', api)]
    assert not missing, f"not in the API reference: {missing}"
    # the benchmark and architecture pages include the repository's files
    assert "Where the time goes" in (site / "benchmarks/index.html").read_text(encoding="utf-8")
    assert "Public API" in (site / "architecture/index.html").read_text(encoding="utf-8")
