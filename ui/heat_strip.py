"""The heat strip of an LLM reply as HTML: each action integer coloured by the model's
probability, and under it a grid of the top alternatives with the field's allowed range.

Input is :func:`dr_core.workbench.retrieval.heat_strip`'s JSON-ready dict, so an exported trace
renders the same way.
"""

from __future__ import annotations

import html
from typing import Any

from dr_core.action_text import ACTION_FIELDS

CSS = """
<style>
.dr-heat { font-family: ui-monospace, monospace; font-size: 13px; color: #111; width: 100%; min-width: 0; }
.dr-heat .reply { line-height: 2.0; word-break: break-all; background: #fafafa; padding: 6px;
  border: 1px solid #ddd; border-radius: 4px; }
.dr-heat .int { padding: 2px 3px; border-radius: 3px; font-weight: 600; }
.dr-heat .grid { width: 100%; max-width: 100%; overflow-x: auto; }  /* a wide grid scrolls in its box */
.dr-heat table { border-collapse: collapse; margin-top: 6px; }
.dr-heat td, .dr-heat th { border: 1px solid #ccc; padding: 2px 4px; vertical-align: top;
  white-space: nowrap; }
.dr-heat td .alt { display: block; white-space: nowrap; font-size: 11px; }
.dr-heat td .out { color: #b00020; }
.dr-heat td .rng { display: block; font-size: 10px; color: #555; }
.dr-heat .legend { font-size: 11px; color: #444; margin: 4px 0; }
.dr-heat .legend dfn { font-style: normal; font-weight: 600; }
.dr-heat .stale { background: #fff4d6; border: 1px solid #e0b84c; border-radius: 4px; padding: 4px 6px;
  margin-bottom: 4px; }
</style>
"""


# What the grid's alternatives mean: "2…" and "-…" are single tokens that start a longer number.
LEGEND = (
    "colour: the model's probability of each integer (red 0% … green 100%). "
    "Grid: each integer's top alternatives, one token changed: <dfn>60</dfn> = that whole number; "
    "<dfn>2…</dfn> = a token piece, a number that starts with 2 whose remaining digits were never "
    "decoded (the model writes a number a token at a time, so the alternative is its first token "
    "only); <dfn>-…</dfn> = a minus sign, the start of a negative offset whose digits were never "
    "decoded; % = the probability of that token path. "
    "<span style='color:#b00020'>red ✗</span> = outside the field's allowed range (the grammar's "
    "set for that position)."
)
PIECE_TIP = "a token piece: a number starting with {} whose remaining digits were never decoded"
SIGN_TIP = "a minus sign: the start of a negative number (offset) whose digits were never decoded"


def colour(p: float) -> str:
    """Red (unsure) through yellow to green (sure), light enough to read black text on."""
    p = 0.0 if p != p else max(0.0, min(1.0, p))  # NaN: no probability known
    return f"hsl({int(120 * p)}, 75%, 78%)"


def render(strip: dict[str, Any] | None, *, title: str = "", stale: str = "") -> str:
    """The HTML of one heat strip (an empty note when there is none yet); ``stale``: why it no
    longer matches the tab's inputs, shown above it."""
    head = f"<b>{html.escape(title)}</b><br>" if title else ""
    if stale and strip:
        head += f'<div class="stale"><b>stale:</b> {html.escape(stale)}</div>'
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
        f'<div class="legend">{LEGEND}</div><div class="grid">{_grid(ints)}</div></div>'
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
                f'<span class="alt{"" if x["inside"] else " out"}"{_tip(x["text"])}>'
                f"{html.escape(x['text'])} {x['prob']:.0%}{'' if x['inside'] else ' ✗'}</span>"
                for x in i["alternatives"]
            )
            lo, hi = i["allowed"]
            grammar = ""
            if i.get("grammar_allowed_tokens"):
                # A line of its own: the column stays as narrow as its widest short line.
                grammar = f'<span class="rng">grammar: {max(i["grammar_allowed_tokens"])} tokens</span>'
            out.append(
                f'<td style="background:{colour(i["prob"])}"><b>{i["value"]}</b> {i["prob"]:.0%}'
                f'<span class="rng">allowed {lo}..{hi}</span>{grammar}{alts}</td>'
            )
        out.append("</tr>")
    out.append("</table>")
    return "".join(out)


def _tip(text: str) -> str:
    """A token piece's tooltip (``2…``, ``-…``); nothing for a whole number."""
    if not text.endswith("…"):
        return ""
    lead = text[:-1]
    tip = SIGN_TIP if lead == "-" else PIECE_TIP.format(lead)
    return f' title="{html.escape(tip)}"'
