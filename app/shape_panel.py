"""The "3D shape" folder of a tab and its controller: layer checkboxes, source and object
choice, a status line; the 3D views are computed off the event loop (one worker per tab, the
results cached per scene and shared by the tabs) and drawn when ready. The grasp-rectangle
layer is an RGB image in the folder (the tab's Images panel stays as it is)."""
from __future__ import annotations

import logging
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import viser

from annotator import Store

from .image_views import placeholder_image, resize_to_width
from .shape_layers import ALL, LAYER_LABELS, SHAPE_LAYERS, ShapeLayers, ShapeLayerState
from .shape_view import ShapeViewData, shape_cache

log = logging.getLogger(__name__)

SOURCE_LABELS = {"Prediction": "prediction", "Labels": "labels"}
ALL_LABEL = "All objects"
GRASP_IMAGE_WIDTH = 640  # pixels sent to the browser


class ShapePanel:
    def __init__(self, client: viser.ClientHandle, store: Store, cache=None) -> None:
        self.client = client
        self.cache = cache if cache is not None else shape_cache(store)
        self.layers = ShapeLayers(client.scene, ShapeLayerState())
        self.key: str | None = None
        self.pending: Future | None = None
        self._lock = threading.RLock()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="shape3d")
        gui = client.gui
        with gui.add_folder("3D shape", expand_by_default=False):
            self.checkboxes = {name: gui.add_checkbox(LAYER_LABELS[name], initial_value=False)
                               for name in SHAPE_LAYERS}
            self.source = gui.add_dropdown("Source", options=tuple(SOURCE_LABELS),
                                           initial_value="Prediction")
            self.object = gui.add_dropdown("Object", options=(ALL_LABEL,), initial_value=ALL_LABEL)
            self.progress = gui.add_progress_bar(100.0, animated=True, visible=False)
            self.status = gui.add_markdown("")
            self.grasp_image = gui.add_image(placeholder_image(text="no grasps"),
                                             label="Grasp rectangles (thick sides: the fingers)",
                                             format="jpeg", jpeg_quality=85, visible=False)
        for name, box in self.checkboxes.items():
            box.on_update(lambda e, name=name: self.set_layer(name, e.target.value))
        self.source.on_update(lambda e: self.set_source(SOURCE_LABELS[e.target.value]))
        self.object.on_update(lambda e: self.set_object(e.target.value))

    # -- commands ---------------------------------------------------------------------------
    def show(self, key: str) -> Future | None:
        """The tab now shows scene ``key``: compute (or fetch) its 3D views when a layer is on."""
        with self._lock:
            if key != self.key:
                self.layers.clear()
                self.status.content = ""
                self._show_grasp_image()
            self.key = key
            if not self.layers.state.any_on():
                return None
            if self.layers.view is not None and self.layers.view.key == key:
                return None
            return self._start(key)

    def set_layer(self, layer: str, visible: bool) -> Future | None:
        with self._lock:
            self.layers.set_visible(layer, visible)
            self.checkboxes[layer].value = visible
            self._show_grasp_image()
            return self.show(self.key) if self.key and visible else None

    def set_source(self, source: str) -> None:
        with self._lock:
            self.layers.set_source(source)
            label = next(k for k, v in SOURCE_LABELS.items() if v == source)
            self.source.value = label
            self._show_grasp_image()
            self._update_status()

    def set_object(self, label: str) -> None:
        with self._lock:
            object_id = ALL if label == ALL_LABEL else int(label.split("#")[1].split()[0])
            self.layers.set_object(object_id)
            self.object.value = label
            self._show_grasp_image()

    def clear(self) -> None:
        with self._lock:
            self.key = None
            self.layers.clear()
            self.status.content = ""
            self._show_grasp_image()

    def close(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)

    # -- internals --------------------------------------------------------------------------
    def _start(self, key: str) -> Future:
        self.progress.visible = True
        self.status.content = "computing 3D shapes …"
        self.pending = self._worker.submit(self._compute, key)
        return self.pending

    def _compute(self, key: str) -> None:
        try:
            view = self.cache.get(key)
        except Exception as exc:  # a bad scene: say so in the panel, keep the tab alive
            log.exception("3D shapes of %s", key)
            with self._lock:
                if key == self.key:
                    self.progress.visible = False
                    self.status.content = f"cannot compute 3D shapes: {exc}"
            return
        with self._lock:
            if key != self.key:  # the tab moved on while this was computed
                return
            with self.client.atomic():
                self._set_objects(view)
                self.layers.draw(view)
                self._show_grasp_image()
                self.progress.visible = False
                self._update_status()

    def _set_objects(self, view: ShapeViewData) -> None:
        ids = sorted({o.object_id for objs in view.objects.values() for o in objs})
        options = (ALL_LABEL,) + tuple(f"#{i}" for i in ids)
        current = self.object.value if self.object.value in options else ALL_LABEL
        self.object.options = options
        self.object.value = current
        self.layers.state.object_id = ALL if current == ALL_LABEL else int(current[1:])

    def _show_grasp_image(self) -> None:
        image = self.layers.grasp_image
        if image is not None:
            self.grasp_image.image = resize_to_width(image, GRASP_IMAGE_WIDTH)
        self.grasp_image.visible = self.layers.state.rectangles and image is not None

    def _update_status(self) -> None:
        view = self.layers.view
        if view is None:
            return
        source = self.layers.state.source
        message = view.messages.get(source, "")
        lines = [message] if message else []
        grasp_message = view.grasp_messages.get(source, "")
        if grasp_message:
            lines.append(f"grasps: {grasp_message}")
        best = {g.object_id: g for g in view.grasps.get(source, ()) if g.rank == 0}
        for obj in view.objects.get(source, ()):
            angle = obj.axes.label if obj.axes is not None else "no axes"
            g = best.get(obj.object_id)
            grasp = "" if g is None else (
                "; top grasp " + (f"q {g.quality:.2f}" if g.quality is not None else "labelled")
                + (f", opening {100 * g.pose.opening_m:.1f} cm" if g.pose is not None
                   else ", not liftable to 3D")
                + (f"; {g.fit_note}" if g.fit_note else ""))
            lines.append(f"- **#{obj.object_id}**: {angle}{grasp}"
                         + "".join(f"; {n}" for n in obj.notes if "ill-defined" not in n))
        self.status.content = "\n".join(lines)
