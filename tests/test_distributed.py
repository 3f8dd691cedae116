"""Training scaled out: two gloo processes, one checkpoint, written by rank 0 only, identical to
what rank 0 reports and to the weights rank 1 holds (BatchNorm statistics included)."""
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from models import distributed
from models.checkpoint import load_checkpoint, state_digest
from models.loading import bundled
from scene_factory import make_box_scene


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, what: str, data: str, out: str, results: str):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank), STACKLENS_DEVICE="cpu")
    torch.set_num_threads(1)
    import models.train as train

    writes = {"checkpoint": 0, "state": 0}
    real_checkpoint, real_state = train.save_checkpoint, train._save_state

    def spy_checkpoint(*args, **kwargs):  # counts, then writes as usual
        writes["checkpoint"] += 1
        return real_checkpoint(*args, **kwargs)

    def spy_state(*args, **kwargs):
        writes["state"] += 1
        return real_state(*args, **kwargs)

    train.save_checkpoint, train._save_state = spy_checkpoint, spy_state
    if what == "detector":
        report = train.train_detector(Path(data), Path(out), epochs=2, seed=1, batch_size=1)
    else:
        from models.relations import RelationConfig
        from test_relation_models import pooled_examples

        from annotator import Store
        from models.data import load_sample

        store = Store(data)
        samples = [load_sample(store, k, ["block", "book", "box"]) for k in store.keys()]
        report = train.fit_relation_head(pooled_examples(samples),
                                         RelationConfig(arch="gsaged", dim=32), Path(out),
                                         Path(data), epochs=2, seed=3, lr=1e-3, online_weight=0.5,
                                         command="test", limit_minutes=None, meta={})
    Path(results, f"rank{rank}.json").write_text(json.dumps({
        "wrote": report.wrote, "digest": report.state_digest, "history": report.history,
        "writes": writes, "backend": torch.distributed.get_backend()}))
    torch.distributed.destroy_process_group()


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ddp-data")
    for k, n in enumerate((2, 3, 3, 4)):
        make_box_scene(root, n, f"d{k}")
    return root


@pytest.mark.parametrize("what", ["detector", "relations"])
def test_two_gloo_processes_write_one_checkpoint_identical_on_both_ranks(tmp_path, tiny_data,
                                                                          what):
    out = tmp_path / "out" / "model.pt"
    out.parent.mkdir()
    mp.spawn(_worker, args=(2, free_port(), what, str(tiny_data), str(out), str(tmp_path)),
             nprocs=2, join=True)
    r0, r1 = (json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1))
    assert sorted(p.name for p in out.parent.iterdir()) == ["model.pt"]  # no state, no temp file
    assert r0["wrote"] and not r1["wrote"]
    assert r0["writes"] == {"checkpoint": 2, "state": 2}  # once per epoch, rank 0 only
    assert r1["writes"] == {"checkpoint": 0, "state": 0}
    assert r0["backend"] == "gloo"
    ckpt = load_checkpoint(out)
    # the file holds what rank 0 reports, and rank 1 ends with the very same weights and
    # BatchNorm statistics (the detector's recalibration is shared over the ranks)
    assert state_digest(ckpt.state_dict) == r0["digest"] == r1["digest"]
    assert r0["history"] == r1["history"]  # losses averaged over the ranks
    assert ckpt.metadata["loss_history"] == [round(h, 5) for h in r0["history"]]
    assert ckpt.metadata["processes"] == 2


@pytest.mark.skipif(not bundled("detector").exists(), reason="no bundled checkpoints")
def test_torchrun_cli_saves_and_reports_once(tmp_path, tiny_data):
    out = tmp_path / "vmrn.pt"
    env = {**os.environ, "STACKLENS_DEVICE": "cpu", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         "-m", "app.cli", "train", "relations", "--arch", "vmrn", "--epochs", "1",
         "--data", str(tiny_data), "--out", str(out), "--threads", "1"],
        capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    saved = [line for line in proc.stdout.splitlines() if line.startswith("saved")]
    assert len(saved) == 1 and str(out) in saved[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vmrn.pt"]
    assert load_checkpoint(out, "relations").metadata["processes"] == 2


def test_single_process_uses_cuda_only_when_there_is_one(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert distributed.world() == (0, 1) and distributed.is_main()
    monkeypatch.setenv("STACKLENS_DEVICE", "cpu")
    assert distributed.device().type == "cpu"
    monkeypatch.delenv("STACKLENS_DEVICE")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert distributed.device().type == expected
    assert distributed.backend(torch.device("cpu")) == "gloo"
    assert distributed.backend(torch.device("cuda", 0)) == "nccl"
