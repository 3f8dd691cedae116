"""``stacklens import / export / agreement``: exit codes 0 (all done), 1 (something skipped,
each reported as file:line), 2 (usage error), and the output of each."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import main
from scene_factory import make_box_scene
from test_formats_vmrd import BOMB, _annotation, _object, write_vmrd


@pytest.fixture
def vmrd(tmp_path: Path) -> Path:
    return write_vmrd(tmp_path / "VMRD", {"00001": _annotation(_object("cup", 1, (2, 2, 9, 9)))})


def test_import_exit_0_when_everything_imported(vmrd: Path, tmp_path: Path, capsys):
    assert main(["import", "vmrd", str(vmrd), "--out", str(tmp_path / "out")]) == 0
    assert "1 scene(s) imported, 0 problem(s)" in capsys.readouterr().err
    assert main(["validate", str(tmp_path / "out")]) == 0


def test_import_exit_1_with_each_skipped_file_on_a_line(vmrd: Path, tmp_path: Path, capsys):
    (vmrd / "Annotations" / "00002.xml").write_text(BOMB)
    (vmrd / "Annotations" / "00003.xml").write_text("<annotation><object>")
    assert main(["import", "vmrd", str(vmrd), "--out", str(tmp_path / "out")]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{vmrd / 'Annotations' / '00002.xml'}:3: refused unsafe XML")
    assert lines[1].startswith(f"{vmrd / 'Annotations' / '00003.xml'}:1: malformed XML")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["00001"]


@pytest.mark.parametrize("argv", [
    ["import", "vmrd", "{missing}", "--out", "{out}"],  # not a VMRD folder
    ["import", "jpeg", "{vmrd}", "--out", "{out}"],  # unknown format
    ["import", "vmrd", "{vmrd}"],  # no --out
    ["import", "vmrd", "{vmrd}", "--out", "{out}", "--every", "2"],  # rgbd option
    ["import", "rgbd", "{vmrd}", "--out", "{out}"],  # not a capture
    ["export", "coco", "{missing}", "--out", "{out}"],
    ["agreement", "{missing}", "{vmrd}"],
])
def test_usage_errors_exit_2_and_write_nothing(argv, vmrd: Path, tmp_path: Path):
    out = tmp_path / "out"
    argv = [a.format(missing=tmp_path / "nope", vmrd=vmrd, out=out) for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        sys.exit(main(argv))
    assert exit_info.value.code == 2
    assert not out.exists() or not any(out.iterdir())


def test_console_script_runs_import_export_and_agreement(vmrd: Path, tmp_path: Path):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    run = lambda *a: subprocess.run([sys.executable, "-m", "app", *a], env=env,  # noqa: E731
                                    capture_output=True, text=True)
    assert run("import", "vmrd", str(vmrd), "--out", str(tmp_path / "a")).returncode == 0
    assert run("export", "vmrd", str(tmp_path / "a"), "--out", str(tmp_path / "v")).returncode == 0
    assert run("export", "coco", str(tmp_path / "a"), "--out", str(tmp_path / "c")).returncode == 0
    assert run("import", "vmrd", str(tmp_path / "v"), "--out", str(tmp_path / "b")).returncode == 0
    done = run("agreement", str(tmp_path / "a"), str(tmp_path / "b"), "--json",
               str(tmp_path / "agree.json"))
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "agree.json").read_text())
    assert {"n_scenes", "object_match", "pair_agreement", "tree_agreement",
            "disagreements"} <= set(result)
    assert result["n_scenes"] == 1 and result["tree_agreement"] == 1.0


def test_agreement_prints_the_disagreeing_pairs(tmp_path: Path, capsys):
    for root in ("a", "b"):
        make_box_scene(tmp_path / root, n_objects=4, scene_id="s")
    labels_b = tmp_path / "b" / "s" / "labels.json"
    data = json.loads(labels_b.read_text())
    data["relations"] = data["relations"][:1]
    labels_b.write_text(json.dumps(data))
    assert main(["agreement", str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "tree agreement   0.000" in out and "s: A 2–3 parent vs B 2–3 none" in out
