"""Pair-class counting and the generation report."""
from __future__ import annotations

from annotator import LabeledObject, Labels, Relation
from sim.report import GenerationReport, PairCounts, SceneStats, pair_counts


def _labels(n: int, relations: list[tuple[int, int]]) -> Labels:
    objects = tuple(LabeledObject(i, "box", (0, 0, 1, 1), i) for i in range(1, n + 1))
    return Labels(objects, tuple(Relation(c, q) for c, q in relations))


def test_pair_counts_follow_vmrn_labels():
    # 4 objects, 6 unordered pairs: tower 2 on 1, 3 on 2; object 4 alone.
    counts = pair_counts(_labels(4, [(2, 1), (3, 2)]))
    assert counts == PairCounts(none=8, parent=2, child=2)
    assert counts.related_pairs == 2 and counts.unrelated_pairs == 4
    assert counts.balance() == "4.00 : 1 : 1.00"


def test_report_sums_scenes_and_summarises():
    stats = [SceneStats("s-1", 1, 3, 2, PairCounts(2, 2, 2), ("barely visible",), 1, 0, 0,
                        {"place": 0.1, "settle": 0.2, "labels": 0.1, "render": 0.3, "write": 0.1}),
             SceneStats("s-0", 0, 2, 1, PairCounts(0, 1, 1), (), 0, 1, 0,
                        {"place": 0.1, "settle": 0.1, "labels": 0.1, "render": 0.2, "write": 0.1})]
    report = GenerationReport.from_stats(stats, seconds=2.0, workers=1)
    assert [s.index for s in report.scenes] == [0, 1]
    assert report.n_scenes == 2 and report.scenes_per_second == 1.0
    assert report.pairs == PairCounts(2, 3, 3) and report.resampled == 1
    assert report.rejections == {"barely visible": 1}
    text = report.summary()
    assert "1.00 scenes/s" in text and "0.67 : 1 : 1.00" in text and "barely visible: 1" in text
