"""Compound instructions cut into clauses the planner plans one by one.

A seen-task library holds single tasks ("open the drawer", "put the red block in the bin"),
so no example shows a model how to chain two. An instruction that chains them ("open the
drawer and put the red block in it", "press the red button, then the green button") is cut at
its chaining words and each clause is planned on its own, its examples drawn for it; the plans
are concatenated. Ellipsis is filled from the neighbouring clause (a clause without a verb takes
the previous clause's; one without a destination takes the next clause's) and a trailing "it"
becomes the previous clause's last object phrase.

A clause starts a new task only at "then", or at "and" followed by a verb that starts a
library instruction: "pick up the red block and lift it" stays whole.
"""

from __future__ import annotations

import re
from collections.abc import Collection

_THEN = re.compile(r"\s*(?:,\s*and\s+then|\s+and\s+then|,\s*then|\s+then)\s+", re.I)
_PREP = re.compile(r"\s+((?:in|into|on|onto|to|inside|under|over|next to)\s+.+)$", re.I)
_ARTICLE_NP = re.compile(r"\b((?:the|a|an)\s+[a-z0-9 ]+?)\s*$", re.I)


def _first(text: str) -> str:
    m = re.match(r"\s*([a-z]+)", text.lower())
    return m.group(1) if m else ""


def _last_object_phrase(clause: str) -> str | None:
    """ "the drawer" of "open the drawer"; the destination's of "put X in the bin"."""
    dest = _PREP.search(clause)
    m = _ARTICLE_NP.search(dest.group(1) if dest else clause)
    return m.group(1) if m else None


def split_clauses(instruction: str, verbs: Collection[str]) -> list[str]:
    """The instruction's clauses (one element when it is not compound).

    Args:
        verbs: words that start a task instruction (the library's instructions' first words).
    """
    text = " ".join(instruction.strip().split())
    verbs = {v.lower() for v in verbs if v}
    parts: list[str] = []
    for piece in _THEN.split(text):
        # "X and <verb> ..." starts a new clause only with a verb that starts a task.
        sub = (
            re.split(rf"\s*,?\s+and\s+(?=(?:{'|'.join(map(re.escape, sorted(verbs)))})\b)", piece)
            if verbs
            else [piece]
        )
        parts.extend(p.strip(" ,.") for p in sub if p.strip(" ,."))
    if len(parts) < 2:
        return [text]
    out = list(parts)
    for i in range(1, len(out)):
        if _first(out[i]) not in verbs and _first(out[i - 1]):
            # "..., then the green button": the verb of the clause before.
            out[i] = f"{out[i - 1].split()[0]} {out[i]}"
    for i in range(len(out) - 1):
        nxt = _PREP.search(out[i + 1])
        if not _PREP.search(out[i]) and nxt and out[i].split()[0].lower() == out[i + 1].split()[0].lower():
            # "put the red block and then the green block in the bin": the shared destination.
            out[i] = f"{out[i]} {nxt.group(1)}"
    for i in range(1, len(out)):
        if re.search(r"\bit\b", out[i], re.I):
            np_ = _last_object_phrase(out[i - 1])
            if np_:
                out[i] = re.sub(r"\bit\b", np_, out[i], count=1, flags=re.I)
    return out
