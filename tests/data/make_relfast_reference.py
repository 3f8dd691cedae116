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
sys.path.insert(0, str(ROOT / "tests"))

from annotator import Store  # noqa: E402
from models.pipeline import Pipeline  # noqa: E402
from models.relations import pair_probabilities  # noqa: E402
from test_relfast import synthetic20_inputs  # noqa: E402  (the test's own synthetic case)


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
        feats, boxes, table = synthetic20_inputs()
        with torch.no_grad():
            res = pipe.relations(feats, [boxes], [(240, 320)], [table])[0]
        out[f"{arch}/synthetic20"] = pair_probabilities(res, 20).numpy()
    np.savez_compressed(Path(__file__).parent / "relfast_reference.npz", **out)
    print(f"wrote {len(out)} arrays")


if __name__ == "__main__":
    main()
