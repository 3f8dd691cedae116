"""Print the model cards' evaluation table from the JSON files `stacklens eval` wrote, so the
numbers in models/checkpoints/README.md are copied by a program, not by hand.

    .venv/bin/python scripts/eval_table.py [models/checkpoints/eval]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

# "detected": the bundled object model (depth segments + crop classifier); "detector": the
# previous one, the box detector (kept for comparison)
ROWS = [(arch, boxes, test) for arch in ("trees", "vmrn", "gvmrn", "gsaged", "geometric")
        for boxes, test in (("gt", "2–5"), ("detected", "2–5"), ("detector", "2–5"),
                            ("crowded-gt", "6–12"))]


def pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}"


def row(folder: Path, arch: str, boxes: str, test: str) -> str:
    path = folder / f"{arch}-{boxes}.json"
    if not path.exists():
        return f"| {arch} · {boxes} · {test} | (missing {path.name}) |"
    m = json.loads(path.read_text())
    by_count = ", ".join(f"{k}: {pct(v)}" for k, v in m["IA_by_count"].items())
    kind = "GT" if m["boxes"] == "gt" else ("box detector" if boxes == "detector"
                                            else "segments + classifier")
    return (f"| {arch} · {kind} · {test} | {pct(m['mAP'])} | {pct(m['OR'])} | {pct(m['OP'])} | "
            f"{pct(m['IA'])} | {pct(m['Rel'])} | {by_count} | {m['ms_per_image']:.0f} |")


def main() -> None:
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "models/checkpoints/eval")
    print("| model · boxes · test set | mAP | OR | OP | IA | Rel. | IA by object count | ms/image |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
    for arch, boxes, test in ROWS:
        print(row(folder, arch, boxes, test))


if __name__ == "__main__":
    main()
