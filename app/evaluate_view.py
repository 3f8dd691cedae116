"""What the Evaluate tab shows for an evaluation: the summary table, the plotly charts and the
rows of the worst-scenes list. Pure: figures and strings from ``models.evaluate`` results."""
from __future__ import annotations

from collections.abc import Sequence

import plotly.graph_objects as go

from models.evaluate import MISSED, EvalResult, SceneFailure, SceneResult

from .text_views import escape_markdown

_LAYOUT = dict(margin=dict(l=40, r=10, t=36, b=40), height=260, template="plotly_white",
               font=dict(size=11))


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}"


def summary_markdown(result: EvalResult, title: str) -> str:
    m = result.metrics
    head = "cancelled — totals so far" if result.cancelled else "done"
    lines = [f"**{title}** · {m['n_images']} scene(s) · {head}"
             + (f" · {m['n_failed']} not evaluated" if m["n_failed"] else ""),
             "",
             "| mAP | OR | OP | IA | Rel. | ms/scene |",
             "|---|---|---|---|---|---|",
             f"| {_pct(m['mAP'])} | {_pct(m['OR'])} | {_pct(m['OP'])} | {_pct(m['IA'])} "
             f"| {_pct(m['Rel'])} | {m['ms_per_image']:.0f} |",
             "",
             "| relation class | precision | recall | n |",
             "|---|---|---|---|"]
    lines += [f"| {name} | {_pct(pc['precision'])} | {_pct(pc['recall'])} | {pc['n_gt']} |"
              for name, pc in m["per_class"].items()]
    errors = m["relation_errors"]["by_kind"]
    lines.append("")
    lines.append("Errors: " + " · ".join(f"{k.replace('_', ' ')} {n}" for k, n in errors.items()))
    lines += failures_markdown(result.failures)
    return "\n".join(lines)


MAX_FAILURES_LISTED = 10


def failures_markdown(failures: Sequence[SceneFailure]) -> list[str]:
    """The scenes that could not be evaluated, each with why (the first few; a folder of
    broken scenes must not flood the tab)."""
    if not failures:
        return []
    lines = ["", f"**Not evaluated ({len(failures)}):**"]
    for f in failures[:MAX_FAILURES_LISTED]:
        reason = " ".join(str(f.error).split())
        reason = reason if len(reason) <= 160 else reason[:157] + "…"
        lines.append(f"- {escape_markdown(f.key)}: {escape_markdown(reason)}")
    if len(failures) > MAX_FAILURES_LISTED:
        lines.append(f"- … and {len(failures) - MAX_FAILURES_LISTED} more (the CLI's "
                     "`--per-scene` file lists them all)")
    return lines


def ia_by_count_figure(result: EvalResult) -> go.Figure:
    by = result.metrics["IA_by_count"]
    counts = {}
    for s in result.scenes:
        counts[str(s.n_objects)] = counts.get(str(s.n_objects), 0) + 1
    keys = sorted(by, key=int)
    fig = go.Figure(go.Bar(x=[f"{k} obj." for k in keys], y=[100 * by[k] for k in keys],
                           text=[f"n={counts.get(k, 0)}" for k in keys], textposition="outside",
                           marker_color="rgb(40,110,190)"))
    fig.update_layout(title="IA by object count (%)", yaxis_range=[0, 110], **_LAYOUT)
    return fig


def ap_figure(result: EvalResult) -> go.Figure:
    aps = result.metrics["AP_per_category"] or {}
    fig = go.Figure(go.Bar(x=list(aps), y=[100 * v for v in aps.values()],
                           marker_color="rgb(60,160,90)"))
    title = "AP per category (%)" if aps else "AP per category: needs a detector (GT boxes used)"
    fig.update_layout(title=title, yaxis_range=[0, 105], **_LAYOUT)
    return fig


def confusion_figure(result: EvalResult) -> go.Figure:
    confusion = result.metrics["category_confusion"] or {}
    rows = sorted(confusion)
    cols = sorted({c for r in confusion.values() for c in r} - {MISSED}) + [MISSED]
    z = [[confusion[r].get(c, 0) for c in cols] for r in rows]
    fig = go.Figure(go.Heatmap(z=z, x=cols, y=rows, colorscale="Blues", text=z,
                               texttemplate="%{text}", showscale=False))
    title = ("Category confusion (rows labelled, columns detected)" if rows
             else "Category confusion: needs a detector (GT boxes used)")
    fig.update_layout(title=title, **{**_LAYOUT, "height": 340})
    fig.update_yaxes(autorange="reversed")
    return fig


def scene_row(scene: SceneResult) -> str:
    """One entry of the worst-scenes list: key, object count and verdict."""
    return f"{scene.key} · {scene.n_objects} obj. · {scene.verdict}"


def key_of_row(row: str) -> str:
    return row.split(" · ", 1)[0]
