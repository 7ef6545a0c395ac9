"""The leaderboard's static site, loaded in a real browser: Debian's headless Chromium driven by Selenium.

The site is written from the shipped leaderboard.json into a temporary folder, with an archive page made
from the same board under another suite name (the archive code path, whatever older boards ship). A
missing chromium or chromium-driver fails these tests (``.ci/run`` installs both); nothing is skipped.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest

from baselines.leaderboard import axis
from baselines.leaderboard.browser import WIDTHS, chromium, pixel_std, screenshot
from baselines.leaderboard.palette import colour
from baselines.leaderboard.site import find_archives, interval_svg, page_name, write_site

ROOT = Path(__file__).resolve().parents[1]
PAYLOAD = json.loads((ROOT / "leaderboard.json").read_text())
BOARDS = [PAYLOAD, *(json.loads(p.read_text()) for p in sorted((ROOT / "leaderboard").glob("*/leaderboard.json")))]
MAX_PAGES = 200  # a cap on the link crawl
# The shipped board's entries: leaderboard/entries, or an older suite's folder while its board is the main one.
ENTRIES = next(d for d in ("leaderboard/entries", f"leaderboard/{PAYLOAD['suite']}/entries")
               if (ROOT / d / PAYLOAD["methods"][0]["file"]).is_file())


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("board")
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
        assert not re.search(r"""(?:src|href)\s*=\s*["']?\.\./""", text), f"{f.name} reaches outside the site"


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


@pytest.mark.parametrize("board", range(len(BOARDS)))
def test_the_interval_plot_shows_every_interval_inside_its_panel(board):
    payload = BOARDS[board]
    rows = [m for m in payload["methods"] if m["ranked"]]
    svg = interval_svg(payload)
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


def test_the_shipped_learned_entries_have_distinct_colours():
    rgb = {m["name"]: [int(c[i:i + 2], 16) for i in (1, 3, 5)]
           for m in PAYLOAD["methods"] if m["track"] == "learned" and (c := colour(m["name"], m["track"]))}
    assert len(rgb) >= 2
    for a in rgb:
        for b in rgb:
            if a < b:
                assert sum((x - y) ** 2 for x, y in zip(rgb[a], rgb[b])) ** 0.5 > 80, (a, b)


def test_a_new_entry_recolours_no_other_method(tmp_path):
    new = {**next(m for m in PAYLOAD["methods"] if m["name"] == "greedy"), "name": "aaa-new-heuristic"}
    write_site(PAYLOAD, tmp_path / "before")
    write_site({**PAYLOAD, "methods": [*PAYLOAD["methods"], new]}, tmp_path / "after")

    def swatches(folder: Path) -> dict[str, str]:
        text = (folder / "index.html").read_text()
        return dict(re.findall(r'data-v="([^"]+)"><span class="swatch" style="background:(#[0-9a-f]{6})"', text))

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
    _click_header(desktop, "IQM")
    iqm = [r["IQM"] for r in _board_rows(desktop)]
    values = [float(v) for v in iqm if v]
    assert values == sorted(values) and all(v == "" for v in iqm[len(values):])  # unranked rows last
    _click_header(desktop, "IQM")
    assert [float(r["IQM"]) for r in _board_rows(desktop) if r["IQM"]] == sorted(values, reverse=True)
    _click_header(desktop, "rank")
    assert [r["method"] for r in _board_rows(desktop)] == start


def test_track_and_privileged_filters_keep_only_their_rows(site, desktop):
    from selenium.webdriver.support.ui import Select

    desktop.get((site / "index.html").as_uri())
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
    for flag, want in (("yes", True), ("no", False)):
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
    # The main table shows without sideways scrolling: all of it on a laptop screen; on a phone rank, method
    # and IQM with its interval.
    browser.get((site / "index.html").as_uri())
    assert browser.execute_script("var s = document.querySelector('table.board').parentNode;"
                                  "return s.scrollWidth <= s.clientWidth;"), browser.width_label
    shown = browser.execute_script("return Array.from(document.querySelector('table.board').tHead.rows[0].cells)"
                                   ".filter(c => c.offsetWidth > 0).map(c => c.textContent);")
    if browser.width_label == "desktop":
        assert len(shown) == 13 and "teacher" in shown, shown
    else:
        assert shown == ["rank", "method", "IQM"], shown
        ci = browser.find_element("css selector", "table.board tbody tr td:nth-child(3) .ci")
        assert ci.is_displayed() and re.fullmatch(r" ?\[.+, .+\]", ci.text), ci.text
