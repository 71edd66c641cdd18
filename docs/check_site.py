"""Check that the built documentation works offline, statically and in a browser.

Usage (docs/check.sh runs it after the build)::

    python docs/check_site.py docs/_build/html            # static check + browser check
    python docs/check_site.py docs/_build/html --static   # static check only

The static check reads every built HTML page and CSS file and fails if any of
them loads something from another host: a ``<script src>``, ``<link href>``,
``<img src>``, ``<iframe>``, ``<source>``, a CSS ``url(...)`` or ``@import``,
or an inline script that names an http(s) address. Hyperlinks (``<a href>``)
are allowed: following one is the reader's choice, the page works without it.

The browser check opens a few key pages from disk (``file://``, as a student
who downloaded the site would) in headless Chromium through chromedriver
(Debian packages ``chromium`` and ``chromium-driver``; the Python package
``selenium`` from the docs extra) and fails unless

* MathJax has typeset every formula (no raw ``\\(``/``\\[`` left, no
  ``mjx-merror``) and its fonts are loaded,
* the console has no errors (a missing script or font is one),
* the page made no request to any host (only ``file:``/``data:`` URLs),
* the animation player's buttons show their icons (notebook 5),
* at phone width (390 px), no code block, cell output or display formula runs
  off the page: each fits, wraps, or scrolls inside a box that fits (the page
  itself never scrolls sideways), and the wide matrix of the closed-loop
  vehicle's page does scroll.

It saves a screenshot of each page next to the site
(``<out>/../screenshots/``). Where no browser is installed it says so and
exits 0 after the static check, except under ``CI=true``, where the browser
is part of the job (``.ci/run`` installs it) and a missing one is an error.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

# The pages rendered in the browser: one with much display math, a notebook
# with the animation player, a notebook with inline math, the front page.
KEY_PAGES = (
    "index.html",
    "blocks/quadrotor.html",
    "blocks/reference_controller.html",
    "notebooks/01_one_quadrotor.html",
    "notebooks/05_chapter5_experiment.html",
    "solutions/02_graphs_and_consensus_solutions.html",  # skipped when the solutions are withheld
)
PHONE_PAGES = KEY_PAGES + (
    "blocks/closed_loop_vehicle.html",  # a matrix twice the phone's width
    "notebooks/06_build_your_own.html",  # long code lines and printed outputs
)
"""Pages checked at phone width (:data:`PHONE_WIDTH`)."""
PHONE_WIDTH = 390  # [px] CSS width of a common phone
PAGE_BUDGET_MB = 3.0  # the largest page allowed (notebook 5 was 4.96 MB with its animations)

_EXTERNAL = re.compile(r"^\s*(?:[a-z][a-z0-9+.-]*:)?//", re.I)  # http://, https://, //host
_URL_IN_TEXT = re.compile(r"(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}[^\s\"')]*", re.I)
_CSS_URL = re.compile(r"""url\(\s*['"]?([^'")]+)['"]?\s*\)|@import\s+['"]([^'"]+)['"]""", re.I)
_RESOURCE_ATTRS = {
    "script": ("src",),
    "link": ("href",),
    "img": ("src", "srcset"),
    "iframe": ("src",),
    "frame": ("src",),
    "embed": ("src",),
    "object": ("data",),
    "source": ("src", "srcset"),
    "track": ("src",),
    "video": ("src", "poster"),
    "audio": ("src",),
    "input": ("src",),
    "image": ("href", "xlink:href"),  # SVG
    "use": ("href", "xlink:href"),
}


def _is_external(url: str) -> bool:
    return bool(_EXTERNAL.match(url)) and not url.strip().lower().startswith(("data:", "file:"))


class _PageScanner(HTMLParser):
    """Collect every reference by which a page would load something from another host."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.found: list[str] = []
        self._in = None  # "script" or "style" while inside one

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for name in _RESOURCE_ATTRS.get(tag, ()):
            value = attrs.get(name) or ""
            for url in value.split(",") if name == "srcset" else [value]:
                url = url.strip().split(" ")[0]
                if url and _is_external(url):
                    self.found.append(f"<{tag} {name}={url!r}>")
        style = attrs.get("style") or ""
        self._check_css(style, f"<{tag} style>")
        if tag in ("script", "style") and not attrs.get("src"):
            self._in = tag

    def handle_endtag(self, tag):
        if tag == self._in:
            self._in = None

    def handle_data(self, data):
        if self._in == "style":
            self._check_css(data, "<style>")
        elif self._in == "script":
            for url in _URL_IN_TEXT.findall(data):
                self.found.append(f"<script> names {url!r}")

    def _check_css(self, text, where):
        for match in _CSS_URL.finditer(text):
            url = match.group(1) or match.group(2)
            if _is_external(url):
                self.found.append(f"{where} url({url!r})")


def static_check(site: Path) -> list[str]:
    """Every external reference of the built site, as 'page: what' lines."""
    problems = []
    for page in sorted(site.rglob("*.html")):
        scanner = _PageScanner()
        scanner.feed(page.read_text(encoding="utf-8", errors="replace"))
        problems += [f"{page.relative_to(site)}: {what}" for what in scanner.found]
    for css in sorted(site.rglob("*.css")):
        scanner = _PageScanner()
        scanner._check_css(css.read_text(encoding="utf-8", errors="replace"), "css")
        problems += [f"{css.relative_to(site)}: {what}" for what in scanner.found]
    for page in KEY_PAGES:
        path = site / page
        if path.exists() and path.stat().st_size > PAGE_BUDGET_MB * 1e6:
            problems.append(
                f"{page}: {path.stat().st_size / 1e6:.2f} MB, more than the "
                f"{PAGE_BUDGET_MB} MB budget (fewer or smaller embedded frames or figures)"
            )
    return problems


# ---------------------------------------------------------------- browser
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1280,1600",
    "--hide-scrollbars",
)

_WAIT_FOR_MATH = """
const done = arguments[arguments.length - 1];
const finish = () => document.fonts.ready.then(() => done({
  mathjax: typeof MathJax !== "undefined" && !!MathJax.startup,
  containers: document.querySelectorAll("mjx-container").length,
  errors: document.querySelectorAll("mjx-merror").length,
  raw: Array.from(document.querySelectorAll(".math, .mjx-raw"))
        .filter(e => !e.querySelector("mjx-container") && /\\\\[\\(\\[]|\\\\begin/.test(e.textContent))
        .map(e => e.textContent.slice(0, 60)),
  fonts: Array.from(document.fonts).filter(f => f.status === "error").map(f => f.family),
  mjxFonts: Array.from(document.fonts).filter(f => /^MJXc?-?TEX|^MJXZERO/i.test(f.family) && f.status === "loaded").length,
  players: Array.from(document.querySelectorAll(".anim-buttons button")).map(b => {
      const icon = b.querySelector("svg"); const r = icon && icon.getBoundingClientRect();
      return r ? r.width * r.height : 0; }),
}));
if (typeof MathJax === "undefined" || !MathJax.startup) {
  // the page has no math, or MathJax failed to load: report what is there
  setTimeout(finish, 200);
} else {
  MathJax.startup.promise.then(finish, e => done({failed: String(e)}));
}
"""


_PHONE_CHECK = """
const done = arguments[arguments.length - 1];
const check = () => {
  const width = window.innerWidth;
  const article = document.querySelector("article") || document.body;
  const scroller = e => {  // the nearest box inside the article that scrolls sideways
    for (let a = e; a && a !== article; a = a.parentElement) {
      if (/(auto|scroll)/.test(getComputedStyle(a).overflowX)) return a;
    }
    return null;
  };
  const cut = [], scrolled = [];
  for (const e of document.querySelectorAll("pre, mjx-container[display='true']")) {
    const box = e.getBoundingClientRect();
    if (box.width === 0) continue;
    const wide = e.scrollWidth > e.clientWidth + 1 || box.right > width + 1;
    if (!wide) continue;
    const wraps = /pre-wrap|break-spaces/.test(getComputedStyle(e).whiteSpace);
    const s = scroller(e);
    const ok = wraps || (s && s.getBoundingClientRect().right <= width + 1
                         && s.scrollWidth > s.clientWidth);
    (ok ? scrolled : cut).push(e.tagName.toLowerCase() + ": "
                                + (e.textContent || "").trim().slice(0, 40));
  }
  let page = document.scrollingElement.scrollWidth;  // or a container of the article
  for (let a = article; a; a = a.parentElement) page = Math.max(page, a.scrollWidth);
  done({width: width, page: page, cut: cut,
        scrolled: scrolled.length,
        wideMath: scrolled.filter(t => t.startsWith("mjx")).length});
};
if (typeof MathJax !== "undefined" && MathJax.startup) {
  MathJax.startup.promise.then(check, check);
} else {
  setTimeout(check, 200);
}
"""


def phone_check(site: Path, driver) -> list[str]:
    """Problems of :data:`PHONE_PAGES` at :data:`PHONE_WIDTH`: content that runs off."""
    problems = []
    driver.set_window_size(PHONE_WIDTH, 844)
    for page in PHONE_PAGES:
        path = site / page
        if not path.exists():
            continue  # reported by the main check (solutions may be withheld)
        driver.get(path.resolve().as_uri())
        state = driver.execute_async_script(_PHONE_CHECK)
        if state["width"] > PHONE_WIDTH + 20:
            problems.append(f"{page}: the window is {state['width']} px, not a phone's")
        if state["page"] > state["width"] + 1:
            problems.append(
                f"{page}: at {state['width']} px the page is {state['page']} px wide "
                "(it scrolls sideways)"
            )
        problems += [f"{page}: at {state['width']} px cut off: {what}" for what in state["cut"]]
        if page == "blocks/closed_loop_vehicle.html" and not state["wideMath"]:
            problems.append(f"{page}: its wide matrix should scroll at {state['width']} px")
        print(
            f"  phone: {page}: {state['scrolled']} wide blocks scroll in their box, "
            f"{len(state['cut'])} cut off"
        )
    return problems


def find_browser():
    """(chromium, chromedriver) paths, or None with the reason."""
    chromium = next(
        (
            shutil.which(b)
            for b in ("chromium", "chromium-browser", "google-chrome")
            if shutil.which(b)
        ),
        None,
    )
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401
    except ImportError:
        return None, "the Python package selenium is missing (pip install -e '.[docs]')"
    if not chromium or not driver:
        return (
            None,
            "chromium and chromedriver are not installed (apt-get install chromium chromium-driver)",
        )
    return (chromium, driver), ""


def browser_check(site: Path, shots: Path, chromium: str, driver_path: str) -> list[str]:
    import tempfile

    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    problems = []
    shots.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fb-chromium-") as profile:
        options = webdriver.ChromeOptions()
        options.binary_location = chromium
        for flag in CHROMIUM_FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--user-data-dir={profile}")
        options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
        driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
        try:
            driver.set_script_timeout(60)
            for page in KEY_PAGES:
                path = site / page
                if not path.exists():
                    if not page.startswith("solutions/"):
                        problems.append(f"{page}: not built")
                    continue
                driver.get_log("browser"), driver.get_log("performance")  # the last page's
                start = time.perf_counter()
                driver.get(path.resolve().as_uri())
                state = driver.execute_async_script(_WAIT_FOR_MATH)
                seconds = time.perf_counter() - start
                shot = shots / (page.replace("/", "__")[:-5] + ".png")
                driver.save_screenshot(str(shot))
                if state.get("players"):  # and one of the first animation player
                    driver.execute_script(
                        "window.scrollTo(0, document.querySelector('.animation')"
                        ".getBoundingClientRect().top + window.scrollY - 200)"
                    )
                    time.sleep(0.5)  # let it paint
                    driver.save_screenshot(str(shot.with_name(shot.stem + "_player.png")))
                found = _judge(page, state, driver)
                problems += found
                print(
                    f"  browser: {page}: {state.get('containers', 0)} formulas typeset, "
                    f"{len(found)} problems, {seconds:.1f} s"
                )
            problems += phone_check(site, driver)
        finally:
            driver.quit()
    return problems


def _judge(page: str, state: dict, driver) -> list[str]:
    problems = []
    if "failed" in state:
        problems.append(f"{page}: MathJax failed: {state['failed']}")
    has_math = 'class="math' in (driver.page_source or "")
    if has_math:
        if not state.get("mathjax"):
            problems.append(f"{page}: has math but MathJax did not load")
        elif state["containers"] == 0:
            problems.append(f"{page}: has math but MathJax typeset nothing")
        if state.get("raw"):
            problems.append(f"{page}: raw TeX left: {state['raw'][:3]}")
        if state.get("errors"):
            problems.append(f"{page}: {state['errors']} MathJax errors (mjx-merror)")
        if state.get("containers") and not state.get("mjxFonts"):
            problems.append(f"{page}: MathJax's fonts did not load")
    if state.get("fonts"):
        problems.append(f"{page}: fonts failed to load: {state['fonts']}")
    if "05_" in page:
        players = state.get("players") or []
        if not players:
            problems.append(f"{page}: no animation player found")
        elif min(players) <= 0:
            problems.append(f"{page}: an animation button has no visible icon")
    for entry in driver.get_log("browser"):
        if entry.get("level") == "SEVERE":
            problems.append(f"{page}: console error: {entry.get('message')}")
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message.get("method") != "Network.requestWillBeSent":
            continue
        url = message["params"]["request"]["url"]
        if not url.startswith(("file:", "data:", "blob:", "about:", "chrome:")):
            problems.append(f"{page}: requested {url}")
    return problems


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("--")]
    site = Path(args[0] if args else "docs/_build/html").resolve()
    if not (site / "index.html").exists():
        print(f"docs: {site} has no index.html: build the site first (bash docs/check.sh)")
        return 2
    problems = static_check(site)
    pages = len(list(site.rglob("*.html")))
    largest = max(site.rglob("*.html"), key=lambda p: p.stat().st_size)
    print(
        f"docs: static check of {pages} pages: {len(problems)} external references; "
        f"largest page {largest.relative_to(site)} {largest.stat().st_size / 1e6:.2f} MB"
    )
    if "--static" not in argv:
        found, reason = find_browser()
        if found is None:
            if os.environ.get("CI") == "true":
                problems.append(f"browser check: {reason}; CI must run it (.ci/run installs it)")
            else:
                print(f"docs: browser check skipped: {reason}. The static check ran.")
        else:
            shots = site.parent / "screenshots"
            problems += browser_check(site, shots, *found)
            print(f"docs: browser check of {len(KEY_PAGES)} pages done; screenshots in {shots}")
    for line in problems:
        print("  FAIL", line)
    if problems:
        print(f"docs: {len(problems)} problems: the site is not self-contained or does not render")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
