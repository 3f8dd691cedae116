"""One SceneEditor per open scene, shared by every browser tab that shows it, and a watcher
that notices label files changed on disk by another program while they are open."""
from __future__ import annotations

import logging
import threading

from annotator import SceneEditor, Store

from .workflow import SceneStatuses

log = logging.getLogger(__name__)

WATCH_INTERVAL_S = 1.0


class EditorRegistry:
    def __init__(self, store: Store, user: str | None = None,
                 watch_interval: float | None = WATCH_INTERVAL_S,
                 statuses: SceneStatuses | None = None) -> None:
        self.store = store
        self.user = user or "stacklens"
        self.statuses = statuses if statuses is not None else SceneStatuses(store)
        self._editors: dict[str, SceneEditor] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watcher = None
        if watch_interval:
            self._watcher = threading.Thread(target=self._watch, args=(watch_interval,),
                                             name="labels-watcher", daemon=True)
            self._watcher.start()

    def get(self, key: str) -> SceneEditor:
        """The editor of scene ``key`` (FormatError when its labels cannot be read)."""
        with self._lock:
            editor = self._editors.get(key)
            if editor is None:
                scene = self.store.load(key)[0]
                editor = SceneEditor(self.store.scene_dir(key), scene.camera, self.user)
                editor.subscribe(lambda event, key=key: self.statuses.set(key, event.labels.status))
                self._editors[key] = editor
            return editor

    def open_editors(self) -> dict[str, SceneEditor]:
        with self._lock:
            return dict(self._editors)

    def close(self) -> None:
        self._stop.set()

    def _watch(self, interval: float) -> None:
        while not self._stop.wait(interval):
            for key, editor in self.open_editors().items():
                if editor.n_subscribers:
                    try:
                        editor.check_disk()
                    except Exception:  # the watcher must outlive one bad folder
                        log.exception("cannot check the labels of %s", key)
