"""Open built pages of the documentation in headless Chromium and check what a reader would see.

    python docs/tools/check_site.py [SITE_DIR]        # default: site

For each checked page a copy with a small probe script is written beside it (so that relative
links resolve as in the page), loaded with ``chromium --headless --dump-dom`` and removed. The
probe waits for MathJax to finish and records, in the dumped DOM:

- the math: how many ``arithmatex`` elements the page has, how many MathJax rendered
  (``mjx-container`` holding an ``svg``), and MathJax errors (``merror``, ``data-mjx-error``);
- the images: every ``<img>``, whether it loaded (``complete`` and a natural width > 0).

It also checks that each ``<img src>`` of the static HTML is a PNG file in the site. The pages and
what each must show are in PAGES below. Exit code 0 if everything holds, 1 otherwise. No network
is used: the site serves its own MathJax and has no web fonts.
"""

from __future__ import annotations

import argparse
import html.parser
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# page -> (minimum rendered equations, minimum loaded images)
PAGES = {
    "concepts/index.html": (60, 0),
    "index.html": (5, 0),
    "tutorials/paper-arm/index.html": (3, 6),
    "tutorials/own-model/index.html": (5, 3),
    "getting-started/index.html": (0, 6),
    "gallery/dc-motor/index.html": (2, 4),
    "tutorials/campaign/index.html": (5, 3),
}

PROBE = """
<script>
(function () {
  function report() {
    var math = document.querySelectorAll('.arithmatex');
    var rendered = 0;
    document.querySelectorAll('mjx-container').forEach(function (c) { if (c.querySelector('svg')) rendered++; });
    var errors = document.querySelectorAll('merror, mjx-merror, [data-mjx-error]').length;
    var imgs = Array.prototype.map.call(document.querySelectorAll('article img'), function (i) {
      return {src: i.getAttribute('src'), loaded: i.complete && i.naturalWidth > 0, width: i.naturalWidth};
    });
    var out = document.createElement('pre');
    out.id = 'pm-check';
    out.textContent = JSON.stringify({math: math.length, rendered: rendered, errors: errors,
                                      mathjax: !!(window.MathJax && window.MathJax.version), images: imgs});
    document.body.appendChild(out);
  }
  window.addEventListener('load', function () {
    var p = (window.MathJax && window.MathJax.startup && window.MathJax.startup.promise) || Promise.resolve();
    p.then(report, report);
  });
})();
</script>
"""


def find_chromium() -> str:
    for name in (os.environ.get("CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    sys.exit("docs-check: no Chromium found; install it (Debian: apt-get install -y chromium) or set CHROMIUM")


def dump_dom(chromium: str, page: Path) -> str:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
               "--allow-file-access-from-files", "--virtual-time-budget=10000", "--dump-dom", page.as_uri()]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"chromium exited with {done.returncode}: {done.stderr[-2000:]}")
    return done.stdout


class _Images(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.srcs: list[str] = []
        self._article = 0

    def handle_starttag(self, tag, attrs):
        if tag == "article":
            self._article += 1
        if tag == "img" and self._article:
            self.srcs.append(dict(attrs).get("src", ""))

    def handle_endtag(self, tag):
        if tag == "article":
            self._article -= 1


def check_page(chromium: str, site: Path, rel: str, min_math: int, min_images: int) -> list[str]:
    page = site / rel
    if not page.is_file():
        return [f"{rel}: not built"]
    problems = []
    text = page.read_text(encoding="utf-8")
    parser = _Images()
    parser.feed(text)
    for src in parser.srcs:
        f = (page.parent / src).resolve()
        if not f.is_file():
            problems.append(f"{rel}: <img src={src!r}> has no file")
        elif f.read_bytes()[:8] != b"\x89PNG\r\n\x1a\n":
            problems.append(f"{rel}: {src} is not a PNG file")
    probe = page.with_name(f".pm-check-{os.getpid()}.html")
    probe.write_text(text.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    try:
        dom = dump_dom(chromium, probe)
    finally:
        probe.unlink(missing_ok=True)
    m = re.search(r'<pre id="pm-check">(.*?)</pre>', dom, re.S)
    if not m:
        return problems + [f"{rel}: the probe did not report (the page's scripts did not finish)"]
    r = json.loads(html.unescape(m.group(1)))
    loaded = sum(1 for i in r["images"] if i["loaded"])
    print(f"{rel}: {r['rendered']}/{r['math']} equations rendered by MathJax, {r['errors']} errors; "
          f"{loaded}/{len(r['images'])} images loaded")
    if r["math"] and not r["mathjax"]:
        problems.append(f"{rel}: MathJax did not load")
    if r["rendered"] < max(min_math, r["math"]):
        problems.append(f"{rel}: {r['rendered']} of {r['math']} equations rendered (at least {min_math} expected)")
    if r["errors"]:
        problems.append(f"{rel}: {r['errors']} MathJax errors")
    for i in r["images"]:
        if not i["loaded"]:
            problems.append(f"{rel}: image {i['src']} did not load in the browser")
    if len(r["images"]) < min_images:
        problems.append(f"{rel}: {len(r['images'])} images, at least {min_images} expected")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", nargs="?", default="site", type=Path, help="the built site (default: site)")
    args = ap.parse_args(argv)
    if not (args.site / "index.html").is_file():
        sys.exit(f"docs-check: {args.site}/index.html not found; run `make docs` first")
    chromium = find_chromium()
    problems = []
    for rel, (min_math, min_images) in PAGES.items():
        problems += check_page(chromium, args.site.resolve(), rel, min_math, min_images)
    for p in problems:
        print("FAIL", p)
    print("docs-check:", "ok" if not problems else f"{len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
