"""The "Robot" tab: the Panda clears the shown scene in a chosen order, mirrored in the 3D view.

``RobotPanel`` holds the GUI elements; ``RobotController`` is the tab's arm-preview state —
the run, its recording, play / pause / step / reset — and is what callbacks, tests and
benchmarks call. The simulation runs in the controller's own thread (with its own PyBullet
client), never on viser's event loop; frames are paced to the chosen speed and drawn at most
``MAX_DRAW_FPS`` times a second. A finished run is kept as a recording: the timeline slider
scrubs through it, and it can be downloaded as a ``.viser`` file or a GIF.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p
import viser

from annotator import FormatError, Labels, Scene, Store
from sim.arm import ArmConfig, ArmFrame, ArmRun, PickOutcome
from sim.scene_world import PreviewUnavailable
from sim.sequence import make_plan, start_run

from .robot_view import RobotView
from .text_views import escape_markdown

log = logging.getLogger(__name__)

ORDER_LABELS = {"Labelled relations": "labels", "Model prediction": "predicted",
                "Model, re-planned after each pick": "replanned",
                "Random": "random", "Reverse": "reverse"}
GRASP_LABELS = {"Analytic (top grasp on points)": "analytic", "Labelled rectangles": "labels",
                "Grasp networks (GR-ConvNet + GG-CNN)": "predicted"}
PLAY, PAUSE, STEP, RESET = "▶ Play", "Pause", "Step", "↺ Reset"  # glyphs every font has
MAX_DRAW_FPS = 30.0


class RobotPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        self.order = gui.add_dropdown("Order", options=tuple(ORDER_LABELS))
        self.grasps = gui.add_dropdown("Grasps", options=tuple(GRASP_LABELS))
        self.controls = gui.add_button_group("Run", (PLAY, PAUSE, STEP, RESET))
        self.speed = gui.add_slider("Speed", min=0.25, max=4.0, step=0.25, initial_value=1.0)
        self.status = gui.add_markdown("Press **▶ Play** to watch the Panda clear this scene.")
        self.steps = gui.add_markdown("")
        self.summary = gui.add_markdown("")
        self.timeline = gui.add_slider("Timeline", min=0, max=1, step=1, initial_value=0,
                                       disabled=True,
                                       hint="Recorded frames of the run (the status line shows "
                                            "the time in seconds): drag to replay one.")
        self.save_viser = gui.add_button("Save .viser recording", disabled=True,
                                         icon=viser.Icon.DOWNLOAD)
        self.save_gif = gui.add_button("Save GIF", disabled=True, icon=viser.Icon.MOVIE)


@dataclass
class Options:
    order: str = "labels"
    grasps: str = "analytic"
    speed: float = 1.0


def outcome_line(k: int, outcome: PickOutcome, looked=None) -> str:
    """One pick's line; ``looked``: the re-planning step that chose it (``ReplanStep``)."""
    mark = "safe" if outcome.safe else "disturbed" if outcome.removed else "FAILED"
    line = f"{k + 1}. **{mark}** · {outcome.describe()}"
    if looked is not None:
        line += (f" · looked again: {looked.detections} found, {looked.on_table} on the table"
                 + (" (none of them untried: took the next by id)" if looked.unseen else ""))
    return line


class RobotController:
    """One tab's arm preview. States: ``idle`` (nothing built), ``ready``, ``playing``,
    ``paused``, ``done``, ``error``."""

    def __init__(self, client: viser.ClientHandle, store: Store, panel: RobotPanel,
                 show_scene_layers: Callable[[bool], None] | None = None,
                 predict_order: Callable[[Scene, Labels], list[int]] | None = None,
                 config: ArmConfig = ArmConfig(),
                 predict_grasps: Callable[[Scene, Labels, float], dict] | None = None,
                 replanner: Callable[..., object] | None = None) -> None:
        self.client = client
        self.store = store
        self.panel = panel
        self.options = Options()
        self.config = config
        self._show_scene_layers = show_scene_layers or (lambda visible: None)
        self._predict_order = predict_order
        self._predict_grasps = predict_grasps
        # (scene, labels, grasps?, max opening) → a closed-loop chooser with ``close()``
        self._replanner = replanner
        self._chooser = None
        self.key: str | None = None
        self._unavailable: str | None = None  # why the shown scene cannot be shown
        self.state = "idle"
        self.message = ""
        self.run: ArmRun | None = None
        self.view: RobotView | None = None
        self.recording: list[ArmFrame] = []
        self.outcomes: list[PickOutcome] = []
        self.draw_times: list[float] = []  # perf_counter of every frame drawn (for the fps check)
        self._frames = None
        self._pb: int | None = None
        self._lock = threading.RLock()  # guards the run, the view and the state
        self._stop = threading.Event()
        self._step_only = False
        self._thread: threading.Thread | None = None
        self._wire()

    # -- commands ------------------------------------------------------------------------------
    def set_scene(self, key: str | None, unavailable: str | None = None) -> None:
        """The tab shows another scene: drop the run (the preview is rebuilt on Play).
        ``unavailable``: why the app cannot show this scene; Play then says so instead of
        previewing what scene.json alone describes."""
        self._halt()
        with self._lock:
            self._discard()
            self.key = key
            self._unavailable = unavailable
            self._set_state("idle", "Press **▶ Play** to watch the Panda clear this scene.")
        self._show_scene_layers(True)

    def reset(self) -> bool:
        """Build the scene's world and the arm, draw them at the start. False (with the reason
        in the status) when the scene cannot be previewed."""
        self._halt()
        ok = self._rebuild()
        # outside our lock: the session takes its own lock to toggle its layers (a scene
        # switch holds the session's lock and then asks for ours)
        self._show_scene_layers(not ok)
        return ok

    def _rebuild(self) -> bool:
        with self._lock:
            self._discard()
            if self.key is None:
                self._set_state("error", "No scene is shown.")
                return False
            if self._unavailable is not None:
                return self._cannot_preview(self._unavailable)
            try:
                scene, labels = self.store.load(self.key)
                order = self._order(scene, labels)
                plan = make_plan(scene, labels, order, self.options.grasps, seed=0,
                                 predicted_grasps=self._grasps(scene, labels), config=self.config)
                if self._pb is None:
                    self._pb = p.connect(p.DIRECT)
                self.run = start_run(self._pb, scene, labels, plan, self.config)
            except PreviewUnavailable as exc:
                return self._cannot_preview(str(exc))
            except FormatError as exc:  # a bad scene file: expected, said in the panel
                log.warning("robot preview of %r: %s", self.key, exc)
                return self._cannot_preview(str(exc))
            except Exception as exc:  # never a traceback in the browser
                log.exception("robot preview of %r failed", self.key)
                return self._cannot_preview(f"{type(exc).__name__}: {exc}")
            self._frames = self.run.frames()
            first = next(self._frames)
            self.recording = [first]
            self.view = RobotView(self.client, self.run)
            with self.client.atomic():
                self.view.show(first)
            self._frame_camera()
            names = ", ".join(f"#{i}" for i in self.run.order) if self.run.choose is None \
                else "the model looks again before each pick"
            self._set_state("ready", f"Order ({self._order_name()}): {names}")
            self._update_texts()
            return True

    def play(self) -> None:
        """Run (or resume) to the end."""
        self._start(step_only=False)

    def step(self) -> None:
        """Run the next pick, then pause."""
        self._start(step_only=True)

    def pause(self) -> None:
        self._halt()
        with self._lock:
            if self.state == "playing":
                self._set_state("paused", "Paused.")

    def scrub(self, index: int) -> None:
        """Show frame ``index`` of the recording (a finished or paused run)."""
        with self._lock:
            if self.view is None or not self.recording or self.state == "playing":
                return
            frame = self.recording[max(0, min(index, len(self.recording) - 1))]
            with self.client.atomic():
                self.view.show(frame)
            n = self.run.summary.n_objects
            self.panel.status.content = (f"t = {frame.t:.1f} s · pick {min(frame.pick + 1, n)}"
                                         f"/{n} · {frame.phase}")

    def wait(self, timeout: float = 60.0) -> str:
        """Wait for the simulation thread to stop (tests, benchmarks); returns the state."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return self.state

    def close(self) -> None:
        """The tab closed: stop and free the PyBullet client."""
        self._halt()
        with self._lock:
            self._discard()
            if self._pb is not None:
                p.disconnect(self._pb)
                self._pb = None

    # -- the simulation thread -----------------------------------------------------------------
    def _start(self, step_only: bool) -> None:
        with self._lock:
            if self.state == "playing":
                self._step_only = step_only
                return
            needs_world = self.state in ("idle", "error", "done")
        if needs_world and not self.reset():
            return
        with self._lock:
            if self.state == "playing":
                return
            self._stop.clear()
            self._step_only = step_only
            self._set_state("playing", "Simulating…")
            self.panel.timeline.disabled = True
            self._thread = threading.Thread(target=self._loop, name="robot-sim", daemon=True)
            self._thread.start()

    def _loop(self) -> None:
        try:
            self._simulate()
        except Exception as exc:  # a bug must not kill the tab: say so and keep serving
            log.exception("robot simulation failed")
            with self._lock:
                self._set_state("error", f"**The simulation stopped.** {type(exc).__name__}: "
                                         f"{exc}")

    def _simulate(self) -> None:
        wall0, sim0 = time.perf_counter(), self.recording[-1].t if self.recording else 0.0
        last_draw = 0.0
        while not self._stop.is_set():
            with self._lock:
                frame = next(self._frames, None)
                if frame is None:
                    break
                self.recording.append(frame)
            # pace simulated time to wall time × speed (the simulation may also be slower)
            lag = (frame.t - sim0) / max(self.options.speed, 1e-3) - (time.perf_counter() - wall0)
            if lag > 0:
                self._stop.wait(lag)
            now = time.perf_counter()
            important = frame.outcome is not None or frame.done
            if important or now - last_draw >= 1.0 / MAX_DRAW_FPS:
                with self._lock:
                    with self.client.atomic():
                        self.view.show(frame)
                    self.draw_times.append(now)
                last_draw = now
            if frame.outcome is not None:
                self._on_outcome(frame.outcome)
                if self._step_only:
                    with self._lock:
                        self._set_state("paused", f"Paused after pick {len(self.outcomes)}.")
                        self._enable_timeline()
                    return
            if frame.done:
                with self._lock:
                    self._set_state("done", "Finished: scrub the timeline to replay.")
                    self._enable_timeline()
                return

    def _on_outcome(self, outcome: PickOutcome) -> None:
        with self._lock:
            self.outcomes.append(outcome)
            bad = set(outcome.disturbed) | set(outcome.fallen_off) | set(outcome.toppled)
            if not outcome.removed:
                bad.add(outcome.object_id)
            if bad and self.view is not None:
                self.view.highlight(sorted(bad))
            self._update_texts()
        if outcome.fallen_off or outcome.status == "unreachable":
            what = "fell off the table" if outcome.fallen_off else "is out of reach"
            self.client.add_notification(f"Pick {len(self.outcomes)}: an object {what}",
                                         outcome.describe(), color="red",
                                         auto_close_seconds=8.0)

    # -- helpers -------------------------------------------------------------------------------
    def _order(self, scene: Scene, labels: Labels):
        if self.options.order == "replanned":
            if self._replanner is None:
                raise PreviewUnavailable("no relation model is available for a re-planned order")
            self._chooser = self._replanner(scene, labels, self.options.grasps == "predicted",
                                            2 * self.config.stroke_m)
            return self._chooser
        if self.options.order != "predicted":
            return self.options.order
        if self._predict_order is None:
            raise PreviewUnavailable("no relation model is available for a predicted order")
        return self._predict_order(scene, labels)

    def _grasps(self, scene: Scene, labels: Labels) -> dict | None:
        if self.options.grasps != "predicted":
            return None
        if self.options.order == "replanned":
            return {}  # each pick's grasp comes from the view the model chose it from
        if self._predict_grasps is None:
            raise PreviewUnavailable("no grasp network is available for predicted grasps")
        return self._predict_grasps(scene, labels, 2 * self.config.stroke_m)

    def _order_name(self) -> str:
        return next(k for k, v in ORDER_LABELS.items() if v == self.options.order)

    def _halt(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=10)
        self._thread = None

    def _discard(self) -> None:
        if self.view is not None:
            self.view.remove()
            self.view = None
        self.run, self._frames = None, None
        if self._chooser is not None:
            self._chooser.close()
            self._chooser = None
        self.recording, self.outcomes = [], []
        self.panel.timeline.disabled = True
        self.panel.save_viser.disabled = True
        self.panel.save_gif.disabled = True
        self.panel.steps.content = ""
        self.panel.summary.content = ""

    def _frame_camera(self) -> None:
        """Step back so the pile, the arm and the bin are all in view (once the tab has
        reported its camera; before that the server's initial camera applies)."""
        camera = self.client.camera
        if camera.update_timestamp == 0.0 or self.run is None:
            return
        run = self.run
        target = (run.centre + np.r_[run.bin_centre, 0.0] + np.asarray(run.base)) / 3
        try:
            camera.up_direction = (0.0, 0.0, 1.0)
            camera.position = tuple(target + np.array([1.1, -0.9, 0.9]))
            camera.look_at = tuple(target + np.array([0.0, 0.0, 0.1]))
        except (ValueError, AssertionError):
            log.warning("could not frame the camera of client %s", self.client.client_id)

    def _cannot_preview(self, reason: str) -> bool:
        """Say why the shown scene cannot be previewed; False, for ``reset``."""
        self._set_state("error", f"**Cannot preview this scene.** {escape_markdown(reason)}")
        return False

    def _set_state(self, state: str, message: str) -> None:
        self.state, self.message = state, message
        self.panel.status.content = message

    def _update_texts(self) -> None:
        looked = list(getattr(self._chooser, "steps", []))
        self.panel.steps.content = "\n".join(
            outcome_line(k, o, looked[k] if k < len(looked) else None)
            for k, o in enumerate(self.outcomes))
        if self.run is not None:
            self.panel.summary.content = self.run.summary.markdown()

    def _enable_timeline(self) -> None:
        n = len(self.recording)
        self.panel.timeline.max = max(n - 1, 1)
        self.panel.timeline.value = n - 1
        self.panel.timeline.disabled = False
        self.panel.save_viser.disabled = self.state != "done"
        self.panel.save_gif.disabled = self.state != "done"

    # -- downloads -----------------------------------------------------------------------------
    def viser_recording(self) -> bytes:
        from .robot_export import viser_recording

        with self._lock:
            return viser_recording(self.run, self.recording)

    def gif(self) -> bytes:
        from sim.arm_video import encode, render_frames

        with self._lock:
            return encode(render_frames(self.run, self.recording))

    def _download(self, name: str, make: Callable[[], bytes]) -> None:
        if self.state != "done":
            return
        try:
            data = make()
        except Exception as exc:
            log.exception("cannot make %s", name)
            self.client.add_notification("Cannot save the recording", f"{type(exc).__name__}: "
                                         f"{exc}", color="red")
            return
        self.client.send_file_download(f"{self.key}-{name}", data)

    def _wire(self) -> None:
        panel = self.panel

        @panel.controls.on_click
        def _(event: viser.GuiEvent) -> None:
            action = event.target.value
            if action == PLAY:
                self.play()
            elif action == PAUSE:
                self.pause()
            elif action == STEP:
                self.step()
            elif action == RESET:
                self.reset()

        panel.order.on_update(lambda e: self._set_option("order", ORDER_LABELS[e.target.value]))
        panel.grasps.on_update(lambda e: self._set_option("grasps", GRASP_LABELS[e.target.value]))
        panel.speed.on_update(lambda e: setattr(self.options, "speed", float(e.target.value)))
        panel.timeline.on_update(lambda e: self.scrub(int(e.target.value)))
        panel.save_viser.on_click(lambda _: self._download("arm.viser", self.viser_recording))
        panel.save_gif.on_click(lambda _: self._download("arm.gif", self.gif))

    def _set_option(self, name: str, value: str) -> None:
        """A new order or grasp source applies from the next run: the current one is reset."""
        setattr(self.options, name, value)
        if self.state != "idle":
            self.reset()
