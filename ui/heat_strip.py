"""The heat strip of an LLM reply as HTML: each action integer coloured by the model's
probability, and under it a grid of the top alternatives with the field's allowed range.

Input is :func:`dr_core.workbench.retrieval.heat_strip`'s JSON-ready dict, so an exported trace
renders the same way.
"""

from __future__ import annotations

import html
from typing import Any

from dr_core.llm.constraints import ACTION_FIELDS

CSS = """
<style>
.dr-heat { font-family: ui-monospace, monospace; font-size: 13px; color: #111; }
.dr-heat .reply { line-height: 2.0; word-break: break-all; background: #fafafa; padding: 6px;
  border: 1px solid #ddd; border-radius: 4px; }
.dr-heat .int { padding: 2px 3px; border-radius: 3px; font-weight: 600; }
.dr-heat table { border-collapse: collapse; margin-top: 6px; }
.dr-heat td, .dr-heat th { border: 1px solid #ccc; padding: 2px 4px; vertical-align: top; }
.dr-heat td .alt { display: block; white-space: nowrap; font-size: 11px; }
.dr-heat td .out { color: #b00020; }
.dr-heat td .rng { display: block; font-size: 10px; color: #555; }
.dr-heat .legend { font-size: 11px; color: #444; margin: 4px 0; }
</style>
"""


def colour(p: float) -> str:
    """Red (unsure) through yellow to green (sure), light enough to read black text on."""
    p = 0.0 if p != p else max(0.0, min(1.0, p))  # NaN: no probability known
    return f"hsl({int(120 * p)}, 75%, 78%)"


def render(strip: dict[str, Any] | None, *, title: str = "") -> str:
    """The HTML of one heat strip (an empty note when there is none yet)."""
    head = f"<b>{html.escape(title)}</b><br>" if title else ""
    if not strip:
        return f'{CSS}<div class="dr-heat">{head}<i>run the LLM to see its token probabilities</i></div>'
    reply = strip.get("reply", "")
    ints = strip.get("integers", [])
    if not ints:
        note = html.escape(strip.get("note") or "no action integers in the reply")
        body = html.escape(reply) or "<i>(empty reply)</i>"
        return f'{CSS}<div class="dr-heat">{head}<div class="reply">{body}</div><i>{note}</i></div>'
    parts, pos = [], 0
    for i in ints:
        parts.append(html.escape(reply[pos : i["start"]]))
        tip = ", ".join(f"{a['text']} {a['prob']:.0%}" for a in i["alternatives"])
        parts.append(
            f'<span class="int" style="background:{colour(i["prob"])}" '
            f'title="{html.escape(i["field"])} p={i["prob"]:.2f}; top: {html.escape(tip)}">'
            f"{html.escape(reply[i['start'] : i['end']])}</span>"
        )
        pos = i["end"]
    parts.append(html.escape(reply[pos:]))
    return (
        f'{CSS}<div class="dr-heat">{head}<div class="reply">{"".join(parts)}</div>'
        '<div class="legend">colour: the model\'s probability of each integer (red 0% … green 100%); '
        "grid: its top alternatives, <span style='color:#b00020'>red ✗</span> = outside the field's "
        "allowed range (the grammar's set for that position)</div>"
        f"{_grid(ints)}</div>"
    )


def _grid(ints: list[dict[str, Any]]) -> str:
    rows: dict[int, dict[str, dict[str, Any]]] = {}
    for i in ints:
        rows.setdefault(i["action"], {})[i["field"]] = i
    out = ["<table><tr><th>action</th>", *[f"<th>{f}</th>" for f in ACTION_FIELDS], "</tr>"]
    for a in sorted(rows):
        out.append(f"<tr><td>{a + 1}</td>")
        for f in ACTION_FIELDS:
            i = rows[a].get(f)
            if i is None:
                out.append("<td></td>")
                continue
            alts = "".join(
                f'<span class="alt{"" if x["inside"] else " out"}">'
                f"{html.escape(x['text'])} {x['prob']:.0%}{'' if x['inside'] else ' ✗'}</span>"
                for x in i["alternatives"]
            )
            lo, hi = i["allowed"]
            grammar = ""
            if i.get("grammar_allowed_tokens"):
                grammar = f" · grammar: {max(i['grammar_allowed_tokens'])} tokens"
            out.append(
                f'<td style="background:{colour(i["prob"])}"><b>{i["value"]}</b> {i["prob"]:.0%}'
                f'<span class="rng">allowed {lo}..{hi}{grammar}</span>{alts}</td>'
            )
        out.append("</tr>")
    out.append("</table>")
    return "".join(out)
