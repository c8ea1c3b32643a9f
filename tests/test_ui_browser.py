"""The operator's page in a real browser: Debian's chromium, headless, driven by playwright.

* during a demo (every part its own process, over real sockets) the page loads, shows the
  five targets and the vehicle, and updates: two screenshots differ and the vehicle
  marker moves; then the demo is told to end its tracking (it runs up to 120 s, so a
  slow browser start still finds it flying), and its report opens with the network off
  and weighs under 5 MB;
* a target whose fixes stop is marked stale (an in-process service: the real service,
  intake, gate, Tracker and page server; the vehicle is the in-memory FakeLink);
* bound beyond loopback, the page refuses a browser without the token, and serves one
  that has it;
* after a restart of the service the page reconnects by itself, having said its data
  was old in between.

Set ``GCS_TRACKER_UI_SHOTS=DIR`` to keep the screenshots and the page's measured update
rate and latency (``DIR/measurements.json``): docs/ui/ holds those of the README.
Nothing here asserts the machine's speed: the rates and latencies are recorded, and the
checks are of behaviour (documents drawn in order, markers moving, states shown).
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ui_session import IDS, UiSession, wait_for

from gcs_tracker.core.params import CameraParams
from gcs_tracker.service.adapters.web.server import PageAuth

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(400)]

CHROMIUM = "/usr/bin/chromium"
SHOTS = os.environ.get("GCS_TRACKER_UI_SHOTS")
TOKEN = "browser-test-token-0123456789"
VIEWPORT = {"width": 1400, "height": 940}


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail(
                "chromium is missing: scripts/setup.sh installs it (apt-get install chromium)"
            )
        pytest.skip("chromium is not installed")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


def _keep(path: Path, name: str) -> None:
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(SHOTS) / name)


def _rows(page: Any) -> dict[str, str]:
    rows = page.query_selector_all("#targets tbody tr")
    return {r.get_attribute("data-target-id"): r.get_attribute("data-state") for r in rows}


def _page_stats(draws: list[dict[str, float]]) -> dict[str, float]:
    """Update rate (documents drawn per second) and latency produced -> drawn (ms)."""
    drawn = np.array([d["drawn_ms"] for d in draws])
    lat = np.array([d["drawn_ms"] - d["produced_ms"] for d in draws])
    span_s = (drawn[-1] - drawn[0]) / 1e3
    return {
        "draws": len(draws),
        "rate_hz": (len(draws) - 1) / span_s if span_s > 0 else 0.0,
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p95_ms": float(np.percentile(lat, 95)),
        "latency_max_ms": float(lat.max()),
        "in_order": bool(np.all(np.diff([d["seq"] for d in draws]) > 0)),
    }


# ------------------------------------------------------------------ during a demo


@pytest.mark.parametrize(
    ("scenario", "camera", "rogue"), [("walk", "gimbaled", False), ("bike", "fixed", True)]
)
def test_the_live_page_during_a_demo(
    browser: Any, mosquitto_broker: tuple[str, int], tmp_path: Path, scenario: str, camera: str,
    rogue: bool,
) -> None:  # fmt: skip
    from conftest import find_free_tcp_port

    from gcs_tracker.tools.demo import DemoOptions, run_demo

    host, port = mosquitto_broker
    ui_port = find_free_tcp_port()
    out = tmp_path / "demo"
    opts = DemoOptions(duration_s=120.0, speed=2.0, scenario=scenario, camera=camera, rogue=rogue,
                       mqtt=f"mqtt://{host}:{port}", out=out, seed=0, ui_port=ui_port)  # fmt: skip
    result: dict[str, Any] = {}
    seen = threading.Event()  # the page checks are done: the demo may end its tracking

    def demo() -> None:
        try:
            result["metrics"] = run_demo(opts, stop=seen)
        except Exception as exc:  # reported by the main thread
            result["error"] = exc

    thread = threading.Thread(target=demo, daemon=True)
    thread.start()
    page = browser.new_page(viewport=VIEWPORT)
    try:
        url = f"http://127.0.0.1:{ui_port}/"
        wait_for(lambda: _try_goto(page, url) or "error" in result, 90.0, "the page to load")
        assert "error" not in result, result.get("error")
        # the five targets and the vehicle (the replay starts once the vehicle tracks)
        wait_for(lambda: len(_rows(page)) == 5 or "error" in result, 90.0, "five targets")
        wait_for(lambda: page.evaluate("window.gcsUi.vehiclePx") is not None, 20.0, "the vehicle")
        assert sorted(_rows(page)) == [f"t{j}" for j in range(5)]
        time.sleep(3.0)  # let the tracks grow
        first = tmp_path / "live-1.png"
        page.screenshot(path=str(first))
        px0 = page.evaluate("window.gcsUi.vehiclePx")
        n0 = page.evaluate("window.gcsUi.draws.length")
        time.sleep(6.0)
        second = tmp_path / "live-2.png"
        page.screenshot(path=str(second))
        px1 = page.evaluate("window.gcsUi.vehiclePx")
        draws = page.evaluate(f"window.gcsUi.draws.slice({n0})")
        assert first.read_bytes() != second.read_bytes()  # the page updates
        assert np.hypot(px1[0] - px0[0], px1[1] - px0[1]) > 1.0  # the vehicle marker moved
        stats = _page_stats(draws)
        assert stats["draws"] >= 2 and stats["in_order"]
        wait_for(lambda: page.get_attribute("#age", "data-old") == "false", 10.0, "live data")
        wait_for(lambda: page.get_attribute("#conn", "data-conn") == "open", 10.0, "connected")
        name = f"live-{scenario}-{camera}{'-rogue' if rogue else ''}"
        _keep(second, f"{name}.png")
        _measure_note(name, stats)
    finally:
        seen.set()
        page.close()
    thread.join(300.0)
    assert "error" not in result, result.get("error")
    _check_report(browser, out / "report.html", tmp_path, f"report-{scenario}-{camera}.png")


def _try_goto(page: Any, url: str) -> bool:
    try:
        return bool(page.goto(url, timeout=5000).ok)
    except Exception:  # not listening yet
        time.sleep(0.3)
        return False


def _measure_note(name: str, stats: dict[str, float]) -> None:
    print(f"{name}: {json.dumps(stats)}")
    if SHOTS:
        path = Path(SHOTS) / "measurements.json"
        known = json.loads(path.read_text()) if path.exists() else {}
        known[name] = stats
        path.write_text(json.dumps(known, indent=2) + "\n")


def _check_report(browser: Any, report: Path, tmp_path: Path, shot_name: str) -> None:
    size = report.stat().st_size
    assert 10_000 < size < 5 * 1024 * 1024
    context = browser.new_context(viewport={"width": 1100, "height": 900}, offline=True)
    asked: list[str] = []
    context.route("**/*", lambda route: (asked.append(route.request.url), route.continue_())[1])
    page = context.new_page()
    try:
        page.goto(report.as_uri())
        images = page.evaluate("[...document.images].map(i => [i.complete, i.naturalWidth])")
        assert len(images) >= 3 and all(ok and w > 100 for ok, w in images)
        assert [u for u in asked if not u.startswith("file:")] == []  # nothing from outside
        assert "out_of_frame_pct" in page.inner_text("body")
        shot = tmp_path / shot_name
        page.screenshot(path=str(shot), full_page=True)
        _keep(shot, shot_name)
    finally:
        context.close()


# ------------------------------------------------------------------ in-process service


def test_a_target_whose_fixes_stop_is_marked_stale(browser: Any) -> None:
    session = UiSession(camera=CameraParams(gimbaled=False)).start()
    page = browser.new_page(viewport=VIEWPORT)
    try:
        page.goto(session.url)
        wait_for(lambda: _rows(page) == {tid: "active" for tid in IDS}, 30.0, "five active targets")
        session.silence("t3")
        # 5 s of the service's clock without a fix (2.5 s at 2x): stale on the page
        wait_for(lambda: _rows(page).get("t3") == "stale", 30.0, "t3 shown stale")
        assert {k: v for k, v in _rows(page).items() if k != "t3"} == {
            tid: "active" for tid in IDS if tid != "t3"
        }
        reason = page.inner_text("#targets tbody tr[data-target-id='t3'] td.reason")
        assert reason.startswith("no fix for "), reason
        assert "t3 stale" in page.evaluate("window.gcsUi.timeline")
    finally:
        page.close()
        session.stop()


def test_beyond_loopback_the_page_refuses_a_browser_without_the_token(browser: Any) -> None:
    session = UiSession(host="0.0.0.0", auth=PageAuth(token=TOKEN)).start()
    page = browser.new_page(viewport=VIEWPORT)
    try:
        refused = page.goto(session.url)
        assert refused.status == 401
        assert page.query_selector("#map") is None
        assert page.goto(session.url + "events").status == 401
        assert page.goto(session.url + f"?token={TOKEN}").ok  # the cookie opens the rest
        wait_for(lambda: len(_rows(page)) == 5, 30.0, "the targets with the token")
        wait_for(lambda: page.get_attribute("#conn", "data-conn") == "open", 10.0, "connected")
    finally:
        page.close()
        session.stop()
    assert session.server is not None and session.server.refused >= 2


def test_the_page_reconnects_after_a_restart_and_says_its_data_is_old(browser: Any) -> None:
    from conftest import find_free_tcp_port

    port = find_free_tcp_port()
    first = UiSession(port=port).start()
    page = browser.new_page(viewport=VIEWPORT)
    try:
        page.goto(first.url)
        wait_for(lambda: len(_rows(page)) == 5, 30.0, "the first service's targets")
        first.stop()
        wait_for(lambda: page.get_attribute("#age", "data-old") == "true", 20.0, "old data")
        assert "old" in page.inner_text("#age")
        assert page.inner_text("#exit") == "stopped: STOPPED"
        seq_before = page.evaluate("window.gcsUi.lastSeq")
        second = UiSession(port=port).start()
        try:
            # a new service counts its documents from 1 again: the page is reading it
            wait_for(lambda: page.evaluate("window.gcsUi.lastSeq") < seq_before, 30.0, "reconnect")
            wait_for(lambda: page.get_attribute("#age", "data-old") == "false", 10.0, "live data")
            wait_for(lambda: page.get_attribute("#conn", "data-conn") == "open", 10.0, "connected")
        finally:
            second.stop()
    finally:
        page.close()
