"""The dashboard in a real browser: Debian's headless Chromium driven by Playwright, against
``bench serve --sim`` started as a subprocess on a free port. Screenshots go to
``artifacts/screenshots/``."""
from __future__ import annotations

import os
import re
import time
from pathlib import Path

import httpx
import pytest

from helpers.served import CHROMIUM_ARGS, serve_fixture

CHROMIUM = "/usr/bin/chromium"
pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM),
                                reason=f"{CHROMIUM} not installed (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")
expect = sync_api.expect

TOKEN = "browser-test-token"
SHOTS = Path(__file__).resolve().parents[1] / "artifacts" / "screenshots"


server = serve_fixture(TOKEN)


@pytest.fixture(scope="module")
def browser(tmp_path_factory, server):
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=CHROMIUM,
            args=CHROMIUM_ARGS, headless=True, viewport={"width": 1680, "height": 1050})
        warm = ctx.new_page()  # Playwright's loop starts its resolver thread on the first load
        warm.goto(server + "api/status")
        warm.close()
        yield ctx
        ctx.close()


def _shot(page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.evaluate("window.scrollTo(0, 0)")  # the sticky control bar is drawn where it sticks
    # bytes, written here: with path= Playwright writes from its loop's executor thread
    (SHOTS / f"{name}.png").write_bytes(page.screenshot(full_page=True, timeout=60_000))


def test_viewer_cannot_move_the_bench_but_can_emergency_stop(server, browser):
    page = browser.new_page()
    page.goto(server)
    expect(page.locator("#role-badge")).to_have_text("VIEWER", timeout=10_000)
    expect(page.locator("#state-badge")).to_have_attribute("data-state", "disabled", timeout=10_000)
    for button in ("#btn-enable", "#btn-start", "#btn-stop", "#btn-park", "#btn-reset"):
        expect(page.locator(button)).to_be_disabled()
    expect(page.locator("#btn-estop")).to_be_enabled()
    status = page.evaluate("""async () => {
        const r = await fetch('/api/start', {method: 'POST', headers: {'Content-Type': 'application/json'},
                                             body: JSON.stringify({preset: 'moderate'})});
        return r.status; }""")
    assert status == 401
    assert httpx.get(server + "api/status").json()["state"] == "disabled"
    _shot(page, "viewer")
    page.click("#btn-estop")  # no token, no lease: the e-stop is live for everybody
    expect(page.locator("#state-badge")).to_have_attribute("data-state", "fault", timeout=5_000)
    status = httpx.get(server + "api/status").json()
    assert status["state"] == "fault" and "emergency stop" in status["fault"]
    events = httpx.get(server + "api/events").json()
    assert any(e["kind"] == "estop" and e["who"] == "anonymous" for e in events)
    page.close()


def test_operator_plays_moderate_and_emergency_stops(server, browser):
    page = browser.new_page()
    page.goto(server)
    page.fill("#token-input", TOKEN)
    page.click("#btn-login")
    expect(page.locator("#role-badge")).to_have_text("OPERATOR · IN CONTROL", timeout=10_000)
    if httpx.get(server + "api/status").json()["state"] == "fault":  # the viewer's e-stop
        page.click("#btn-reset")
        expect(page.locator("#state-badge")).to_have_attribute("data-state", "disabled",
                                                               timeout=10_000)
    page.click("#btn-enable")
    expect(page.locator("#state-badge")).to_have_attribute("data-state", "parked", timeout=20_000)
    page.select_option("#preset-select", "moderate")
    page.fill("#duration", "30")
    page.fill("#taper", "2")
    page.click("#btn-preflight")
    expect(page.locator("#preflight-result")).to_contain_text("ACCEPTED", timeout=10_000)
    expect(page.locator("#preflight-result")).to_contain_text("worst margin")
    page.click("#btn-start")
    expect(page.locator("#state-badge")).to_have_attribute("data-state", "running", timeout=10_000)
    heave = page.locator("#val-heave-meas")
    first = heave.inner_text()
    page.wait_for_function("(v) => document.querySelector('#val-heave-meas').textContent !== v",
                           arg=first, timeout=5_000)
    page.wait_for_function("() => Math.abs(parseFloat(document.querySelector('#val-heave-meas')"
                           ".textContent)) > 0.5", timeout=10_000)
    _shot(page, "running")

    page.click("#btn-estop")
    t0 = time.monotonic()
    page.wait_for_function("""() => document.querySelector('#state-badge').dataset.state === 'fault'
        && [...document.querySelectorAll('#legs-table .speed-cmd')].every(td => td.textContent === '0.00')""",
        timeout=1_000)
    status = httpx.get(server + "api/status").json()
    elapsed = time.monotonic() - t0
    assert status["state"] == "fault" and "emergency stop" in status["fault"]
    assert [leg["speed_cmd_mm_s"] for leg in status["legs"]] == [0.0] * 6
    assert elapsed < 1.0, f"fault and zero speeds seen after {elapsed:.2f} s"
    expect(page.locator("#fault-text")).to_contain_text("emergency stop")
    expect(page.locator("#events-table")).to_contain_text("estop")
    page.wait_for_timeout(1200)  # let the 1 s status poll fill the tables for the screenshot
    _shot(page, "estop")
    page.close()


# -- issue 13: layouts, the operator flow at three viewports, accessibility -------------------
VIEWPORTS = [(1400, 900), (1024, 768), (390, 844)]
KEY_ELEMENTS = ["#state-badge", "#fault-text", "#estop-info", "#progress", "#btn-enable", "#btn-start",
                "#btn-stop", "#btn-park", "#btn-reset", "#btn-estop", "#login-form", "#role-badge"]


# One round trip: under load every Playwright call waits for the page's busy main thread.
LAYOUT_JS = """(keys) => {
    const boxes = [];
    for (const sel of keys) {
        const el = document.querySelector(sel);
        if (!el || !el.checkVisibility()) continue;
        const r = el.getBoundingClientRect();
        if (r.width && r.height) boxes.push([sel, r.left, r.top, r.right, r.bottom]);
    }
    const hits = [];
    for (let i = 0; i < boxes.length; i++) for (let j = i + 1; j < boxes.length; j++) {
        const [a, ax0, ay0, ax1, ay1] = boxes[i], [b, bx0, by0, bx1, by1] = boxes[j];
        if (ax0 < bx1 && bx0 < ax1 && ay0 < by1 && by0 < ay1) hits.push([a, b]);
    }
    const view = Object.fromEntries(boxes.map(([s, x0, y0, x1, y1]) => [s, [x0, y0, x1, y1]]));
    return { hits, view, scroll_width: document.documentElement.scrollWidth };
}"""


def _check_layout(page, width: int, height: int) -> None:
    """The key elements do not intersect, the page is no wider than the viewport, the state
    badge and the e-stop are in view."""
    got = page.evaluate(LAYOUT_JS, KEY_ELEMENTS)
    assert got["hits"] == [], got
    assert got["scroll_width"] <= width, got
    for sel in ("#state-badge", "#btn-estop"):
        x0, y0, x1, y1 = got["view"][sel]
        assert 0 <= x0 and x1 <= width and 0 <= y0 and y1 <= height, (sel, got["view"][sel])


def _page(browser, server, width: int, height: int):
    page = browser.new_page()
    page.set_viewport_size({"width": width, "height": height})
    page.goto(server)
    expect(page.locator("#state-badge")).not_to_have_attribute("data-state", "unknown", timeout=10_000)
    return page


def _log_in(page) -> None:
    page.fill("#token-input", TOKEN)
    page.click("#btn-login")
    expect(page.locator("#role-badge")).to_have_text("OPERATOR · IN CONTROL", timeout=10_000)


def _close(page) -> None:
    """Log out first: that releases the control lease for the next test's operator."""
    if page.locator("#btn-logout").is_visible():
        page.click("#btn-logout")
        expect(page.locator("#login-form")).to_be_visible(timeout=5_000)
    page.close()


@pytest.mark.parametrize("width,height", VIEWPORTS, ids=[f"{w}x{h}" for w, h in VIEWPORTS])
def test_layout_and_estop_by_key_without_logging_in(server, browser, width, height):
    page = _page(browser, server, width, height)
    expect(page.locator("#btn-estop")).to_be_enabled()  # live from the first paint, no token
    _check_layout(page, width, height)
    _shot(page, f"layout-{width}x{height}-first-paint")
    page.keyboard.press("Escape")
    expect(page.locator("#state-badge")).to_have_attribute("data-state", "fault", timeout=5_000)
    expect(page.locator("#fault-text")).to_contain_text("emergency stop")
    info = page.locator("#estop-info")
    expect(info).to_contain_text("E-STOP by anonymous", timeout=5_000)
    expect(info).to_contain_text(re.compile(r"at \d\d:\d\d:\d\d UTC"))
    expect(info).to_contain_text(re.compile(r"drives at zero speed within \d+ ms"), timeout=5_000)
    expect(page.locator("#btn-estop")).to_have_class(re.compile("latched"))
    _check_layout(page, width, height)
    _shot(page, f"layout-{width}x{height}-estop")
    page.mouse.wheel(0, 5000)  # the control bar sticks: the e-stop stays at hand
    page.wait_for_function("() => window.scrollY > 0")
    _check_layout(page, width, height)
    page.close()


def test_tabs_charts_and_controls_are_accessible(server, browser):
    page = _page(browser, server, 1400, 900)
    assert page.locator("[role=tablist] [role=tab]").count() == 5
    first = page.locator("#tab-preset")
    expect(first).to_have_attribute("aria-selected", "true")
    first.focus()
    page.keyboard.press("ArrowRight")  # the ARIA tabs pattern, from the keyboard
    expect(page.locator("#tab-regular")).to_have_attribute("aria-selected", "true")
    expect(page.locator("#tab-regular")).to_be_focused()
    expect(first).to_have_attribute("aria-selected", "false")
    expect(page.locator("#pane-regular")).to_be_visible()
    expect(page.locator("#pane-preset")).to_be_hidden()
    expect(page.locator("#pane-regular")).to_have_attribute("role", "tabpanel")
    page.keyboard.press("End")
    expect(page.locator("#tab-campaign")).to_have_attribute("aria-selected", "true")
    page.keyboard.press("Home")
    expect(page.locator("#tab-preset")).to_have_attribute("aria-selected", "true")
    for chart in ("#chart-dof", "#chart-lift", "#chart-strain"):
        expect(page.locator(chart)).to_have_attribute("role", "img")
        assert " s" in page.locator(chart).get_attribute("aria-label")
    unlabelled = page.evaluate("""() => [...document.querySelectorAll('input, select')].filter(el =>
        !el.getAttribute('aria-label') && !el.closest('label')).map(el => el.id || el.outerHTML)""")
    assert unlabelled == []
    page.locator("#btn-preflight").focus()  # focus visible: a keyboard focus ring
    page.keyboard.press("Shift+Tab")
    page.keyboard.press("Tab")
    outline = page.evaluate("getComputedStyle(document.activeElement).outlineStyle")
    assert outline not in ("none", ""), outline
    page.close()


def _axis_titles(page, chart: str) -> dict[str, str]:
    return page.evaluate("""(id) => { const l = document.getElementById(id).layout, out = {};
        for (const [k, v] of Object.entries(l)) if (/^[xy]axis\\d*$/.test(k) && v.showticklabels !== false)
            out[k] = (v.title && v.title.text) || ''; return out; }""", chart.lstrip("#"))


@pytest.mark.slow
@pytest.mark.parametrize("width,height", VIEWPORTS, ids=[f"{w}x{h}" for w, h in VIEWPORTS])
def test_operator_flow_at_each_viewport(server, browser, width, height):
    """Log in, Enable, pick a preset, Pre-flight, Start, watch, Stop, e-stop from a second
    page that never logged in, Reset and recover; no overlap at any step."""
    tag = f"{width}x{height}"
    page = _page(browser, server, width, height)
    try:
        _log_in(page)
        state = page.locator("#state-badge").get_attribute("data-state")
        if state == "fault":  # an earlier test's e-stop
            page.click("#btn-reset")
            expect(page.locator("#state-badge")).to_have_attribute("data-state", "disabled", timeout=10_000)
        if state != "parked":  # the previous viewport's recovery leaves it parked
            page.click("#btn-enable")
            expect(page.locator("#state-badge")).to_have_attribute("data-state", "parked", timeout=20_000)
        page.select_option("#preset-select", "moderate")
        page.fill("#duration", "40")  # longer than the checks below: Stop ends it
        page.fill("#taper", "1")
        page.click("#btn-preflight")
        result = page.locator("#preflight-result")
        expect(result).to_contain_text("ACCEPTED", timeout=10_000)
        page.select_option("#preset-select", "slight")  # another motion: the old verdict goes
        expect(result).not_to_contain_text("ACCEPTED")
        expect(result).to_contain_text("pre-flight again")
        page.click("#btn-preflight")
        expect(result).to_contain_text("ACCEPTED", timeout=10_000)
        expect(result).to_contain_text("slight")
        _check_layout(page, width, height)

        page.click("#btn-start")
        expect(page.locator("#state-badge")).to_have_attribute("data-state", "running", timeout=10_000)
        text = page.locator("#progress-text")
        expect(text).to_contain_text(re.compile(r"\d+ % · 0:\d\d of 0:40 · 0:\d\d left"), timeout=5_000)
        pct = lambda: int(re.match(r"(\d+) %", text.inner_text()).group(1))  # noqa: E731
        first = pct()
        page.wait_for_function("(p) => parseInt(document.querySelector('#progress-text').textContent) >= p + 5",
                               arg=first, timeout=8_000)
        assert page.locator("#val-deform").inner_text() != "—"
        assert page.locator("#val-deform-proto").inner_text() != "—"
        lo, hi = page.evaluate("document.getElementById('chart-strain').layout.yaxis.range")
        assert hi - lo < 60, f"the stress axis is not autoscaled: {lo:.1f}..{hi:.1f} MPa"
        for chart in ("#chart-dof", "#chart-lift", "#chart-strain"):
            titles = _axis_titles(page, chart)
            assert titles and all(titles.values()), (chart, titles)
            assert all({"s", "mm", "°", "MPa"} & set(t.split()) for t in titles.values()), (chart, titles)
        _check_layout(page, width, height)
        _shot(page, f"flow-{tag}-running")

        page.click("#btn-stop")
        expect(page.locator("#state-badge")).to_have_attribute("data-state", "parked", timeout=15_000)
        expect(page.locator("#progress")).to_be_hidden()
        row = page.locator("#runs-table tbody tr").first
        expect(row).to_contain_text("stopped", timeout=6_000)  # refreshed on run end, not at 10 s
        shifts = page.evaluate("""() => { const t = document.querySelector('#runs-table');
            const th = [...t.tHead.rows[0].cells], td = [...t.tBodies[0].rows[0].cells];
            return th.map((h, i) => Math.abs(h.getBoundingClientRect().left - td[i].getBoundingClientRect().left)); }""")
        assert max(shifts) < 1.5, f"runs table headers shifted against their values by {shifts} px"

        other = _page(browser, server, width, height)  # a second screen, never logged in
        other.click("#btn-estop")
        expect(page.locator("#state-badge")).to_have_attribute("data-state", "fault", timeout=5_000)
        expect(page.locator("#estop-info")).to_contain_text("E-STOP by anonymous", timeout=5_000)
        expect(page.locator("#btn-reset")).to_be_enabled(timeout=5_000)
        _check_layout(page, width, height)
        _shot(page, f"flow-{tag}-estop")
        other.close()

        page.click("#btn-reset")
        expect(page.locator("#state-badge")).to_have_attribute("data-state", "disabled", timeout=10_000)
        expect(page.locator("#estop-info")).to_be_hidden()
        page.click("#btn-enable")
        expect(page.locator("#state-badge")).to_have_attribute("data-state", "parked", timeout=20_000)
        _check_layout(page, width, height)
    finally:
        _close(page)  # logged out: the next viewport's operator can take control


def test_a_tab_over_the_telemetry_limit_says_busy_and_connects_once_a_slot_frees(
        browser, tmp_path_factory):
    """``bench serve --max-telemetry-clients 1``: a second tab is told the server is busy (the
    1013 close's reason) and retries; when the first tab closes, the second gets telemetry."""
    from helpers.served import start_serve, stop_serve, token_file
    runs = tmp_path_factory.mktemp("runs-one-client")
    proc, url = start_serve(runs, token_file(runs, TOKEN), "--max-telemetry-clients", "1")
    first = browser.new_page()
    second = browser.new_page()
    try:
        first.goto(url)
        expect(first.locator("#state-badge")).not_to_have_attribute("data-state", "unknown",
                                                                     timeout=30_000)
        expect(first.locator("#telemetry-note")).to_be_hidden()
        second.goto(url)
        note = second.locator("#telemetry-note")
        expect(note).to_have_text(
            "telemetry busy: 1 telemetry clients connected (at most 1): retrying in 5 s",
            timeout=30_000)
        time.sleep(2.5)  # past two status polls (every second): the note stays
        expect(note).to_be_visible()
        first.close()
        expect(note).to_be_hidden(timeout=30_000)  # the retry 5 s later got the slot
    finally:
        for page in (first, second):
            if not page.is_closed():
                page.close()
        stop_serve(proc)
