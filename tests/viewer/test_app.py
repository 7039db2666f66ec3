"""The real app in headless Chromium: pick, scrub, edit, conflict, screenshot."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, sync_playwright
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from data_schemas.sidecar import Sidecar, load, save
from data_schemas.tasks import get_task
from tests.support.review_episodes import SEC, TASK, write_episode, write_labeled
from viewer.app import ReviewApp
from viewer.catalog import Catalog
from viewer.security import start_server

pytestmark = pytest.mark.slow

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
DOCS_SHOT = Path(__file__).resolve().parents[2] / "docs" / "viewer.png"


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    if not Path(CHROMIUM).exists():
        pytest.skip("needs Debian's chromium at /usr/bin/chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture(autouse=True)
def _close_pages(browser: Browser) -> Iterator[None]:
    """Close each test's tabs: a tab left open keeps reconnecting to its stopped server."""
    yield
    for context in browser.contexts:
        context.close()


@pytest.fixture
def review(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    root = tmp_path / "eps"
    root.mkdir()
    write_labeled(root, "ep_a.mcap", seconds=8.0, answers="nnyynnnyyn", size=(320, 240))
    write_labeled(root, "ep_b.mcap", seconds=8.0, answers="nynnnyyn", size=(320, 240))
    write_episode(root / "ep_c.mcap", 3.0)
    server, _ = start_server("127.0.0.1", 0)
    app = ReviewApp(server, Catalog([root], TASK), get_task(TASK))
    try:
        yield f"http://127.0.0.1:{server.get_port()}", root
    finally:
        app.stop()
        server.stop()


#: Ceiling for any one page action: the machine may be busy with other work.
PAGE_TIMEOUT_MS = 120_000


def _new_page(browser: Browser, width: int = 1440, height: int = 900) -> Page:
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    page.set_default_navigation_timeout(PAGE_TIMEOUT_MS)
    return page


def _open(browser: Browser, url: str, outside: list[str]) -> Page:
    page = _new_page(browser)
    page.on(
        "request",
        lambda r: (
            None
            if r.url.startswith((url, "data:", "blob:", url.replace("http", "ws")))
            else outside.append(r.url)
        ),
    )
    page.goto(url)
    page.get_by_role("button", name="Add keyframe").wait_for()
    return page


def _wait_for(cond: Callable[[], Any], what: str, timeout: float = 120.0) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _revision(path: Path, n: int) -> Callable[[], Sidecar | None]:
    def check() -> Sidecar | None:
        sc = load(path)
        return sc if sc.review.revision == n else None

    return check


def _episode_value(page: Page) -> str:
    return page.get_by_role("combobox").first.input_value()


def _pick(page: Page, label: str) -> None:
    page.get_by_role("combobox").first.click()
    page.get_by_role("option", name=label).click()
    _wait_for(lambda: _episode_value(page) == label, f"episode {label!r} selected")


def _seek(page: Page, seconds: float) -> None:
    box = page.locator("input.mantine-NumberInput-input").first
    box.fill(str(seconds))
    box.press("Enter")


def test_pick_scrub_add_delete_accept_check_disk_each_time(browser: Browser, review):
    url, root = review
    outside: list[str] = []
    page = _open(browser, url, outside)
    sc_path = root / f"ep_b.mcap.{TASK}.keyframes.json"
    assert page.get_by_role("option").count() == 0
    page.get_by_role("combobox").first.click()
    options = page.get_by_role("option").all_inner_texts()
    assert options == [
        "ep_a.mcap · unreviewed · 2 kf",
        "ep_b.mcap · unreviewed · 2 kf",
        "ep_c.mcap · unlabeled",
    ]
    page.keyboard.press("Escape")
    _pick(page, "ep_b.mcap · unreviewed · 2 kf")
    page.get_by_text("query 1/8").wait_for()
    _seek(page, 3.4)
    page.get_by_text("query 4/8 at 3.00 s").wait_for()  # nearest query follows the slider

    page.get_by_role("button", name="Add keyframe").click()
    sc = _wait_for(_revision(sc_path, 1), "the added keyframe on disk")
    assert [(k.t_ns, k.source) for k in sc.keyframes] == [
        (SEC + SEC, "vlm"),
        (SEC + 3_400_000_000, "human"),
        (SEC + 5 * SEC, "vlm"),
    ]
    assert sc.review.status == "edited"
    assert (sc.review.history[-1].op, sc.review.history[-1].revision) == ("add", 1)
    _wait_for(lambda: _episode_value(page) == "ep_b.mcap · edited · 3 kf", "the new status")

    _seek(page, 5.2)
    page.get_by_role("button", name="Delete keyframe").click()
    sc = _wait_for(_revision(sc_path, 2), "the deletion on disk")
    assert [k.t_ns for k in sc.keyframes] == [2 * SEC, 4_400_000_000]
    assert sc.review.history[-1].op == "delete"

    page.get_by_role("button", name="Nudge ▶").click()  # nearest is 4.4 s: to the 5 s query
    sc = _wait_for(_revision(sc_path, 3), "the nudge on disk")
    assert [k.t_ns for k in sc.keyframes] == [2 * SEC, 5 * SEC]

    page.get_by_role("button", name="Accept episode").click()
    sc = _wait_for(_revision(sc_path, 4), "the acceptance on disk")
    assert sc.review.status == "accepted"
    assert [e.op for e in sc.review.history] == ["add", "delete", "nudge", "accept"]

    _seek(page, 0.0)
    # At a quarter speed the 8 s episode plays for 32 s: time for Pause to arrive on a busy
    # machine before playback reaches the end (which would stop it anyway).
    page.get_by_role("combobox").nth(1).click()
    page.get_by_role("option", name="0.25x").click()
    page.get_by_role("button", name="Play").click()
    box = page.locator("input.mantine-NumberInput-input").first
    _wait_for(lambda: float(box.input_value() or 0) >= 0.25, "playback to advance the slider")
    page.get_by_role("button", name="Pause").click()

    def stopped() -> bool:
        before = box.input_value()
        time.sleep(0.4)
        return box.input_value() == before

    _wait_for(stopped, "playback to stop after Pause")
    assert 0.25 <= float(box.input_value()) < 8.0

    page.get_by_role("button", name="Next unreviewed").click()
    _wait_for(lambda: _episode_value(page).startswith("ep_a.mcap"), "the next unreviewed")
    assert outside == []  # the page loads nothing from anywhere else


def test_conflicting_change_is_not_overwritten_and_reported(browser: Browser, review):
    url, root = review
    outside: list[str] = []
    first, second = _open(browser, url, outside), _open(browser, url, outside)
    sc_path = root / f"ep_a.mcap.{TASK}.keyframes.json"
    # Another writer (a labeler run) saves between this tab's load and its click.
    loaded = load(sc_path)
    theirs = save(sc_path, dataclasses.replace(loaded, keyframes=()), 0)
    _seek(first, 1.5)
    first.get_by_role("button", name="Add keyframe").click()
    first.locator("[data-outcome=conflict]").wait_for()
    assert load(sc_path) == theirs  # nothing overwritten
    first.get_by_text("revision 1 · 0 keyframes").wait_for()  # shows the new state
    # Retrying on the reloaded state saves; the other tab's next save then conflicts.
    first.get_by_role("button", name="Add keyframe").click()
    _wait_for(_revision(sc_path, 2), "the retried save")
    second.get_by_role("button", name="Accept episode").click()
    second.locator("[data-outcome=conflict]").wait_for()
    assert load(sc_path).review.status == "edited"
    assert outside == []


def test_screenshot_is_not_blank(browser: Browser, review, tmp_path: Path):
    url, _root = review
    page = _open(browser, url, [])
    _seek(page, 4.2)
    page.get_by_text("query 5/9").wait_for()
    page.get_by_role("button", name="Add keyframe").click()
    page.locator("[data-outcome=saved]").wait_for()
    for close in page.locator(".mantine-Notification-closeButton").all():
        with contextlib.suppress(PlaywrightTimeout):  # it may close by itself meanwhile
            close.click(timeout=5_000)
    time.sleep(0.5)
    png = page.screenshot()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (900, 1440)
    assert float(img.var()) > 500.0  # a blank or one-colour page is near 0
    (tmp_path / "viewer.png").write_bytes(png)
    if os.environ.get("BPP_WRITE_DOCS") == "1":
        DOCS_SHOT.write_bytes(png)


def test_hotkeys_review_an_episode_without_the_mouse(browser: Browser, review):
    url, root = review
    page = _open(browser, url, [])
    sc_path = root / f"ep_a.mcap.{TASK}.keyframes.json"
    page.get_by_text("query 1/9").wait_for()
    box = page.locator("input.mantine-NumberInput-input").first

    def at(seconds: float) -> Callable[[], bool]:
        return lambda: abs(float(box.input_value() or -1) - seconds) < 1e-6

    # The page lists the keys.
    table = page.locator("[data-hotkeys]")
    assert table.count() == 1
    for shown in ("Space", "←", "→", "Shift+←", "Shift+→", "K", "Delete", "A", "N"):
        assert f"<kbd>{shown}</kbd>" in table.inner_html()
    keys = page.keyboard
    keys.press("ArrowRight")  # 10 Hz cameras: one frame is 0.1 s
    _wait_for(at(0.1), "one frame forward")
    keys.press("ArrowRight")
    _wait_for(at(0.2), "another frame forward")
    keys.press("ArrowLeft")
    _wait_for(at(0.1), "one frame back")
    keys.press("Shift+ArrowRight")  # keyframes of ep_a: 2 s and 7 s
    _wait_for(at(2.0), "the first keyframe")
    page.get_by_text("query 3/9 at 2.00 s").wait_for()
    keys.press("Shift+ArrowRight")
    _wait_for(at(7.0), "the second keyframe")
    keys.press("Shift+ArrowLeft")
    _wait_for(at(2.0), "back to the first keyframe")
    keys.press("Delete")
    sc = _wait_for(_revision(sc_path, 1), "the deletion on disk")
    assert [k.t_ns for k in sc.keyframes] == [SEC + 7 * SEC]
    for _ in range(3):
        keys.press("ArrowRight")
    _wait_for(at(2.3), "three frames later")
    keys.press("k")
    sc = _wait_for(_revision(sc_path, 2), "the added keyframe on disk")
    assert [(k.t_ns, k.source) for k in sc.keyframes] == [
        (SEC + 2_300_000_000, "human"),
        (SEC + 7 * SEC, "vlm"),
    ]
    keys.press("a")
    sc = _wait_for(_revision(sc_path, 3), "the acceptance on disk")
    assert sc.review.status == "accepted"
    assert [e.op for e in sc.review.history] == ["delete", "add", "accept"]
    keys.press("n")
    _wait_for(lambda: _episode_value(page).startswith("ep_b.mcap"), "the next unreviewed")
    _wait_for(at(0.0), "the new episode at its start")
    keys.press("Space")
    _wait_for(lambda: float(box.input_value() or 0) >= 0.3, "playback to start")
    keys.press("Space")

    def paused() -> str | None:  # the time holds for a second: the pause has taken effect
        v = box.input_value()
        time.sleep(1.0)
        return v if box.input_value() == v else None

    # A tick already in flight when Space lands may still move it, so wait for it to hold;
    # held well before ep_b's 8 s end, it was the pause that stopped it, not the end.
    assert float(_wait_for(paused, "playback to pause")) < 7.0
    # Backspace deletes too (Mac laptops have no Delete key): ep_b's keyframes are 1 s and 5 s.
    v = float(box.input_value())
    for key in ["Shift+ArrowRight"] if v < 1.0 else ["Shift+ArrowLeft"] * (1 + (v > 5.0)):
        keys.press(key)
    _wait_for(at(1.0), "ep_b's first keyframe")
    keys.press("Backspace")
    sc_b = _wait_for(_revision(root / f"ep_b.mcap.{TASK}.keyframes.json", 1), "ep_b's deletion")
    assert [k.t_ns for k in sc_b.keyframes] == [SEC + 5 * SEC]


def test_ctrl_z_undoes_the_last_edit_as_a_new_saved_revision(browser: Browser, review):
    url, root = review
    page = _open(browser, url, [])
    sc_path = root / f"ep_a.mcap.{TASK}.keyframes.json"
    original = load(sc_path)
    page.get_by_text("query 1/9").wait_for()
    box = page.locator("input.mantine-NumberInput-input").first
    keys = page.keyboard
    keys.press("Shift+ArrowRight")  # ep_a's keyframes: 2 s and 7 s
    _wait_for(lambda: box.input_value() == "2", "the first keyframe")
    keys.press("Delete")
    _wait_for(_revision(sc_path, 1), "the deletion on disk")
    keys.press("Control+z")
    sc = _wait_for(_revision(sc_path, 2), "the undo on disk, as a new revision")
    assert sc.keyframes == original.keyframes
    assert sc.review.status == "unreviewed"
    assert [(e.op, e.revision) for e in sc.review.history] == [("delete", 1), ("undo", 2)]
    page.get_by_text("revision 2 · 2 keyframes").wait_for()
    page.locator("[data-outcome=saved]", has_text="undid delete at 2.00 s").wait_for()

    # An undo after someone else saved conflicts like any edit: their save stays.
    keys.press("ArrowRight")
    _wait_for(lambda: box.input_value() == "2.1", "one frame later")
    keys.press("k")
    mine = _wait_for(_revision(sc_path, 3), "the added keyframe on disk")
    theirs = save(sc_path, dataclasses.replace(mine, keyframes=()), mine)
    keys.press("Control+z")
    page.locator("[data-outcome=conflict]").wait_for()
    assert load(sc_path) == theirs
    page.get_by_text("revision 4 · 0 keyframes").wait_for()
    undo = page.get_by_role("button", name="Undo last edit (Ctrl+Z)")
    _wait_for(undo.is_disabled, "the Undo button off: nothing of this tab's left to undo")
    keys.press("Control+z")
    page.locator("[data-outcome=refused]", has_text="nothing to undo").wait_for()
    assert load(sc_path) == theirs


def test_a_new_tab_opens_the_next_unreviewed_episode(browser: Browser, review):
    url, root = review
    a_path = root / f"ep_a.mcap.{TASK}.keyframes.json"
    loaded = load(a_path)
    accepted = dataclasses.replace(
        loaded, review=dataclasses.replace(loaded.review, status="accepted")
    )
    save(a_path, accepted, loaded)
    page = _open(browser, url, [])
    _wait_for(lambda: _episode_value(page).startswith("ep_b.mcap"), "ep_b, the first unreviewed")
    page.get_by_text("status unreviewed").wait_for()
    # With every labeled episode reviewed, a new tab shows the first one.
    b_path = root / f"ep_b.mcap.{TASK}.keyframes.json"
    loaded_b = load(b_path)
    save(
        b_path,
        dataclasses.replace(loaded_b, review=dataclasses.replace(loaded_b.review, status="edited")),
        loaded_b,
    )
    other = _open(browser, url, [])
    _wait_for(lambda: _episode_value(other).startswith("ep_a.mcap"), "ep_a, the first episode")


def test_question_mark_shows_the_keys_and_escape_closes_them(browser: Browser, review):
    url, _root = review
    page = _open(browser, url, [])
    page.get_by_text("query 1/9").wait_for()
    overlay = page.get_by_role("dialog")
    assert overlay.count() == 0
    page.keyboard.press("?")
    overlay.wait_for()
    for shown in ("Ctrl+Z", "Shift+→", "Delete", "1 … 9", "Esc"):
        assert f"<kbd>{shown}</kbd>" in overlay.locator("[data-hotkeys]").inner_html()
    page.keyboard.press("Escape")
    overlay.wait_for(state="detached")
    page.keyboard.press("?")
    overlay.wait_for()
    page.keyboard.press("?")  # the same key hides it again
    overlay.wait_for(state="detached")


def _tile_widths(page: Page) -> list[float]:
    widths = page.evaluate(
        "() => [...document.querySelectorAll('[data-dock-leaf]')]"
        ".filter(p => p.querySelector('[data-bpp-cameras]'))"
        ".flatMap(p => [...p.querySelectorAll('img')])"
        ".map(i => i.getBoundingClientRect().width).filter(w => w > 0)"
    )
    return [float(w) for w in widths]


def test_camera_tiles_use_the_panel_and_one_camera_shows_large(browser: Browser, review):
    url, _root = review
    page = _new_page(browser, 1600, 1000)
    page.goto(url)
    page.get_by_text("query 1/9").wait_for()
    # Two 320x240 cameras: wider than their natural size, and both fit the window's height.
    two = _wait_for(
        lambda: (w := _tile_widths(page)) and len(w) == 2 and min(w) > 400 and w, "large tiles"
    )
    boxes = page.evaluate(
        "() => [...document.querySelectorAll('[data-dock-leaf]')]"
        ".filter(p => p.querySelector('[data-bpp-cameras]'))"
        ".flatMap(p => [...p.querySelectorAll('img')]).map(i => i.getBoundingClientRect().bottom)"
    )
    assert max(boxes) <= 1000
    page.keyboard.press("2")
    one = _wait_for(lambda: (w := _tile_widths(page)) and len(w) == 1 and w, "camera 2 alone")
    assert one[0] > 1.4 * max(two)
    page.keyboard.press("2")  # again: all cameras
    _wait_for(lambda: len(_tile_widths(page)) == 2, "both cameras again")
    page.get_by_role("button", name="cam_top").click()
    _wait_for(lambda: len(_tile_widths(page)) == 1, "camera 1 alone, by its button")
    page.get_by_role("button", name="All").click()
    _wait_for(lambda: len(_tile_widths(page)) == 2, "both cameras, by the All button")
    page.keyboard.press("3")  # the review episodes have two cameras
    page.locator("[data-outcome=refused]", has_text="this episode has 2 cameras").wait_for()
