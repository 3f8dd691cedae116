"""The labelling workflow of a folder: each scene's status in memory (shared by all tabs),
filtering by status, progress ("n labelled of N") and the next unlabeled scene.

Built once from the Store's summaries (cached on disk by the Store) and kept up to date by
the editors' events, so filtering thousands of scenes is a pass over a dict.
"""
from __future__ import annotations

import threading

from annotator import STATUSES, Store

ALL = "all"
ERROR = "error"  # the Store's status of a scene whose labels.json cannot be read
FILTERS = (ALL, *STATUSES, ERROR)
DONE = ("labeled", "reviewed")


class SceneStatuses:
    def __init__(self, store: Store) -> None:
        self.store = store
        self._lock = threading.Lock()
        self._status: dict[str, str] = {}
        self.refresh()

    def refresh(self) -> None:
        """Re-read the folder (new scenes, files edited by other programs)."""
        self.store.keys(refresh=True)
        statuses = {s.key: s.status for s in self.store.summaries()}
        with self._lock:
            self._status = statuses

    def set(self, key: str, status: str) -> None:
        with self._lock:
            if key in self._status:
                self._status[key] = status

    def status(self, key: str) -> str | None:
        with self._lock:
            return self._status.get(key)

    def keys(self, status: str = ALL) -> list[str]:
        """Sorted scene keys with ``status`` (all of them for "all")."""
        if status not in FILTERS:
            raise ValueError(f"filter is one of {', '.join(FILTERS)}, got {status!r}")
        with self._lock:
            items = sorted(self._status.items())
        return [k for k, s in items if status == ALL or s == status]

    def progress(self) -> tuple[int, int]:
        """(scenes labelled or reviewed, all scenes)."""
        with self._lock:
            values = list(self._status.values())
        return sum(s in DONE for s in values), len(values)

    def progress_markdown(self) -> str:
        done, total = self.progress()
        with self._lock:
            counts = {s: 0 for s in STATUSES}
            for s in self._status.values():
                counts[s] = counts.get(s, 0) + 1
        detail = " · ".join(f"{s} {n}" for s, n in counts.items() if n)
        return f"**{done} labelled of {total}**" + (f"  \n{detail}" if detail else "")

    def next_unlabeled(self, current: str | None) -> str | None:
        """The first unlabeled scene after ``current`` (wrapping around), None when all are."""
        keys = self.keys()
        start = keys.index(current) + 1 if current in keys else 0
        with self._lock:
            for k in keys[start:] + keys[:start]:
                if self._status.get(k) == "unlabeled" and k != current:
                    return k
        return None
