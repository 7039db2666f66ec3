"""Reviewing at keyboard speed: the same review flow by hotkeys and by mouse clicks.

Writes `--episodes` labeled episodes (8 s, 2 cameras at 10 Hz, 320x240 JPEG, two VLM
keyframes each), starts the real review server on 127.0.0.1 and drives Debian's chromium
with Playwright through every episode, as a reviewer would:

  scrub three frames forward, go to the first keyframe, delete it, re-add it two frames
  later, accept the episode, go to the next unreviewed one.

- keys: → → →, Shift+→, Delete, → →, K, A, N (only the keyboard);
- mouse: three clicks on the slider track, a click on the track at the keyframe's mark,
  "Delete keyframe", a click on the track 0.2 s later, "Add keyframe", "Accept episode",
  "Next unreviewed".

Each step waits for its effect (the slider value in the page and the server's draw of the
frames for it, the sidecar revision on disk, the next episode), so the UI time per episode is
the time the page and server take for the whole flow; it leaves out the reviewer's own time.
For that, the table adds the Keystroke-Level Model's operator time (Card, Moran & Newell:
K 0.28 s a key, P 1.1 s to point, B 0.1 s a button press, H 0.4 s to move a hand between
keyboard and mouse).

    python benchmarks/review_keys.py [--episodes 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from playwright.sync_api import Page, sync_playwright

from data_schemas.sidecar import load
from data_schemas.tasks import get_task
from tests.support.review_episodes import TASK, write_labeled
from viewer.app import ReviewApp
from viewer.catalog import Catalog
from viewer.security import start_server

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]
#: KLM operators per episode (see the docstring): keys = 9 K; mouse = 7 P + 7 B (+ one H
#: to reach the mouse; the keyboard flow needs none).
KLM_S = {"keys": 9 * 0.28, "mouse": 7 * 1.1 + 7 * 0.1 + 0.4}


def wait(cond: Callable[[], Any], what: str, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.005)
    raise TimeoutError(f"timed out waiting for {what}")


class Review:
    def __init__(self, page: Page, root: Path, app: ReviewApp) -> None:
        self.page = page
        self.root = root
        self.app = app
        self.box = page.locator("input.mantine-NumberInput-input").first
        self.track = page.locator(".mantine-Slider-root").first
        self._draws = 0

    def value(self) -> float:
        return float(self.box.input_value() or -1)

    def drawn(self) -> bool:
        """The server drew (and sent) the frames for the slider value the page shows."""
        (view,) = self.app.views.values()
        s = view.session
        if len(view.latencies_ms) <= self._draws:
            return False
        if abs(s.t_ns - s.start_ns - round(self.value() * 1e9)) > 1_000_000:
            return False
        self._draws = len(view.latencies_ms)
        return True

    def at(self, seconds: float, tol: float = 1e-6) -> None:
        wait(lambda: abs(self.value() - seconds) <= tol, f"slider at {seconds}")
        wait(self.drawn, f"frames at {seconds} drawn")

    def episode(self) -> str:
        return self.page.get_by_role("combobox").first.input_value().split(" · ")[0]

    def revision(self, name: str, n: int) -> None:
        path = self.root / f"{name}.{TASK}.keyframes.json"
        wait(lambda: load(path).review.revision == n, f"{name} revision {n}")

    def next_shown(self, name: str) -> None:
        """The next episode is open (or, after the last, the page says none is left)."""
        done = self.page.locator("[data-outcome=refused]")
        wait(lambda: self.episode() != name or done.count() > 0, "the next episode")

    def click_track(self, seconds: float, duration: float = 8.0) -> None:
        box = self.track.bounding_box()
        assert box is not None
        x = box["x"] + box["width"] * seconds / duration
        self.page.mouse.click(x, box["y"] + box["height"] / 2)

    def by_keys(self, name: str) -> None:
        k = self.page.keyboard
        for i in range(3):
            k.press("ArrowRight")
            self.at(round(0.1 * (i + 1), 2))
        k.press("Shift+ArrowRight")
        self.at(2.0)
        k.press("Delete")
        self.revision(name, 1)
        k.press("ArrowRight")
        k.press("ArrowRight")
        self.at(2.2)
        k.press("k")
        self.revision(name, 2)
        k.press("a")
        self.revision(name, 3)
        k.press("n")
        self.next_shown(name)

    def by_mouse(self, name: str) -> None:
        for s in (1.0, 1.5, 1.8):
            before = self.value()
            self.click_track(s)
            wait(lambda b=before: self.value() != b, "the slider to move")  # type: ignore[misc]
            wait(self.drawn, "the frames drawn")
        self.click_track(2.0)
        self.at(2.0, 0.15)
        self.page.get_by_role("button", name="Delete keyframe").click()
        self.revision(name, 1)
        self.click_track(2.2)
        self.at(2.2, 0.15)
        self.page.get_by_role("button", name="Add keyframe").click()
        self.revision(name, 2)
        self.page.get_by_role("button", name="Accept episode").click()
        self.revision(name, 3)
        self.page.get_by_role("button", name="Next unreviewed").click()
        self.next_shown(name)


def run(flow: str, n: int, tmp: Path, browser: Any) -> list[float]:
    root = tmp / flow
    root.mkdir()
    for i in range(n):
        write_labeled(root, f"ep_{i:02d}.mcap", seconds=8.0, answers="nnyynnnyyn", size=(320, 240))
    server, _ = start_server("127.0.0.1", 0)
    app = ReviewApp(server, Catalog([root], TASK), get_task(TASK))
    page = browser.new_page(viewport={"width": 1440, "height": 900})
    try:
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        page.get_by_role("button", name="Add keyframe").wait_for(timeout=30_000)
        page.get_by_text("query 1/9").wait_for()
        r = Review(page, root, app)
        times = []
        for i in range(n):
            name = f"ep_{i:02d}.mcap"
            wait(lambda nm=name: r.episode() == nm, name)  # type: ignore[misc]
            page.get_by_text("query 1/9").wait_for()
            wait(lambda: r.value() == 0.0, "the slider at the start")
            r._draws = len(next(iter(app.views.values())).latencies_ms)
            t0 = time.perf_counter()
            (r.by_keys if flow == "keys" else r.by_mouse)(name)
            times.append(time.perf_counter() - t0)
        return times
    finally:
        page.close()
        app.stop()
        server.stop()


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    args = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as d, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            for flow in ("keys", "mouse"):
                rows[flow] = run(flow, args.episodes, Path(d), browser)
        finally:
            browser.close()
    print(f"review flow over {args.episodes} episodes (UI time per episode, s)")
    print(f"{'flow':<6} {'p50':>6} {'p95':>6} {'mean':>6} {'KLM operator s':>15} {'total s':>8}")
    for flow, xs in rows.items():
        p50, p95 = pct(xs, 0.5), pct(xs, 0.95)
        print(
            f"{flow:<6} {p50:>6.2f} {p95:>6.2f} {statistics.mean(xs):>6.2f} "
            f"{KLM_S[flow]:>15.2f} {p50 + KLM_S[flow]:>8.2f}"
        )
    k, m = rows["keys"], rows["mouse"]
    print(
        f"mouse / keys, UI p50: {pct(m, 0.5) / pct(k, 0.5):.2f}x; "
        f"with operator time: {(pct(m, 0.5) + KLM_S['mouse']) / (pct(k, 0.5) + KLM_S['keys']):.2f}x"
    )


if __name__ == "__main__":
    main()
