"""The editor of one open scene: every edit validated, saved at once, undoable, shared.

One ``SceneEditor`` per scene is shared by all browser tabs showing it. Edits are serialised
by a lock, so two tabs never lose or double an edit; each edit is saved by atomic replace
before anyone is told about it. The undo history is a list of label snapshots kept beside the
labels (``.stacklens-history.json``), so it survives page reloads and server restarts.

A labels.json changed by another program while the scene is open is never overwritten: the
next edit raises ``ExternalChangeError`` and the labeller chooses ``reload_from_disk`` (their
version becomes an undoable step) or ``keep_mine`` (ours is written over it).
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .atomic import write_json_atomic
from .errors import FormatError
from .labels import Labels
from .native_format import LABELS_FILE, load_labels, parse_labels, read_json, save_labels
from .scene import Camera

log = logging.getLogger(__name__)

HISTORY_FILE = ".stacklens-history.json"
HISTORY_SCHEMA = "stacklens.history/1"
MAX_STEPS = 200


class ExternalChangeError(RuntimeError):
    """labels.json was changed on disk by another program since this editor last read it."""

    def __init__(self, path: Path, disk: Labels | None, error: str | None = None) -> None:
        self.path = path
        self.disk = disk  # what the file holds now (None when it cannot be read)
        what = f"it cannot be read ({error})" if error else "its labels differ from the open ones"
        super().__init__(f"{path} was changed by another program while open: {what}. "
                         "Reload it from disk or keep your version.")


@dataclass(frozen=True)
class EditorEvent:
    kind: str  # "edit", "undo", "redo", "reload", "keep", "external"
    description: str
    version: int
    labels: Labels


Subscriber = Callable[[EditorEvent], None]


def _file_stamp(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


class SceneEditor:
    """Thread-safe editor of one scene folder's labels.json."""

    def __init__(self, scene_dir: Path | str, camera: Camera | None = None,
                 user: str | None = None) -> None:
        self.scene_dir = Path(scene_dir)
        self.camera = camera
        self.user = user or "stacklens"
        self._path = self.scene_dir / LABELS_FILE
        self._history_path = self.scene_dir / HISTORY_FILE
        self._lock = threading.RLock()
        self._subscribers: list[Subscriber] = []
        self._version = 0
        labels = load_labels(self.scene_dir, camera)
        self._stamp = _file_stamp(self._path)
        self._states, self._descriptions, self._position = self._load_history(labels)
        self._external: ExternalChangeError | None = None

    # -- reading -----------------------------------------------------------------------------
    @property
    def labels(self) -> Labels:
        with self._lock:
            return self._states[self._position]

    @property
    def version(self) -> int:
        """Increases by one with every change of the labels (edit, undo, redo, reload)."""
        with self._lock:
            return self._version

    def snapshot(self) -> tuple[int, Labels]:
        with self._lock:
            return self._version, self._states[self._position]

    @property
    def can_undo(self) -> bool:
        with self._lock:
            return self._position > 0

    @property
    def can_redo(self) -> bool:
        with self._lock:
            return self._position < len(self._states) - 1

    @property
    def undo_description(self) -> str | None:
        with self._lock:
            return self._descriptions[self._position - 1] if self._position > 0 else None

    @property
    def redo_description(self) -> str | None:
        with self._lock:
            return self._descriptions[self._position] if self.can_redo else None

    # -- editing -----------------------------------------------------------------------------
    def apply(self, description: str, fn: Callable[[Labels], Labels]) -> Labels:
        """Apply the edit ``fn`` (a pure function, e.g. from ``annotator.edits``): validate,
        save atomically, record an undoable step, notify subscribers. Exceptions of ``fn``
        (RelationError, ValueError) pass through and change nothing."""
        with self._lock:
            self._check_disk()
            current = self._states[self._position]
            new = fn(current)
            if new.to_dict() == current.to_dict():
                return current  # nothing changed: no step, no save
            new = new.stamped(self.user)
            self._save(new)
            del self._states[self._position + 1:]
            del self._descriptions[self._position:]
            self._states.append(new)
            self._descriptions.append(description)
            if len(self._states) > MAX_STEPS + 1:
                drop = len(self._states) - MAX_STEPS - 1
                del self._states[:drop], self._descriptions[:drop]
            self._position = len(self._states) - 1
            event = self._changed("edit", description)
        self._notify(event)
        self._persist_history()
        return new

    def undo(self) -> Labels:
        return self._move(-1, "undo")

    def redo(self) -> Labels:
        return self._move(+1, "redo")

    def _move(self, delta: int, kind: str) -> Labels:
        with self._lock:
            target = self._position + delta
            if not 0 <= target < len(self._states):
                raise ValueError(f"nothing to {kind}")
            self._check_disk()
            description = self._descriptions[min(self._position, target)]
            self._save(self._states[target])
            self._position = target
            event = self._changed(kind, description)
        self._notify(event)
        self._persist_history()
        return event.labels

    # -- changes by other programs -----------------------------------------------------------
    def check_disk(self) -> ExternalChangeError | None:
        """Look at labels.json now; returns (and remembers) an external change, else None.
        Subscribers hear of a newly found change once, as an "external" event."""
        with self._lock:
            before = self._external
            try:
                self._check_disk()
            except ExternalChangeError as exc:
                event = None if before is not None and before.disk == exc.disk else EditorEvent(
                    "external", str(exc), self._version, self._states[self._position])
            else:
                return None
        if event is not None:
            self._notify(event)
        return self._external

    @property
    def external_change(self) -> ExternalChangeError | None:
        with self._lock:
            return self._external

    def reload_from_disk(self) -> Labels:
        """Take the file's version (an undoable step: undo brings ours back)."""
        with self._lock:
            try:
                disk = load_labels(self.scene_dir, self.camera)
            except FormatError as exc:
                raise ValueError(f"cannot reload: {exc}") from None
            self._stamp = _file_stamp(self._path)
            self._external = None
            del self._states[self._position + 1:]
            del self._descriptions[self._position:]
            self._states.append(disk)
            self._descriptions.append("reload labels changed on disk")
            self._position += 1
            self._write_history()
            event = self._changed("reload", "reload labels changed on disk")
        self._notify(event)
        return disk

    def keep_mine(self) -> Labels:
        """Write the open labels over the file another program changed."""
        with self._lock:
            self._external = None
            self._save(self._states[self._position])
            event = self._changed("keep", "kept the open labels over the file on disk")
        self._notify(event)
        return event.labels

    # -- subscribers -------------------------------------------------------------------------
    def subscribe(self, callback: Subscriber) -> Callable[[], None]:
        """Call ``callback(event)`` after every change (outside the editor's lock, so it may
        call the editor; events of concurrent edits can arrive out of order: compare
        ``event.version`` or read ``snapshot()``). Returns the unsubscribe function."""
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    @property
    def n_subscribers(self) -> int:
        with self._lock:
            return len(self._subscribers)

    # -- internals ---------------------------------------------------------------------------
    def _changed(self, kind: str, description: str) -> EditorEvent:
        self._version += 1
        return EditorEvent(kind, description, self._version, self._states[self._position])

    def _notify(self, event: EditorEvent) -> None:
        with self._lock:
            subscribers = list(self._subscribers)
        for callback in subscribers:
            try:
                callback(event)
            except Exception:  # one broken tab must not stop the others from hearing
                log.exception("editor subscriber failed")

    def _check_disk(self) -> None:
        """Raise ExternalChangeError when labels.json no longer holds what we wrote or read."""
        if self._external is not None:
            raise self._external
        stamp = _file_stamp(self._path)
        if stamp == self._stamp:
            return
        current = self._states[self._position]
        try:
            disk = load_labels(self.scene_dir, self.camera)
        except FormatError as exc:
            self._external = ExternalChangeError(self._path, None, str(exc))
            raise self._external from None
        if disk.to_dict() == current.to_dict():
            self._stamp = stamp  # touched or rewritten identically: nothing to ask
            return
        self._external = ExternalChangeError(self._path, disk)
        raise self._external

    def _save(self, labels: Labels) -> None:
        save_labels(self.scene_dir, labels, self.camera)  # validates, then atomic replace
        self._stamp = _file_stamp(self._path)

    def _persist_history(self) -> None:
        """Save the history after the tabs were told (labels.json, saved before, is what must
        not be lost; the history follows it a few milliseconds later)."""
        with self._lock:
            self._write_history()

    def _write_history(self) -> None:
        # After labels.json: a crash in between leaves a history that no longer ends at the
        # file's labels, which the next load detects and sets aside (the labels are never lost).
        data = {"schema": HISTORY_SCHEMA, "position": self._position,
                "descriptions": self._descriptions,
                "states": [s.to_dict() for s in self._states]}
        try:
            write_json_atomic(self._history_path, data)
        except OSError as exc:
            log.warning("cannot save the edit history %s: %s", self._history_path, exc)

    def _load_history(self, labels: Labels) -> tuple[list[Labels], list[str], int]:
        """The saved history when it ends at the file's labels; else a fresh one."""
        fresh = ([labels], [], 0)
        if not self._history_path.exists():
            return fresh
        try:
            data = read_json(self._history_path)
            if data.get("schema") != HISTORY_SCHEMA:
                return fresh
            states = [parse_labels(self._history_path, s, self.camera) for s in data["states"]]
            descriptions = [str(d) for d in data["descriptions"]]
            position = int(data["position"])
        except (FormatError, KeyError, TypeError, ValueError):
            log.warning("ignoring an unreadable edit history %s", self._history_path)
            return fresh
        if (len(descriptions) != len(states) - 1 or not 0 <= position < len(states)
                or states[position].to_dict() != labels.to_dict()):
            return fresh  # labels.json was changed since: its content wins, the history restarts
        return states, descriptions, position

