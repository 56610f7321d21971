"""JSON-schema forms of the reply grammars, built from the same parts as the grammar nodes.

A server's structured-output mode (``response_format``) takes a JSON schema and answers JSON
text; :mod:`dr_core.llm.grammar` nodes drive everything else. Both are built here from one set of
parts (the codec's bin ranges, the skill-label node), so they accept the same replies up to
JSON whitespace:

- an action list is an array of 1..N arrays of 7 integers, each within its bin range;
- a plan is an array of 1..N strings, each matching the skill-label grammar.

:func:`json_array_form` is the grammar node of such JSON text (whitespace bounded), which the
OpenAI-compatible client uses to tell whether a server honoured the schema.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dr_core.llm.grammar import Node, Rep, one_of, seq, to_json_pattern

# JSON whitespace between tokens. Servers write none, one space, or a newline and an indent
# (llama.cpp: at most 20 indent characters); 24 leaves a margin and keeps the automaton small.
MAX_JSON_SPACE = 24
_WS = Rep(one_of(" \t\n\r"), 0, MAX_JSON_SPACE)


def int_schema(hi: int) -> dict[str, Any]:
    """An integer in 0..hi. ``enum`` repeats the range because some converters (llama-cpp-python's
    server) ignore ``minimum``/``maximum`` but all of them honour ``enum``."""
    return {"type": "integer", "minimum": 0, "maximum": hi, "enum": list(range(hi + 1))}


def action_list_schema(upper: Sequence[int], min_actions: int, max_actions: int) -> dict[str, Any]:
    """``[[ix, iy, iz, iroll, ipitch, iyaw, gripper], ...]`` with each value in 0..upper[k]."""
    action = {
        "type": "array",
        "prefixItems": [int_schema(int(u)) for u in upper],
        "items": False,
        "minItems": len(upper),
        "maxItems": len(upper),
    }
    return {"type": "array", "items": action, "minItems": min_actions, "maxItems": max_actions}


def string_schema(node: Node) -> dict[str, Any]:
    """A string whose whole value matches ``node``."""
    return {"type": "string", "pattern": to_json_pattern(node)}


def string_list_schema(node: Node, min_items: int, max_items: int) -> dict[str, Any]:
    return {"type": "array", "items": string_schema(node), "minItems": min_items, "maxItems": max_items}


def json_string_form(node: Node) -> Node:
    """The JSON text of a string matching ``node`` (its characters need no escaping)."""
    return seq('"', node, '"')


def json_array_form(item: Node, min_items: int, max_items: int) -> Node:
    """The JSON text of an array of ``min_items``..``max_items`` items, any whitespace between
    tokens (up to :data:`MAX_JSON_SPACE` characters)."""
    more = Rep(seq(_WS, ",", _WS, item), min_items - 1, max_items - 1)
    return seq("[", _WS, item, more, _WS, "]")


def json_tuple_form(items: Sequence[Node]) -> Node:
    """The JSON text of a fixed-length array ``[a, b, ...]``."""
    parts: list[Node] = [seq("[", _WS, items[0])]
    parts += [seq(_WS, ",", _WS, it) for it in items[1:]]
    return seq(*parts, _WS, "]")
