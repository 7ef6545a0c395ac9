"""The leaderboard's static site, loaded in a real browser: Debian's headless Chromium driven by Selenium.

The site is written from the shipped leaderboard.json into a temporary folder, with an archive page made
from the same board under another suite name (the archive code path, whatever older boards ship). A
missing chromium or chromium-driver fails these tests (``.ci/run`` installs both); nothing is skipped.
"""

from __future__ import annotations

import html
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest

from baselines.leaderboard import axis
from baselines.leaderboard.browser import WIDTHS, chromium, pixel_std, screenshot
from baselines.leaderboard.palette import colour
from baselines.leaderboard.site import (
    MIN_BAR,
    entry_commands,
    find_archives,
    interval_svg,
    page_name,
    task_svg,
    training_svg,
    write_site,
)

ROOT = Path(__file__).resolve().parents[1]
PAYLOAD = json.loads((ROOT / "leaderboard.json").read_text())
BOARDS = [PAYLOAD, *(json.loads(p.read_text()) for p in sorted((ROOT / "leaderboard").glob("*/leaderboard.json")))]
MAX_PAGES = 200  # a cap on the link crawl
# The shipped board's entries: leaderboard/entries, or an older suite's folder while its board is the main one.
ENTRIES = next(d for d in ("leaderboard/entries", f"leaderboard/{PAYLOAD['suite']}/entries")
               if (ROOT / d / PAYLOAD["methods"][0]["file"]).is_file())


# What the pages link to outside the site, from the repository's root: made visible in the fixture's copy.
LINKED = ("baselines", "docs", "leaderboard/entries", "leaderboard/models")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("board")
    for rel in LINKED:  # the site's links into the repository resolve as in a checkout
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).symlink_to(ROOT / rel, target_is_directory=True)
    for suite in ("pe-bench-v0", "pe-bench-v999"):  # an older and a newer suite's board: only the older is archived
        (root / "leaderboard" / suite).mkdir(parents=True)
        (root / "leaderboard" / suite / "leaderboard.json").write_text(json.dumps({**PAYLOAD, "suite": suite}))
    archives = {**find_archives(ROOT / "leaderboard", PAYLOAD["suite"]),
                **find_archives(root / "leaderboard", PAYLOAD["suite"])}
    assert "pe-bench-v0" in archives and "pe-bench-v999" not in archives
    out = root / "leaderboard" / "site"
    write_site(PAYLOAD, out, archives, entries=ENTRIES, figures=ROOT / "leaderboard" / "figures")
    return out


@pytest.fixture(scope="module", params=sorted(WIDTHS))
def browser(request, tmp_path_factory):
    width, height = WIDTHS[request.param]
    driver = chromium(width, height, tmp_path_factory.mktemp("profile"))
    driver.width_label = request.param
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def desktop(tmp_path_factory):
    driver = chromium(*WIDTHS["desktop"], tmp_path_factory.mktemp("profile"))
    yield driver
    driver.quit()


def _pages(site: Path) -> list[Path]:
    return sorted(site.glob("*.html"))


def _board_rows(driver) -> list[dict[str, str]]:
    heads = [th.text.strip() for th in driver.find_elements("css selector", "table.board thead th")]
    rows = []
    for tr in driver.find_elements("css selector", "table.board tbody tr"):
        if not tr.is_displayed():
            continue
        cells = tr.find_elements("tag name", "td")
        rows.append({h: c.get_attribute("data-v") for h, c in zip(heads, cells)} | {"_track": tr.get_attribute(
            "data-track"), "_priv": tr.get_attribute("data-priv")})
    return rows


def _click_header(driver, label: str) -> None:
    th = next(t for t in driver.find_elements("css selector", "table.board thead th") if t.text.strip() == label)
    th.find_element("tag name", "button").click()


# --- without a browser


def test_site_is_byte_identical_offline_and_covers_every_entry_and_task(site, tmp_path):
    again = tmp_path / "again"
    archives = {**find_archives(ROOT / "leaderboard", PAYLOAD["suite"]), **find_archives(site.parent, PAYLOAD["suite"])}
    write_site(json.loads(json.dumps(PAYLOAD)), again, archives, entries=ENTRIES,
               figures=ROOT / "leaderboard" / "figures")
    names = sorted(p.name for p in site.iterdir())
    assert names == sorted(p.name for p in again.iterdir())
    for name in names:
        assert (site / name).read_bytes() == (again / name).read_bytes(), name
    for m in PAYLOAD["methods"]:
        assert (site / page_name("entry", m["name"])).is_file()
    for t in PAYLOAD["test_seeds"]:
        assert (site / page_name("task", t)).is_file()
    assert (site / page_name("archive", "pe-bench-v0")).is_file()
    assert (site / "performance_profile.png").read_bytes() == (ROOT / "leaderboard" / "figures" /
                                                                "performance_profile.png").read_bytes()
    for f in (p for p in site.iterdir() if p.suffix != ".png"):  # nothing fetched from the network or outside
        text = f.read_text()
        assert not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", text.replace(
            'xmlns="http://www.w3.org/2000/svg"', "")), f.name
        assert "@import" not in text and "url(http" not in text, f.name
        assert not re.search(r"""src(?:set)?\s*=\s*["']?\.\./""", text), f"{f.name} loads from outside the site"
        # Links out of the site go to the repository's files (the entry, its models and code, the docs) only.
        for href in re.findall(r'href="(\.\./[^"#]*)', text):
            target = (site / href).resolve()
            assert target.exists(), (f.name, href)
            assert any(target.is_relative_to((site.parent.parent / rel).resolve()) for rel in LINKED), (f.name, href)


def test_entry_pages_hold_training_artefacts_and_commands_that_name_real_files(site):
    for m in PAYLOAD["methods"]:
        text = html.unescape((site / page_name("entry", m["name"])).read_text())
        commands = re.findall(r'<code class="(?:reproduce|verify)">(.*?)</code>', text, re.S)
        assert len(commands) == 2 and f"python evaluate.py --verify {ENTRIES}/{m['file']}" in commands[1]
        assert (ROOT / ENTRIES / m["file"]).is_file()
        models = re.findall(r"--model (\S+)", commands[0])
        assert len(models) == (m["runs"] if m["artefacts"] else 0), m["name"]
        assert all((ROOT / d).is_dir() for d in models), models
        for art in m["artefacts"]:
            for digest in art["sha256"].values():
                assert digest in text
        if m["training"]:
            for part in (m["training"]["algorithm"], m["training"]["hardware"], "teacher", "Wall time per run"):
                assert part in text, (m["name"], part)


def test_the_score_axis_is_linear_near_greedy_and_the_oracle_and_logarithmic_beyond():
    x = np.array([-250.0, -11.2, -1.6, -1.5, -0.3, 0.0, 1.0, 1.5, 2.0, 10.5])
    assert np.allclose(axis.unsquash(axis.squash(x)), x)
    assert np.all(np.diff(axis.squash(x)) > 0)
    inner = np.linspace(-axis.LINEAR, axis.LINEAR, 7)
    assert np.array_equal(axis.squash(inner), inner)
    assert -4 * axis.LINEAR < axis.squash(-250.0) < -2 * axis.LINEAR  # a few linear widths away, not 170
    for agg in axis.WINDOWS:
        assert axis.window(agg, []) == axis.WINDOWS[agg]
        lo, hi = axis.window(agg, [-11.2, 0.4, 10.5])
        assert lo < -11.2 and hi > 10.5
        ticks = axis.ticks(lo, hi)
        assert {0.0, 1.0} <= set(ticks) and all(lo <= t <= hi for t in ticks)
        gaps = np.diff(axis.squash(ticks))
        assert gaps.min() >= 0.12 * (axis.squash(hi) - axis.squash(lo)) - 1e-12


@pytest.mark.parametrize("stacked", [False, True])
@pytest.mark.parametrize("board", range(len(BOARDS)))
def test_the_interval_plot_shows_every_interval_inside_its_panel(board, stacked):
    payload = BOARDS[board]
    rows = [m for m in payload["methods"] if m["ranked"]]
    svg = interval_svg(payload, stacked=stacked)
    panels = [(float(x), float(x) + float(w)) for x, w in re.findall(
        r'<rect x="([\d.]+)" y="[\d.]+" width="([\d.]+)" height="[\d.]+" fill="none"', svg)]
    bars = [(float(a), float(b)) for a, b in re.findall(
        r'<line x1="([\d.]+)" y1="[\d.]+" x2="([\d.]+)" y2="[\d.]+" stroke="#[0-9a-f]{6}" stroke-opacity', svg)]
    assert len(panels) == 3 and len(bars) == 3 * len(rows)
    assert "<path" not in svg  # no arrow heads: nothing is cut at the panel's edge
    assert any(axis.far(m["IQM"]["point"]) for m in rows)  # the shipped boards have far rows (random actions)
    for k, (left, right) in enumerate(panels):
        for x1, x2 in bars[k * len(rows):(k + 1) * len(rows)]:
            assert left <= x1 < x2 <= right, (payload["suite"], k, x1, x2, left, right)
            assert x2 - x1 >= MIN_BAR - 0.11, (payload["suite"], k, x1, x2)  # a narrow one still shows its colour
    width = float(re.search(r'<svg [^>]*width="(\d+)"', svg).group(1))
    assert (width < 560) if stacked else (width > 1000)  # one panel wide on a phone, three side by side
    assert all(float(x) <= width for x in re.findall(r'<text x="([\d.]+)"[^>]*text-anchor="(?:start|middle)"', svg))
    for agg, (left, right) in zip(("IQM", "mean"), panels):
        # Readable where the methods are close: greedy (0) to the oracle (1) spans a sixth of the panel or more.
        x0, x1 = (float(re.search(rf'<text x="([\d.]+)" y="[\d.]+" text-anchor="middle" font-size="10">{t}</text>',
                                  svg[svg.index(f">{agg}<"):]).group(1)) for t in ("0", "1"))
        assert x1 - x0 >= (right - left) / 6, (payload["suite"], agg, x1 - x0)
    for m in rows:  # a far row's value is written beside it
        for agg in ("IQM", "mean", "optimality_gap"):
            if axis.far(m[agg]["point"]):
                assert html.escape(axis.label(m[agg]["point"], m[agg]["ci"])) in svg, (m["name"], agg)


def test_entry_pages_render_descriptions_and_fold_long_arguments(site):
    seen = 0
    for m in PAYLOAD["methods"]:
        text = (site / page_name("entry", m["name"])).read_text()
        desc = re.search(r"<dt>description</dt><dd>(.*?)</dd>", text, re.S).group(1)
        assert "`" not in desc, (m["name"], desc)  # docstring markup rendered, never shown raw
        if "``" in m["method"]["description"]:
            assert re.search(r"<code>[^<]+</code>", desc), desc
        kwargs = m["method"].get("task_kwargs")
        if not kwargs:
            continue
        seen += 1
        dd = re.search(r"<dt>per-task arguments</dt><dd>(.*?)</dd>", text, re.S).group(1)
        shown, folded = dd.split("<details>")
        assert "\n" not in shown and shown.count("<li>") + shown.count("<p>") <= len(kwargs) + 1, shown
        full = re.search(r"<pre[^>]*><code>(.*?)</code></pre>", folded, re.S).group(1)
        assert json.loads(html.unescape(full)) == kwargs  # the full values, folded away
    assert seen >= 2  # greedy's and the oracle's


def _lab(hex_colour: str) -> np.ndarray:
    """CIELAB (D65) of an sRGB ``#rrggbb``."""
    rgb = np.array([int(hex_colour[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ rgb
    f = np.cbrt(xyz / [0.95047, 1.0, 1.08883])
    f = np.where(xyz / [0.95047, 1.0, 1.08883] > 0.008856, f, 7.787 * xyz / [0.95047, 1.0, 1.08883] + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


@pytest.mark.parametrize("board", range(len(BOARDS)))
def test_the_shipped_entries_have_colours_far_apart(board):
    # Every pair of a board's entries, across tracks: at least 25 apart in CIELAB (ΔE*76), so that no two of the
    # profile's lines look alike (#b5651d and #a6761d were 13 apart).
    colours = {m["name"]: colour(m["name"], m["track"]) for m in BOARDS[board]["methods"]}
    assert len(colours) >= 6
    assert float(np.linalg.norm(_lab("#b5651d") - _lab("#a6761d"))) < 25  # the measure tells those apart
    for a in colours:
        for b in colours:
            if a < b:
                assert float(np.linalg.norm(_lab(colours[a]) - _lab(colours[b]))) >= 25, (a, b, colours[a], colours[b])


def test_the_profile_legend_reads_as_the_board_and_the_axis_holds_every_curve(site):
    from baselines.leaderboard.build import profile_figure

    fig = profile_figure(PAYLOAD)
    ax = fig.axes[0]
    legend = [t.get_text().rsplit(" (", 1)[0] for t in ax.get_legend().get_texts()]
    table = re.findall(r'<td data-v="([^"]+)" class="stick2">', (site / "index.html").read_text())
    ranked = {m["name"] for m in PAYLOAD["methods"] if m["ranked"]}
    assert legend == [n for n in table if n in ranked] and len(legend) == len(ranked) >= 10
    for line in ax.get_lines():  # every curve, the oracle's too, falls to 0 inside the axis
        assert line.get_ydata()[-1] == 0.0 and line.get_xdata()[-1] <= ax.get_xlim()[1], line.get_label()
    oracle = next(line for line in ax.get_lines() if line.get_label().startswith(PAYLOAD["score"]["one"] + " "))
    assert np.count_nonzero(oracle.get_xdata()[oracle.get_ydata() > 0] > 1.5) > 10  # beyond the old τ = 1.5
    assert len({line.get_linestyle() for line in ax.get_lines()}) >= 2  # tracks by line style
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_a_new_entry_recolours_no_other_method(tmp_path):
    new = {**next(m for m in PAYLOAD["methods"] if m["name"] == "greedy"), "name": "aaa-new-heuristic"}
    write_site(PAYLOAD, tmp_path / "before")
    write_site({**PAYLOAD, "methods": [*PAYLOAD["methods"], new]}, tmp_path / "after")

    def swatches(folder: Path) -> dict[str, str]:
        text = (folder / "index.html").read_text()
        return dict(re.findall(r'data-v="([^"]+)" class="stick2"><span class="swatch" '
                               r'style="background:(#[0-9a-f]{6})"', text))

    before, after = swatches(tmp_path / "before"), swatches(tmp_path / "after")
    assert set(after) == set(before) | {new["name"]}
    assert {k: after[k] for k in before} == before
    assert len(set(before.values())) == len(before)  # the shipped methods' colours are distinct


# --- in the browser


def test_every_page_loads_without_console_errors_or_broken_images(site, browser):
    for page in _pages(site):
        browser.get(page.as_uri())
        errors = [e for e in browser.get_log("browser") if e["level"] in ("SEVERE", "WARNING")]
        assert not errors, (page.name, errors)
        assert browser.title, page.name
        broken = browser.execute_script(
            "return Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0).map(i => i.src);")
        assert not broken, (page.name, broken)
        # Wide tables scroll inside their own box; the page itself never scrolls sideways.
        overflow = browser.execute_script("return document.documentElement.scrollWidth - window.innerWidth;")
        assert overflow <= 0, (page.name, browser.width_label, overflow)


def test_clicking_a_column_header_re_sorts_the_rows(site, desktop):
    desktop.get((site / "index.html").as_uri())
    start = [r["method"] for r in _board_rows(desktop)]
    _click_header(desktop, "method")
    names = [r["method"] for r in _board_rows(desktop)]
    assert names == sorted(names) and names != start
    _click_header(desktop, "method")
    assert [r["method"] for r in _board_rows(desktop)] == sorted(names, reverse=True)
    # A score's first click sorts it best first: IQM from the highest, the optimality gap from the lowest.
    _click_header(desktop, "IQM")
    iqm = [r["IQM"] for r in _board_rows(desktop)]
    values = [float(v) for v in iqm if v]
    assert values == sorted(values, reverse=True) and all(v == "" for v in iqm[len(values):])  # unranked rows last
    assert [r["method"] for r in _board_rows(desktop)] == start  # the board's own order
    _click_header(desktop, "IQM")
    assert [float(r["IQM"]) for r in _board_rows(desktop) if r["IQM"]] == sorted(values)
    _click_header(desktop, "optimality gap")
    gaps = [float(r["optimality gap"]) for r in _board_rows(desktop) if r["optimality gap"]]
    assert gaps == sorted(gaps) and len(gaps) == len(values)
    _click_header(desktop, "rank")
    assert [r["method"] for r in _board_rows(desktop)] == start


def test_track_and_information_filters_keep_only_their_rows(site, browser):
    from selenium.webdriver.support.ui import Select

    desktop = browser  # at both widths: on a phone the filters stay usable
    desktop.get((site / "index.html").as_uri())
    for i in ("filter-track", "filter-priv"):  # in the viewport's width, clickable
        box = desktop.find_element("id", i).rect
        assert box["x"] >= 0 and box["x"] + box["width"] <= WIDTHS[browser.width_label][0], (i, box)
    track, priv = (Select(desktop.find_element("id", i)) for i in ("filter-track", "filter-priv"))
    tracks = sorted({m["track"] for m in PAYLOAD["methods"]})
    assert sorted(o.get_attribute("value") for o in track.options) == sorted(["all", *tracks])
    for t in tracks:
        track.select_by_value(t)
        rows = _board_rows(desktop)
        assert sorted(r["method"] for r in rows) == sorted(m["name"] for m in PAYLOAD["methods"] if m["track"] == t)
        assert all(r["track"] == t for r in rows)
        assert desktop.find_element("id", "shown").text.startswith(f"{len(rows)} of ")
    track.select_by_value("all")
    for flag, want in (("privileged", True), ("observations", False)):
        priv.select_by_value(flag)
        rows = _board_rows(desktop)
        assert sorted(r["method"] for r in rows) == sorted(
            m["name"] for m in PAYLOAD["methods"] if m["method"]["uses_privileged_info"] == want)
    priv.select_by_value("all")
    assert len(_board_rows(desktop)) == len(PAYLOAD["methods"])


def test_every_link_resolves_and_reaches_every_page(site, desktop):
    seen, queue, external = set(), [(site / "index.html").as_uri()], []
    while queue and len(seen) < MAX_PAGES:
        url = queue.pop()
        if url in seen:
            continue
        seen.add(url)
        desktop.get(url)
        assert not [e for e in desktop.get_log("browser") if e["level"] == "SEVERE"], url
        for a in desktop.find_elements("css selector", "a[href]"):
            href = a.get_attribute("href")
            parts = urlsplit(href)
            if parts.scheme in ("http", "https"):
                external.append(href)
                continue
            assert parts.scheme == "file", href
            target = Path(unquote(parts.path))
            if not target.is_relative_to(site):  # the repository's files (test_site_is_byte_identical...)
                assert target.exists(), f"{url} links to missing {href}"
                continue
            assert target.is_file(), f"{url} links to missing {href}"
            if parts.fragment:
                desktop.get(href)
                assert desktop.find_elements("id", parts.fragment), href
            if target.suffix == ".html":
                queue.append(target.as_uri())
    assert {Path(unquote(urlsplit(u).path)).name for u in seen} == {p.name for p in _pages(site)}
    urls = {m["method"].get("url") for m in PAYLOAD["methods"]} - {""}
    assert set(external) <= urls  # the only outside links are entries' own URLs, never loaded here


def test_an_entry_page_keeps_long_arguments_short_until_unfolded(site, browser):
    m = max(PAYLOAD["methods"], key=lambda m: len(json.dumps(m["method"].get("task_kwargs", {}))))
    browser.get((site / page_name("entry", m["name"])).as_uri())
    dd = browser.execute_script("return Array.from(document.querySelectorAll('dt'))"
                                ".find(d => d.textContent === 'per-task arguments').nextElementSibling;")
    folded = dd.size["height"]
    assert folded < 0.4 * WIDTHS[browser.width_label][1], (m["name"], browser.width_label, folded)
    details = dd.find_element("tag name", "details")
    assert details.get_attribute("open") is None
    details.find_element("tag name", "summary").click()
    assert details.get_attribute("open") is not None and dd.size["height"] > folded
    overflow = browser.execute_script("return document.documentElement.scrollWidth - window.innerWidth;")
    assert overflow <= 0, (browser.width_label, overflow)


def test_screenshots_are_not_blank(site, browser, tmp_path):
    for page in ("index.html", page_name("entry", PAYLOAD["methods"][0]["name"]),
                 page_name("task", PAYLOAD["ranked_tasks"][0])):
        png = screenshot(browser, (site / page).as_uri(), tmp_path / f"{page}.{browser.width_label}.png")
        assert pixel_std(png) > 10, (page, browser.width_label)
        width = browser.execute_script("return window.innerWidth;")
        assert width == WIDTHS[browser.width_label][0]
    # The main table shows every column: on a laptop screen without sideways scrolling; on a phone it scrolls
    # sideways in its own box, to its last column, with rank and method kept in view.
    browser.get((site / "index.html").as_uri())
    shown = browser.execute_script("return Array.from(document.querySelector('table.board').tHead.rows[0].cells)"
                                   ".filter(c => c.offsetWidth > 0).map(c => c.textContent);")
    assert len(shown) == 13 and shown[:3] == ["rank", "method", "IQM"] and "teacher" in shown, shown
    box = "document.querySelector('table.board').parentNode"
    if browser.width_label == "desktop":
        assert browser.execute_script(f"var s = {box}; return s.scrollWidth <= s.clientWidth;")
        return
    width, client = browser.execute_script(f"var s = {box}; return [s.scrollWidth, s.clientWidth];")
    assert width > client and client <= WIDTHS["phone"][0], (width, client)
    assert browser.execute_script(f"return getComputedStyle({box}).overflowX;") == "auto"
    browser.execute_script(f"var s = {box}; s.scrollLeft = s.scrollWidth;")
    edges = browser.execute_script(
        f"var s = {box}.getBoundingClientRect(), h = document.querySelector('table.board').tHead.rows[0].cells;"
        "return [s.left, s.right, h[h.length - 1].getBoundingClientRect().right, h[1].getBoundingClientRect().left,"
        " h[0].getBoundingClientRect().left, h[0].getBoundingClientRect().right];")
    left, right, last, method, rank, rank_end = edges
    assert last <= right + 0.5, edges  # the last column is reached whole: nothing clipped
    assert abs(rank - left) < 1 and abs(method - rank_end) < 1, edges  # rank, then method, stayed at the left edge
    widths = browser.execute_script("var h = document.querySelector('table.board').tHead.rows[0].cells[0];"
                                    "return [h.scrollWidth, h.clientWidth];")
    assert widths[0] <= widths[1], widths  # "rank" fits its sticky column


# --- the entry, task and index pages' content (issue 39)


def test_task_plots_are_logarithmic_with_their_values_right_of_the_plot():
    for task in PAYLOAD["test_seeds"]:
        svg = task_svg(PAYLOAD, task)
        x0, width = (float(v) for v in re.search(r'<rect x="([\d.]+)" y="[\d.]+" width="([\d.]+)"', svg).groups())
        values = [float(x) for x in re.findall(r'<text class="value" x="([\d.]+)"', svg)]
        refs = [float(x) for x in re.findall(r'<line x1="([\d.]+)"[^>]*stroke="#000" stroke-dasharray', svg)]
        dots = [float(x) for x in re.findall(r'<circle cx="([\d.]+)"', svg)]
        rows = [m for m in PAYLOAD["methods"] if task in m["per_task"]]
        assert len(values) == len(dots) == len(rows) and len(refs) == 2
        # No written value can overlap a reference line: they sit in a column right of the plot.
        assert min(values) > x0 + width >= max(refs), (task, values, refs)
        # Not squeezed: the best eight rows' dots spread further than a linear axis from 0 to the largest J would
        # put them (the defect: linear to 600, the top 8 in 6 % of the plot).
        j = sorted(m["per_task"][task]["J_hard_mean"] for m in rows)
        linear = (j[7] - j[0]) / j[-1] * width
        assert sorted(dots)[7] - sorted(dots)[0] > linear, (task, sorted(dots)[:8], linear)
        ticks = np.array([(float(x), float(t)) for x, t in re.findall(
            r'<text x="([\d.]+)" y="[\d.]+" text-anchor="middle" font-size="10">([\d.]+)</text>', svg)])
        assert len(ticks) >= 4 and ticks[-1, 1] / ticks[0, 1] >= 10, ticks  # a decade or more
        fit = np.polyfit(np.log10(ticks[:, 1]), ticks[:, 0], 1)  # x is linear in log J: a log axis
        assert np.abs(np.polyval(fit, np.log10(ticks[:, 1])) - ticks[:, 0]).max() < 0.2, ticks


def test_training_curves_show_every_run_of_every_task():
    learned = [m for m in PAYLOAD["methods"] if m["training_curves"]]
    assert {m["name"] for m in learned} == {m["name"] for m in PAYLOAD["methods"] if m["track"] == "learned"}
    for m in learned:
        svg = training_svg(m, list(PAYLOAD["test_seeds"]))
        lines = re.findall(r'<polyline class="run" points="([^"]+)"', svg)
        assert len(lines) == sum(len(runs) for runs in m["training_curves"].values()) == m["runs"] * len(m["per_task"])
        points = [len(pts.split()) for pts in lines]
        assert points == [len(run) for t in [t for t in PAYLOAD["test_seeds"] if t in m["training_curves"]]
                          for run in m["training_curves"][t]]
        assert min(points) >= 2, m["name"]


def test_index_holds_the_glossary_the_task_plots_the_iqm_note_and_the_submit_section(site):
    text = (site / "index.html").read_text()
    glossary = re.search(r'<h2 id="glossary">Glossary</h2>\n<dl>(.*?)</dl>', text, re.S).group(1)
    for term in ("hard J", "status", "teacher", "CI unit"):
        assert f"<dt>{term}</dt>" in glossary, term
    for t in PAYLOAD["test_seeds"]:
        assert f'src="{t}-J.svg"' in text and html.escape(PAYLOAD["task_definitions"][t]["description"]) in text
    oracle = next(m for m in PAYLOAD["methods"] if m["name"] == "oracle")
    assert oracle["IQM"]["point"] > 1 and all(p["score"] == 1.0 for p in oracle["per_task"].values())
    note = re.search(r'<details id="iqm-note">(.*?)</details>', text, re.S).group(1)
    assert f"IQM is {oracle['IQM']['point']:.3f}" in note and "middle half" in note
    assert f"{sum(p['episodes'] for p in oracle['per_task'].values())} pooled episodes" in note
    submit = text[text.index('<h2 id="submit">'):]
    assert 'href="../../docs/leaderboard.md#submitting-an-entry-outside-groups-included"' in submit
    assert "--submit my_entry.json" in submit


def test_entry_pages_link_their_files_fold_long_hash_tables_and_say_why_a_row_repeats(site):
    for m in PAYLOAD["methods"]:
        text = (site / page_name("entry", m["name"])).read_text()
        files = re.search(r"<dt>files</dt><dd>(.*?)</dd>", text, re.S).group(1)
        assert f'href="../entries/{m["file"]}"' in files, m["name"]
        if m["artefacts"]:
            assert re.search(r'href="\.\./models/[^"]+/"', files), m["name"]
        assert re.search(r'href="\.\./\.\./baselines/[^"]+\.py"', files), m["name"]  # the project's policy code
        n_files = sum(len(a["sha256"]) for a in m["artefacts"])
        artefacts = text[text.index("<h2>Artefacts</h2>"):]
        assert artefacts.removeprefix("<h2>Artefacts</h2>\n").startswith("<details>") == (n_files > 12), m["name"]
        commands = html.unescape(" ".join(re.findall(r'<code class="(?:reproduce|verify)">(.*?)</code>', text, re.S)))
        assert "'\"'\"'" not in commands, m["name"]  # no raw shell splice
        assert 'class="cmd"' in text
    text = (site / page_name("entry", "student-residual")).read_text()
    row = re.search(r'<tr><td><a href="task-paper.html">paper</a>.*?</tr>', text).group(0)
    assert 'the same models as <a href="entry-ppo-residual.html">ppo-residual</a>' in row
    for other in ("small", "random", "large"):
        assert "the same models" not in re.search(rf'<tr><td><a href="task-{other}.html">.*?</tr>', text).group(0)
    task = (site / page_name("task", "paper")).read_text()
    assert task.count(">the same models as") == 2  # each of the two rows names the other


def test_a_partial_entry_names_only_the_ranked_tasks_it_leaves_out(tmp_path):
    from baselines.leaderboard.submit import format_scores

    m = json.loads(json.dumps(next(m for m in PAYLOAD["methods"] if m["name"] == "student")))
    for dropped in (["large"], ["small", "large"]):
        partial = {**m, "name": "student-partial", "ranked": False, "status": "partial",
                   "per_task": {t: p for t, p in m["per_task"].items() if t not in dropped},
                   **{k: None for k in ("IQM", "mean", "optimality_gap", "P(>greedy)", "P(>ppo)")}}
        line = format_scores(partial, PAYLOAD["ranked_tasks"]).splitlines()[0]
        plural = "s" if len(dropped) > 1 else ""
        assert line == f"  not ranked: it leaves out the ranked task{plural} {', '.join(dropped)}", line
        write_site({**PAYLOAD, "methods": [*PAYLOAD["methods"], partial]}, tmp_path / "site")
        page = (tmp_path / "site" / page_name("entry", "student-partial")).read_text()
        said = re.search(r"<p>Not ranked: (.*?)</p>", page).group(1)
        assert said == f"the entry leaves out the ranked task{plural} {', '.join(dropped)} (partial).", said


def test_a_description_with_a_quote_shows_no_shell_splice_and_stays_one_shell_word():
    import shlex

    m = json.loads(json.dumps(next(m for m in PAYLOAD["methods"] if m["name"] == "student-residual")))
    for text, shown in (("greedy-avoid-obs's action", '"greedy-avoid-obs\'s action"'),
                        ("it's $HOME", "'it'\"'\"'s $HOME'")):  # $ is live in double quotes: the splice remains
        m["method"]["description"] = text
        cmd = entry_commands(PAYLOAD, m)["reproduce"]
        assert f"--description {shown} " in cmd.replace("\\\n", "").replace("    ", " ") + " "
        words = shlex.split(cmd.replace("\\\n", " "))
        assert words[words.index("--description") + 1] == text


def test_commands_and_tables_of_an_entry_page_are_not_clipped(site, browser):
    m = max((m for m in PAYLOAD["methods"] if not m["method"].get("reference")), key=lambda m: len(
        entry_commands(PAYLOAD, m, ENTRIES)["reproduce"]))
    browser.get((site / page_name("entry", m["name"])).as_uri())
    clipped = browser.execute_script(
        "return Array.from(document.querySelectorAll('pre.cmd')).filter(p => p.scrollWidth > p.clientWidth + 1)"
        ".map(p => p.textContent.slice(0, 60));")
    assert not clipped, (browser.width_label, clipped)  # commands wrap
    boxes = browser.execute_script(  # every table sits in a box that scrolls sideways, or fits
        "return Array.from(document.querySelectorAll('table')).map(t => { var s = t.parentNode;"
        " return [getComputedStyle(s).overflowX, s.scrollWidth <= s.clientWidth + 1]; });")
    assert boxes and all(fits or over == "auto" for over, fits in boxes), (browser.width_label, boxes)
    overflow = browser.execute_script("return document.documentElement.scrollWidth - window.innerWidth;")
    assert overflow <= 0, (browser.width_label, overflow)


_OUTSIDE_POLICY = (
    "import json\nfrom pathlib import Path\n\nimport numpy as np\nfrom baselines.policies.base import Policy\n\n\n"
    "class Const(Policy):\n    name = 'const'\n\n    def __init__(self, model):\n"
    "        self.v = json.loads((Path(model) / 'speed.json').read_text())['v']\n\n"
    "    def act(self, obs, t):\n        return np.full((obs.shape[0], 2), self.v, dtype=np.float32)\n")


def test_an_outside_entry_page_reproduces_as_shown_from_the_board_checkout(tmp_path):
    # An outside group's learned policy and model (not made by train.py), entered and submitted to a board.
    theirs = tmp_path / "theirs"
    (theirs / "run0").mkdir(parents=True)
    (theirs / "constpolicy.py").write_text(_OUTSIDE_POLICY)
    (theirs / "run0" / "speed.json").write_text('{"v": 0.3}')
    clone = tmp_path / "clone"  # a checkout of the board: evaluate.py at its root
    (clone / "leaderboard" / "entries").mkdir(parents=True)
    (clone / "evaluate.py").symlink_to(ROOT / "evaluate.py")
    shutil.copy(ROOT / ENTRIES / "greedy.json", clone / "leaderboard" / "entries")

    def run(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(args, cwd=cwd, env={**os.environ, **(env or {})}, capture_output=True, text=True,
                              timeout=600)

    proc = run(sys.executable, str(ROOT / "evaluate.py"), "--leaderboard", "--policy", "constpolicy:Const", "--model",
               "run0", "--tasks", "small", "--provisional", "--name", "const", "--workers", "1", "--description",
               "the group's constant speed, its own 'checkpoint'", "--out", "const.json", cwd=theirs,
               env={"PYTHONPATH": str(theirs)})
    assert proc.returncode == 0, proc.stderr
    proc = run(sys.executable, str(ROOT / "evaluate.py"), "--submit", str(theirs / "const.json"), "--entries",
               "leaderboard/entries", "--out", ".", "--workers", "1", cwd=clone, env={"PYTHONPATH": str(theirs)})
    assert proc.returncode == 0, proc.stderr
    site = clone / "leaderboard" / "site"
    page = (site / page_name("entry", "const")).read_text()
    assert "the policy is not trained" not in page and "Not recorded." in page  # a learned entry, trained elsewhere
    rule = re.search(r"<dt>checkpoint rule</dt><dd>(.*?)</dd>", page).group(1)
    assert "best_model.zip" not in rule and "not written by train.py" in rule, rule
    for href in re.findall(r'href="(\.\./[^"#]+)"', page):  # the entry, its models and its kept code
        assert (site / href).exists(), href
    assert 'href="../policies/const/"' in page
    cmd = html.unescape(re.search(r'<code class="reproduce">(.*?)</code>', page, re.S).group(1))
    assert cmd.startswith("PYTHONPATH=leaderboard/policies/const python evaluate.py --leaderboard"), cmd
    assert "'\"'\"'" not in cmd and "\"the group's constant speed, its own 'checkpoint'\"" in cmd, cmd
    # Run as shown, in a shell from the checkout's root (python: this interpreter); the policy's own folder is not
    # on PYTHONPATH.
    here = cmd.replace("python evaluate.py", f"{shlex.quote(sys.executable)} evaluate.py")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run(["bash", "-c", here], cwd=clone, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    got, want = (json.loads(p.read_text()) for p in (clone / "reproduced-const.json",
                                                     clone / "leaderboard" / "entries" / "const.json"))
    assert got["episodes"] == want["episodes"] and len(got["episodes"]) == 200
    (clone / "reproduced-const.json").unlink()
    proc = subprocess.run(["bash", "-c", here.split(" ", 1)[1]], cwd=clone, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode != 0 and "constpolicy" in proc.stderr  # without the prefix: the module is not found
