"""annotator.SceneEditor: saved after every edit, undo/redo kept across restarts, shared by
tabs without losing an edit, external changes detected, and durable under kill -9."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from annotator import (EditorEvent, ExternalChangeError, LabeledObject, Labels, SceneEditor,
                       edits, load_labels, save_labels)
from annotator.native_format import parse_labels

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    objs = tuple(LabeledObject(i, c, (10 * i, 10, 10 * i + 8, 30), i)
                 for i, c in enumerate(["box", "book", "cup", "plate"], start=1))
    save_labels(tmp_path, Labels(objs))
    return tmp_path


def test_every_edit_is_saved_and_undoable(folder: Path):
    editor = SceneEditor(folder, user="ana")
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    on_disk = load_labels(folder)
    assert [(r.child, r.parent) for r in on_disk.relations] == [(2, 1)]
    assert on_disk.updated_by == "ana" and on_disk.updated_at
    assert editor.can_undo and not editor.can_redo and editor.undo_description == "book on box"
    editor.undo()
    assert load_labels(folder).relations == () and editor.can_redo
    editor.redo()
    assert len(load_labels(folder).relations) == 1


def test_refused_edit_changes_nothing(folder: Path):
    editor = SceneEditor(folder)
    editor.apply("a", lambda l: edits.add_relations(l, 2, 1))
    before = (folder / "labels.json").read_bytes()
    with pytest.raises(ValueError, match="cycle"):
        editor.apply("b", lambda l: edits.add_relations(l, 1, 2))
    assert (folder / "labels.json").read_bytes() == before and editor.version == 1


def test_history_survives_a_restart(folder: Path):
    editor = SceneEditor(folder)
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    editor.apply("cup on book", lambda l: edits.add_relations(l, 3, 2))
    editor.undo()
    again = SceneEditor(folder)  # a new server process opening the same scene
    assert again.labels.to_dict() == editor.labels.to_dict()
    assert again.can_undo and again.can_redo and again.redo_description == "cup on book"
    again.redo()
    assert len(again.labels.relations) == 2
    again.undo(), again.undo()
    assert again.labels.relations == ()


def test_stale_history_is_set_aside(folder: Path):
    editor = SceneEditor(folder)
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    save_labels(folder, edits.add_relations(load_labels(folder), 4, 3))  # edited elsewhere
    again = SceneEditor(folder)
    assert not again.can_undo and len(again.labels.relations) == 2


def test_two_tabs_see_each_others_edits(folder: Path):
    editor = SceneEditor(folder)
    seen: dict[str, list[EditorEvent]] = {"a": [], "b": []}
    editor.subscribe(seen["a"].append)
    unsubscribe = editor.subscribe(seen["b"].append)
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    assert [e.version for e in seen["a"]] == [1] and seen["b"][0].labels == editor.labels
    unsubscribe()
    editor.undo()
    assert len(seen["a"]) == 2 and len(seen["b"]) == 1 and seen["a"][1].kind == "undo"


def test_concurrent_edits_are_serialised(folder: Path):
    """Eight threads (tabs) rename objects at once: every edit lands exactly once."""
    editor = SceneEditor(folder)
    n_threads, n_edits = 8, 15

    def tab(t: int) -> None:
        for k in range(n_edits):
            # each edit appends to the category, so a lost or doubled edit shows
            editor.apply(f"t{t}", lambda l, t=t: edits.set_category(
                l, 1 + t % 4, l.object(1 + t % 4).category + f".{t}"))

    threads = [threading.Thread(target=tab, args=(t,)) for t in range(n_threads)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    labels = load_labels(folder)
    for t in range(n_threads):
        assert labels.object(1 + t % 4).category.count(f".{t}") == n_edits
    assert editor.version == n_threads * n_edits


def test_external_change_is_detected_and_asked(folder: Path):
    editor = SceneEditor(folder)
    events: list[EditorEvent] = []
    editor.subscribe(events.append)
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    theirs = edits.set_category(load_labels(folder), 4, "tray")
    time.sleep(0.01)
    save_labels(folder, theirs)  # another program writes the file
    assert editor.check_disk() is not None and events[-1].kind == "external"
    with pytest.raises(ExternalChangeError, match="changed by another program"):
        editor.apply("cup on book", lambda l: edits.add_relations(l, 3, 2))
    assert load_labels(folder).object(4).category == "tray"  # never overwritten blindly
    editor.reload_from_disk()
    assert editor.labels.object(4).category == "tray"
    editor.apply("cup on book", lambda l: edits.add_relations(l, 3, 2))
    editor.undo(), editor.undo()  # undo the edit, then the reload: ours is back
    assert editor.labels.object(4).category == "plate"


def test_keep_mine_overwrites_on_request(folder: Path):
    editor = SceneEditor(folder)
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    (folder / "labels.json").write_text("{ broken")
    with pytest.raises(ExternalChangeError, match="cannot be read"):
        editor.apply("x", lambda l: edits.add_relations(l, 3, 2))
    editor.keep_mine()
    assert len(load_labels(folder).relations) == 1
    editor.apply("x", lambda l: edits.add_relations(l, 3, 2))


def test_identical_rewrite_is_not_a_change(folder: Path):
    editor = SceneEditor(folder)
    editor.apply("book on box", lambda l: edits.add_relations(l, 2, 1))
    save_labels(folder, load_labels(folder))
    assert editor.check_disk() is None


# -- kill -9 durability --------------------------------------------------------------------
WRITER = """
import sys
from annotator import SceneEditor, edits
editor = SceneEditor(sys.argv[1])
n = int(editor.labels.object(1).category.removeprefix("v") or 0) if editor.labels.object(1).category.startswith("v") else 0
while True:
    n += 1
    editor.apply(f"v{n}", lambda l: edits.set_category(edits.add_relations(
        edits.clear_relations(l, 1), 1 + n % 2, [3, 4]), 1, f"v{n}"))
    print(n, flush=True)
"""


def test_kill_minus_9_leaves_a_valid_previous_or_new_file(folder: Path):
    """A writer saving as fast as it can is killed 20 times at random moments; each time the
    labels file is valid and holds the last reported edit or the one after it."""
    rng = random.Random(7)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    last_seen = 0
    for _ in range(20):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder)],
                                stdout=subprocess.PIPE, text=True, env=env)
        first = proc.stdout.readline()  # it is running and writing
        assert first, "the writer did not start"
        time.sleep(rng.uniform(0.0, 0.15))
        proc.send_signal(signal.SIGKILL)
        out = first + proc.stdout.read()
        proc.wait()
        reported = [int(x) for x in out.split()]
        data = json.loads((folder / "labels.json").read_text())  # whole, valid JSON
        labels = parse_labels(folder / "labels.json", data)  # and valid labels
        n = int(labels.object(1).category[1:])
        assert reported[-1] <= n <= reported[-1] + 1
        assert n > last_seen
        last_seen = n
        history = json.loads((folder / ".stacklens-history.json").read_text())
        assert history["schema"] == "stacklens.history/1"
    assert not [p for p in folder.iterdir() if p.suffix == ".tmp" and not p.name.startswith(".")]
