"""The review app: one viser GUI per browser tab, wired to a `Session`.

Layout: the control panel (right) holds the episode picker, playback, keyframe editing and
"why the VLM said so" (answers plot; the nearest query's answer, latency and cache flag).
On the left, one panel shows every camera of the episode at the slider time, as large as
the panel allows, or one camera large (`viewer.tiles`), and one beside it the images that
query sent (previous and current frame per detector camera). A new tab opens the first
labeled, unreviewed episode (the first episode when every one has been reviewed).

Every action has a hotkey (`viewer.keys.HOTKEYS`, registered with viser's command palette,
listed in the "Keys" folder and shown as an overlay on `?`): Space play/pause, ←/→ one
frame, Shift+←/→ previous/next keyframe, K add, Delete (or Backspace) remove the nearest
keyframe, A accept, N next unreviewed, Ctrl+Z undo this tab's last edit (a new saved
revision), 1-9 one camera large, 0 all cameras.

Slider moves are coalesced: while a frame set is being sent, newer slider values replace
older pending ones, so a fast scrub never queues stale work.
"""

from __future__ import annotations

import contextlib
import html
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, cast

import viser
from viser._gui_handles import GuiModalHandle
from viser._messages import GuiSliderMark, HotkeyKey

from data_schemas.errors import BppError
from data_schemas.sidecar import Sidecar
from data_schemas.tasks import Task
from viewer import keys
from viewer.catalog import Catalog, Entry
from viewer.frames import CameraFrame, EpisodePool, FrameSource
from viewer.plot import answers_base, cursor_svg, legend_html
from viewer.robot import JointTrack, Robot, RobotView
from viewer.session import EditOp, Outcome, Session
from viewer.tiles import PLACEHOLDER, CameraTiles, set_jpeg

log = logging.getLogger(__name__)

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")
PLAY_HZ = 15.0
SENT_PANEL_PX = 320
MAIN_PANEL_PX = 460
#: Slider marks get labels only while they stay readable.
MAX_LABELED_MARKS = 12


def _assign(handle: Any, value: object) -> None:
    """Set a GUI input's value from the server (viser's setter; mypy sees it read-only)."""
    handle.value = value


_COLORS: dict[str, Literal["green", "red", "yellow"]] = {
    "saved": "green",
    "conflict": "red",
    "refused": "yellow",
    "error": "red",
}


class ClientView:
    """The GUI of one connected tab and its session."""

    def __init__(self, app: ReviewApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.session = Session(app.catalog, app.pool)
        self.lock = threading.RLock()
        self.latencies_ms: deque[float] = deque(maxlen=10_000)
        self._suppress = 0
        self._pending_s: float | None = None
        self._busy = False
        self._seek_lock = threading.Lock()
        self._label_to_key: dict[str, str] = {}
        #: the `?` overlay while it is shown
        self._help: GuiModalHandle | None = None
        #: per detector camera: (previous-query image or None when not sent, current image)
        self._query_images: list[tuple[viser.GuiImageHandle | None, viser.GuiImageHandle]] = []
        #: the answers plot without its cursor, for the sidecar object it was drawn from
        self._plot_base: tuple[Sidecar | None, str] = (None, "")
        self._build()

    # ------------------------------------------------------------------ layout
    def _build(self) -> None:
        gui = self.client.gui
        gui.configure_theme(show_share_button=False, control_width="large")
        gui.set_panel_label(f"bpp review · {self.app.task.name}")
        # The cameras alone in the left dock region: viser's set_width sets a region's width
        # (split among its columns in proportion), so only a lone column gets what it asks
        # for. The sent images float at the top right of the space in between.
        self.cam_panel = gui.add_panel()
        self.cam_tab = self.cam_panel.add_tab("Cameras")
        self.cam_panel.dock_left()
        self.tiles = CameraTiles(gui, self.cam_tab, self.cam_panel)
        self.sent_panel = gui.add_panel()
        self.query_folder = self.sent_panel.add_tab("Sent to the VLM")
        self.sent_panel.float(x=-12, y=12, width=SENT_PANEL_PX)
        gui.main_panel.dock_right()
        gui.main_panel.set_width(MAIN_PANEL_PX)

        labels = self._labels()
        with gui.add_folder("Episode"):
            self.dropdown = gui.add_dropdown("Episode", labels, initial_value=labels[0])
            self.next_btn = gui.add_button("Next unreviewed")
            self.accept_btn = gui.add_button("Accept episode", color="green")
            self.info = gui.add_html("")
        with gui.add_folder("Playback"):
            self.slider = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.play_btn = gui.add_button("Play")
            self.pause_btn = gui.add_button("Pause")
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
        with gui.add_folder("Keyframes"):
            self.add_btn = gui.add_button("Add keyframe")
            self.del_btn = gui.add_button("Delete keyframe", color="red")
            self.nudge_back_btn = gui.add_button("◀ Nudge")
            self.nudge_fwd_btn = gui.add_button("Nudge ▶")
            self.undo_btn = gui.add_button("Undo last edit (Ctrl+Z)")
            self.last_action = gui.add_html("")
        with gui.add_folder("Keys (?)", expand_by_default=False):
            self.keys_help = gui.add_html(keys.help_html())
        with gui.add_folder("Why the VLM said so"):
            self.plot = gui.add_html("")
            gui.add_html(legend_html())
            self.query_info = gui.add_html("")

        robot = self.app.robot
        self.robot_view = RobotView(self.client.scene, robot) if robot else None
        self.track: JointTrack | None = None

        self.dropdown.on_update(self._on_pick)
        self.next_btn.on_click(lambda _: self._next_unreviewed())
        self.accept_btn.on_click(lambda _: self._edit("accept"))
        self.add_btn.on_click(lambda _: self._edit("add"))
        self.del_btn.on_click(lambda _: self._edit("delete"))
        self.nudge_back_btn.on_click(lambda _: self._edit("nudge_back"))
        self.nudge_fwd_btn.on_click(lambda _: self._edit("nudge_forward"))
        self.undo_btn.on_click(lambda _: self._edit("undo"))
        self.play_btn.on_click(lambda _: self._set_playing(True))
        self.pause_btn.on_click(lambda _: self._set_playing(False))
        self.speed.on_update(self._on_speed)
        self.slider.on_update(lambda ev: self.request_seek(float(ev.target.value)))
        self._register_hotkeys()
        cat = self.app.catalog
        first = cat.next_unreviewed() or cat.lookup(self._label_to_key[labels[0]])
        if first is not None:
            self.open(first)

    def _register_hotkeys(self) -> None:
        gui = self.client.gui
        for h in keys.HOTKEYS:
            # `?` is not in viser's HotkeyKey names; the page matches it by its character.
            key = cast(HotkeyKey, h.key)
            cmd = gui.add_command(h.label, description=h.shown, hotkey=key, modifier=h.modifier)
            cmd.on_trigger(self._trigger(h.action, h.camera))

    def _trigger(self, action: keys.Action, camera: int) -> Callable[[Any], None]:
        return lambda _: self.hotkey(action, camera)

    def hotkey(self, action: keys.Action, camera: int = 0) -> None:
        """Do what the key bound to `action` does (also called by tests and benchmarks);
        `camera`: for `show_camera`, which one (1-based, 0: all).

        Moves read and set the slider under the view's lock, so keys pressed faster than
        the server answers (a held arrow key) each count, from where the last one landed.
        Edits take the lock themselves (and refresh other tabs after releasing it)."""
        if action == "play_pause":
            with self.lock:
                self._set_playing(not self.session.playing)
        elif action in ("prev_frame", "next_frame"):
            with self.lock:
                self._step_frame(-1 if action == "prev_frame" else 1)
        elif action in ("prev_keyframe", "next_keyframe"):
            with self.lock:
                self._step_keyframe(-1 if action == "prev_keyframe" else 1)
        elif action == "next_unreviewed":
            self._next_unreviewed()
        elif action in ("add", "delete", "accept", "undo"):
            self._edit(action)
        elif action == "show_camera":
            with self.lock:
                why = self.tiles.show(camera)
            if why is not None:
                self._report(Outcome("refused", why))
        elif action == "help":
            self.toggle_help()
        elif action == "close_help":
            self.toggle_help(False)

    def toggle_help(self, show: bool | None = None) -> None:
        """Show or hide the `?` overlay listing the keys (`show` None: the other way)."""
        with self.lock:
            shown = self._help is not None
            if show is None:
                show = not shown
            if show == shown:
                return
            if self._help is not None:
                self._help.close()
                self._help = None
                return
            gui = self.client.gui
            with gui.add_modal("Keys") as modal:
                gui.add_html(keys.help_html())
                gui.add_button("Close (Esc)").on_click(lambda _: self.toggle_help(False))
            self._help = modal

    def _move_slider(self, t_s: float | None) -> None:
        if t_s is not None:
            self.session.playing = False
            _assign(self.slider, round(min(t_s, float(self.slider.max)), 2))

    def _step_frame(self, direction: Literal[-1, 1]) -> None:
        s = self.session
        src = s.source
        if src is None or not src.cameras:
            return
        times = src.episode.topics[src.cameras[0]].times_ns
        t_ns = s.start_ns + round(float(self.slider.value) * 1e9)
        self._move_slider(keys.frame_step(times, t_ns, s.start_ns, direction))

    def _step_keyframe(self, direction: Literal[-1, 1]) -> None:
        s = self.session
        sc = s.sidecar
        if sc is None or not sc.keyframes:
            self._report(Outcome("refused", "this episode has no keyframes"))
            return
        kfs = [k.t_ns for k in sc.keyframes]
        self._move_slider(keys.keyframe_step(kfs, float(self.slider.value), s.start_ns, direction))

    def _labels(self, labels: list[str] | None = None) -> list[str]:
        cat = self.app.catalog
        labels = cat.labels() if labels is None else labels
        self._label_to_key = {lab: e.key for lab, e in zip(labels, cat.entries, strict=True)}
        return labels

    # ------------------------------------------------------------------ episode
    def _on_pick(self, event: Any) -> None:
        if self._suppress:
            return
        key = (
            self._label_to_key.get(event.target.value)
            if isinstance(event.target.value, str)
            else None
        )
        entry = self.app.catalog.lookup(key)
        if entry is None:
            self.refresh_options()  # an unknown value: show the real list again
            return
        if entry != self.session.entry:
            self.open(entry)

    def _next_unreviewed(self) -> None:
        entry = self.app.catalog.next_unreviewed(self.session.entry)
        if entry is None:
            self._report(Outcome("refused", "every labeled episode has been reviewed"))
            return
        self.open(entry)

    def open(self, entry: Entry) -> None:
        """Show `entry`: rebuild camera images and the slider, then draw its start."""
        with self.lock:
            try:
                self.session.open(entry)
            except BppError as e:
                self._report(Outcome("error", str(e)))
                return
            self._rebuild_for_episode()
            self.refresh_options()
            if self.robot_view is not None and self.session.source is not None:
                try:
                    self.track = self.app.joint_track(self.session.source)
                except BppError as e:
                    self.track = None
                    self._report(Outcome("error", str(e)))
            self.request_seek(0.0)
        threading.Thread(target=self._check_fresh, args=(entry,), daemon=True).start()

    def _check_fresh(self, entry: Entry) -> None:
        """Hash the episode off the GUI threads, then flag a sidecar made from other bytes."""
        try:
            self.session.hash_episode()
        except (OSError, AssertionError):
            return
        with self.lock:
            if self.session.entry == entry and self.session.stale:
                self._refresh_keyframes()

    def _rebuild_for_episode(self) -> None:
        s = self.session
        assert s.source is not None
        self._remove_query_images()
        self.tiles.rebuild(s.source.cameras)
        dur = max(0.01, (s.end_ns - s.start_ns) / 1e9)
        self._suppress += 1
        try:
            self.slider.max = round(dur, 2)
            _assign(self.slider, 0.0)
        finally:
            self._suppress -= 1
        self._rebuild_query_images()
        self._refresh_keyframes()

    def _remove_query_images(self) -> None:
        for a, b in self._query_images:
            if a is not None:
                a.remove()
            b.remove()
        self._query_images = []

    def _rebuild_query_images(self) -> None:
        self._remove_query_images()
        sc, src = self.session.sidecar, self.session.source
        if sc is None or src is None:
            return
        gui = self.client.gui
        with self.query_folder:
            for cam in sc.detector.cameras:
                if cam in src.episode.topics:
                    prev = (
                        gui.add_image(PLACEHOLDER, label=f"previous · {cam}", format="jpeg")
                        if sc.detector.use_previous
                        else None
                    )
                    cur = gui.add_image(PLACEHOLDER, label=f"current · {cam}", format="jpeg")
                    self._query_images.append((prev, cur))

    def refresh_options(self, labels: list[str] | None = None) -> None:
        """Show every episode's review status in the dropdown, keeping the selection.

        `labels`: `Catalog.labels()` when the caller has them (one listing for all tabs);
        the catalog re-reads only sidecars changed on disk since it last read them."""
        with self.lock:
            labels = self._labels(labels)
            current = next(
                (
                    lab
                    for lab, k in self._label_to_key.items()
                    if self.session.entry and k == self.session.entry.key
                ),
                labels[0],
            )
            self._suppress += 1
            try:
                self.dropdown.options = labels
                _assign(self.dropdown, current)
            finally:
                self._suppress -= 1

    def _refresh_keyframes(self) -> None:
        """Slider marks, episode info line and the plot, after a load or an edit."""
        s = self.session
        sc = s.sidecar
        kfs = sc.keyframes if sc is not None else ()
        label = len(kfs) <= MAX_LABELED_MARKS
        self.slider._marks = (
            tuple(
                GuiSliderMark(
                    value=round((k.t_ns - s.start_ns) / 1e9, 2),
                    label=f"K{i + 1}" if label else None,
                )
                for i, k in enumerate(kfs)
            )
            or None
        )
        if sc is None:
            text = (
                html.escape(s.sidecar_error)
                if s.sidecar_error
                else ("unlabeled: run <code>bpp-label</code> first to review keyframes")
            )
        else:
            text = (
                f"status <b>{sc.review.status}</b> · revision {sc.review.revision} · "
                f"{len(kfs)} keyframes · {len(sc.queries)} queries"
                + ("" if sc.complete else f" · <b>incomplete</b> ({sc.n_unknown} unknown)")
            )
            if s.stale:
                text += (
                    '<br><b style="color:#c92a2a">the episode file changed since it was '
                    "labeled</b>: keyframes may not match; relabel with <code>bpp-label</code>"
                )
        self.info.content = f'<div style="font: 12px sans-serif">{text}</div>'
        self.undo_btn.disabled = not s.can_undo()

    # ------------------------------------------------------------------ playback
    def _on_speed(self, event: Any) -> None:
        value = event.target.value
        if value in SPEEDS:
            self.session.speed = float(value.rstrip("x"))

    def _set_playing(self, playing: bool) -> None:
        s = self.session
        if playing and s.t_ns >= s.end_ns:
            _assign(self.slider, 0.0)
        s.playing = playing and s.source is not None

    def tick(self, dt_s: float) -> None:
        """Advance playback by `dt_s` wall seconds (called by the app's player thread)."""
        s = self.session
        if not s.playing:
            return
        t = float(self.slider.value) + dt_s * s.speed
        if t >= float(self.slider.max):
            t = float(self.slider.max)
            s.playing = False
        _assign(self.slider, round(t, 2))

    # ------------------------------------------------------------------ drawing
    def request_seek(self, t_s: float) -> None:
        """Show time `t_s` (seconds from the episode start); coalesces rapid requests."""
        if self._suppress or not isinstance(t_s, float | int) or not math.isfinite(t_s):
            return
        t0 = time.perf_counter()
        with self._seek_lock:
            self._pending_s = t_s
            if self._busy:
                return
            self._busy = True
        while True:
            with self._seek_lock:
                pending, self._pending_s = self._pending_s, None
                if pending is None:
                    self._busy = False
                    return
            try:
                self.draw(pending)
            except BppError as e:
                self._report(Outcome("error", str(e)))
            except Exception:  # a GUI callback must never die silently
                log.exception("drawing t=%s failed", pending)
            self.latencies_ms.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()

    def draw(self, t_s: float) -> None:
        """Send the frames, plot cursor and nearest query for time `t_s`."""
        with self.lock:
            s = self.session
            if s.source is None:
                return
            s.seek(s.start_ns + round(t_s * 1e9))
            frames = s.frames()
            with self.client.atomic():
                for f in frames:
                    self.tiles.set_frame(f.topic, f.jpeg)
                self._draw_query()
                if self.robot_view is not None and self.track is not None:
                    self.robot_view.pose(self.track.at(s.t_ns))
            self.client.flush()

    def _draw_query(self) -> None:
        s = self.session
        sc = s.sidecar
        if sc is None:
            self.plot.content = ""
            self.query_info.content = ""
            return
        if self._plot_base[0] is not sc:  # drawn once per loaded or saved sidecar
            self._plot_base = (sc, answers_base(sc.queries, sc.keyframes, s.start_ns, s.end_ns))
        self.plot.content = self._plot_base[1] + cursor_svg(s.t_ns, s.start_ns, s.end_ns)
        qv = s.nearest_query()
        if qv is None:
            self.query_info.content = '<div style="font: 12px sans-serif">no queries</div>'
            return
        q = qv.query
        rel = (q.t_ns - s.start_ns) / 1e9
        raw = html.escape(q.raw[:400])
        self.query_info.content = (
            '<div style="font: 12px sans-serif">'
            f"query {qv.index + 1}/{len(sc.queries)} at {rel:.2f} s · answer "
            f"<b>{q.answer}</b> · latency {q.latency_ms:.0f} ms · "
            f"{'cached' if q.cached else 'not cached'}<br>raw: <code>{raw}</code></div>"
        )
        for (prev_h, cur_h), (cam, prev, cur) in zip(self._query_images, qv.images, strict=False):
            if prev_h is not None:
                prev_h.label = f"previous · {cam} · {self._frame_label(prev)}"
                set_jpeg(prev_h, _jpeg(prev))
            cur_h.label = f"current · {cam} · {self._frame_label(cur)}"
            set_jpeg(cur_h, _jpeg(cur))

    def _frame_label(self, frame: CameraFrame | None) -> str:
        if frame is None or frame.t_ns is None:
            return "no frame yet"
        return f"frame at {(frame.t_ns - self.session.start_ns) / 1e9:.2f} s"

    # ------------------------------------------------------------------ edits
    def _edit(self, op: EditOp) -> None:
        with self.lock:
            had_sidecar = self.session.sidecar is not None
            outcome = self.session.edit(op)
            self._refresh_keyframes()
            if outcome.kind == "conflict" or had_sidecar != (self.session.sidecar is not None):
                self._rebuild_query_images()
            self._report(outcome)
            self.request_seek(float(self.slider.value))
        if outcome.kind in ("saved", "conflict"):
            self.app.refresh_all_options()

    def _report(self, outcome: Outcome) -> None:
        color = _COLORS[outcome.kind]
        title = {
            "saved": "Saved",
            "conflict": "Conflict: not saved",
            "refused": "Not done",
            "error": "Error",
        }[outcome.kind]
        self.last_action.content = (
            f'<div data-outcome="{outcome.kind}" style="font: 12px sans-serif">'
            f"<b>{title}</b>: {html.escape(outcome.message)}</div>"
        )
        # The status line above already says it when the tab is gone.
        with contextlib.suppress(Exception):
            self.client.add_notification(
                title, outcome.message, color=color, auto_close_seconds=6.0
            )

    def close(self) -> None:
        self.session.close()


def _jpeg(frame: CameraFrame | None) -> bytes | None:
    return None if frame is None else frame.jpeg


class ReviewApp:
    """The review server's application state: catalog, open episodes and client views."""

    def __init__(
        self,
        server: viser.ViserServer,
        catalog: Catalog,
        task: Task,
        pool: EpisodePool | None = None,
        robot: Robot | None = None,
    ) -> None:
        self.server = server
        self.catalog = catalog
        self.task = task
        self.pool = pool or EpisodePool()
        self.robot = robot
        self._tracks: dict[Path, JointTrack | None] = {}
        self._tracks_lock = threading.Lock()
        self.views: dict[int, ClientView] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.on_view: Callable[[ClientView], None] | None = None
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self._player = threading.Thread(target=self._play_loop, name="bpp-view-player", daemon=True)
        self._player.start()
        # Read every sidecar's status once now, so the first tab's episode list is ready
        # sooner (a tab that connects meanwhile waits for this one listing, not its own).
        threading.Thread(target=self._warm_catalog, name="bpp-view-catalog", daemon=True).start()

    def _warm_catalog(self) -> None:
        try:
            self.catalog.labels()
        except Exception:  # the tabs list it again and report what is wrong
            log.debug("listing the catalog failed", exc_info=True)

    def _connect(self, client: viser.ClientHandle) -> None:
        view = ClientView(self, client)
        with self._lock:
            self.views[client.client_id] = view
        if self.on_view is not None:
            self.on_view(view)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
        if view is not None:
            view.close()

    def joint_track(self, source: FrameSource) -> JointTrack | None:
        """The episode's joint states for the robot view, read once per episode."""
        path = source.episode.path
        with self._tracks_lock:
            if path in self._tracks:
                return self._tracks[path]
        with source.lock:  # readers are not thread-safe
            track = JointTrack.from_episode(source.episode)
        with self._tracks_lock:
            self._tracks[path] = track
        return track

    def refresh_all_options(self) -> None:
        """Every tab's dropdown from one catalog listing (not one listing per tab)."""
        with self._lock:
            views = list(self.views.values())
        labels = self.catalog.labels()
        for v in views:
            try:
                v.refresh_options(labels)
            except Exception:  # a tab that just closed
                log.debug("refreshing a closed tab failed", exc_info=True)

    def _play_loop(self) -> None:
        period = 1.0 / PLAY_HZ
        last = time.perf_counter()
        while not self._stop.wait(period):
            now = time.perf_counter()
            dt, last = now - last, now
            with self._lock:
                views = list(self.views.values())
            for v in views:
                try:
                    v.tick(dt)
                except Exception:
                    log.debug("playback tick failed", exc_info=True)

    def stop(self) -> None:
        self._stop.set()
        self._player.join(timeout=2.0)
        self.pool.close()
