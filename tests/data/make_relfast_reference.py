"""Rewrites tests/data/relfast_reference.npz: the bundled heads' pair probabilities on every
sample scene (GT boxes, full Pipeline.predict) and on 20 boxes over random feature maps.
Run it when the bundled heads are replaced, never to make a failing test pass otherwise:

    .venv/bin/python tests/data/make_relfast_reference.py
"""
from pathlib import Path
import sys

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from annotator import Store  # noqa: E402
from benchmarks.bench_relations import scene_boxes  # noqa: E402
from models.pipeline import Pipeline  # noqa: E402
from models.relations import pair_probabilities  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    samples = ROOT / "sample_scenes"
    store = Store(samples)
    names = sorted(p.name for p in samples.iterdir() if (p / "scene.json").exists())
    out = {}
    for arch in ("vmrn", "gvmrn", "gsaged"):
        pipe = Pipeline(detector=None, relations=arch)
        for name in names:
            scene, labels = store.load(name)
            out[f"{arch}/{name}"] = pipe.predict(scene, labels).pair_probs
        g = torch.Generator().manual_seed(1)
        feats = {k: torch.randn(1, 128, h, w, generator=g)
                 for k, (h, w) in {"0": (30, 40), "1": (15, 20), "2": (8, 10)}.items()}
        table = torch.randn(20, 20, 16, generator=g)
        with torch.no_grad():
            res = pipe.relations(feats, [scene_boxes(20)], [(240, 320)], [table])[0]
        out[f"{arch}/synthetic20"] = pair_probabilities(res, 20).numpy()
    np.savez_compressed(Path(__file__).parent / "relfast_reference.npz", **out)
    print(f"wrote {len(out)} arrays")


if __name__ == "__main__":
    main()
