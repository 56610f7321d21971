"""A small regular grammar: one description gives the vLLM guided-decoding regex, the
JSON-schema ``pattern`` of a string, the GBNF of llama.cpp's server and of xgrammar, and the
character automaton that the local logits processor walks.

Nodes are characters-from-a-set, sequences, alternatives and bounded repeats; that is all the
action and skill-label grammars need. Matching goes through a Thompson NFA that is determinised
lazily (each reachable state set gets an int id once), so a grammar with many repeats costs only
the states that decoding actually visits.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

# -- grammar nodes ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Chars:
    chars: frozenset[str]


@dataclass(frozen=True)
class Seq:
    parts: tuple[Node, ...]


@dataclass(frozen=True)
class Alt:
    options: tuple[Node, ...]


@dataclass(frozen=True)
class Rep:
    node: Node
    min: int
    max: int


Node = Chars | Seq | Alt | Rep


def lit(text: str) -> Node:
    """The literal string ``text``."""
    return Seq(tuple(Chars(frozenset(c)) for c in text))


def one_of(chars: Iterable[str]) -> Chars:
    return Chars(frozenset(chars))


def seq(*parts: Node | str) -> Seq:
    return Seq(tuple(lit(p) if isinstance(p, str) else p for p in parts))


def alt(*options: Node | str) -> Node:
    opts = tuple(lit(o) if isinstance(o, str) else o for o in options)
    return opts[0] if len(opts) == 1 else Alt(opts)


def opt(node: Node | str) -> Rep:
    return Rep(lit(node) if isinstance(node, str) else node, 0, 1)


def int_range(hi: int) -> Node:
    """Decimal integers 0..hi without leading zeros."""
    if hi < 0:
        raise ValueError(f"int_range needs hi >= 0, got {hi}")
    digits = "0123456789"
    options: list[Node] = []
    # One option per length below hi's length: any number of that length.
    s = str(hi)
    for n in range(1, len(s)):
        first = one_of(digits) if n == 1 else one_of(digits[1:])
        options.append(seq(first, *[one_of(digits)] * (n - 1)))
    # Numbers with hi's length and <= hi, digit by digit (the usual range-regex construction).
    lo_first = 0 if len(s) == 1 else 1
    for i, ch in enumerate(s):
        d = int(ch)
        lo = lo_first if i == 0 else 0
        if d > lo:
            head = [lit(s[:i])] if i else []
            options.append(seq(*head, one_of(digits[lo:d]), *[one_of(digits)] * (len(s) - i - 1)))
    options.append(lit(s))
    return alt(*options)


# -- regex --------------------------------------------------------------------------------------


def to_regex(node: Node, *, group: str = "(?:") -> str:
    """A Python/``re``-compatible regex for ``node`` (also what vLLM's guided regex takes).

    ``group`` opens a group: non-capturing by default; :func:`to_json_pattern` uses plain ``(``,
    the only form every JSON-schema-to-grammar converter reads (llama.cpp's refuses ``(?:``).
    """
    if isinstance(node, Chars):
        return _class_regex(node.chars)
    if isinstance(node, Seq):
        return "".join(
            f"{group}{to_regex(p, group=group)})" if isinstance(p, Alt) else to_regex(p, group=group)
            for p in node.parts
        )
    if isinstance(node, Alt):
        return "|".join(to_regex(o, group=group) for o in node.options)
    inner = to_regex(node.node, group=group)
    if not (isinstance(node.node, Chars) or (isinstance(node.node, Seq) and len(node.node.parts) == 1)):
        inner = f"{group}{inner})"
    if (node.min, node.max) == (0, 1):
        return inner + "?"
    bounds = f"{node.min}" if node.min == node.max else f"{node.min},{node.max}"
    return inner + "{" + bounds + "}"


def to_json_pattern(node: Node) -> str:
    """The anchored regex of a JSON-schema ``pattern`` (ECMA-262 reads it the same)."""
    body = to_regex(node, group="(")
    return f"^({body})$" if isinstance(node, Alt) else f"^{body}$"  # ^a|b$ would anchor a and b alone


def _class_regex(chars: frozenset[str]) -> str:
    if len(chars) == 1:
        c = next(iter(chars))
        return "\\" + c if c in _META else c
    return _bracket_class(chars, _esc)


def _bracket_class(chars: frozenset[str], escape: Callable[[str], str]) -> str:
    """``[...]`` of ``chars``, each written by ``escape``; runs of three or more consecutive
    characters become a range (``[0-9]``), which regex and GBNF read alike."""
    cs = sorted(chars)
    out, i = [], 0
    while i < len(cs):
        j = i
        while j + 1 < len(cs) and ord(cs[j + 1]) == ord(cs[j]) + 1:
            j += 1
        if j - i >= 2:
            out.append(f"{escape(cs[i])}-{escape(cs[j])}")
        else:
            out.extend(escape(c) for c in cs[i : j + 1])
        i = j + 1
    return "[" + "".join(out) + "]"


# Escape only what is special, so the regex also reads the same in vLLM's regex engines.
_META = set(".^$*+?{}[]\\|()")


def _esc(c: str) -> str:
    return "\\" + c if c in "\\]^-[" else c


# -- automaton ----------------------------------------------------------------------------------


class Automaton:
    """Lazily determinised automaton of a grammar: int states, ``step`` per character."""

    DEAD = -1

    def __init__(self, node: Node):
        self._eps: list[list[int]] = []
        self._edges: list[list[tuple[frozenset[str], int]]] = []
        start, self._accept = self._build(node)
        self._sets: list[frozenset[int]] = []
        self._ids: dict[frozenset[int], int] = {}
        self._trans: dict[tuple[int, str], int] = {}
        self.start = self._intern(self._closure({start}))
        self.alphabet: frozenset[str] = frozenset().union(*(cs for es in self._edges for cs, _ in es))
        self._nfa_dist = self._distances_to_accept()
        self._dist: dict[int, float] = {}

    # Thompson construction: each node becomes a fragment (entry, exit).
    def _new(self) -> int:
        self._eps.append([])
        self._edges.append([])
        return len(self._eps) - 1

    def _build(self, node: Node) -> tuple[int, int]:
        if isinstance(node, Chars):
            s, t = self._new(), self._new()
            self._edges[s].append((node.chars, t))
            return s, t
        if isinstance(node, Seq):
            s = cur = self._new()
            for p in node.parts:
                a, b = self._build(p)
                self._eps[cur].append(a)
                cur = b
            return s, cur
        if isinstance(node, Alt):
            s, t = self._new(), self._new()
            for o in node.options:
                a, b = self._build(o)
                self._eps[s].append(a)
                self._eps[b].append(t)
            return s, t
        s = cur = self._new()
        t = self._new()
        for i in range(node.max):
            a, b = self._build(node.node)
            self._eps[cur].append(a)
            if i >= node.min:
                self._eps[cur].append(t)  # the optional copies may be skipped
            cur = b
        self._eps[cur].append(t)
        if node.min == 0 and node.max == 0:
            self._eps[s].append(t)
        return s, t

    def _distances_to_accept(self) -> list[float]:
        # 0-1 BFS backwards from the accept state: characters cost 1, epsilon moves 0.
        rev: list[list[tuple[int, int]]] = [[] for _ in self._eps]
        for a, targets in enumerate(self._eps):
            for b in targets:
                rev[b].append((a, 0))
        for a, edges in enumerate(self._edges):
            for _, b in edges:
                rev[b].append((a, 1))
        dist = [float("inf")] * len(self._eps)
        dist[self._accept] = 0
        queue = deque([self._accept])
        while queue:
            b = queue.popleft()
            for a, w in rev[b]:
                if dist[b] + w < dist[a]:
                    dist[a] = dist[b] + w
                    queue.appendleft(a) if w == 0 else queue.append(a)
        return dist

    def distance(self, state: int) -> float:
        """Fewest characters that complete a reply from ``state`` (0 when accepting)."""
        if state == self.DEAD:
            return float("inf")
        d = self._dist.get(state)
        if d is None:
            d = self._dist[state] = min(self._nfa_dist[s] for s in self._sets[state])
        return d

    def _closure(self, states: Iterable[int]) -> frozenset[int]:
        stack, seen = list(states), set(states)
        while stack:
            for n in self._eps[stack.pop()]:
                if n not in seen:
                    seen.add(n)
                    stack.append(n)
        return frozenset(seen)

    def _intern(self, states: frozenset[int]) -> int:
        if not states:
            return self.DEAD
        sid = self._ids.get(states)
        if sid is None:
            sid = self._ids[states] = len(self._sets)
            self._sets.append(states)
        return sid

    def step(self, state: int, ch: str) -> int:
        """The state after reading ``ch`` (``DEAD`` when ``ch`` cannot come next)."""
        if state == self.DEAD:
            return self.DEAD
        key = (state, ch)
        nxt = self._trans.get(key)
        if nxt is None:
            targets = {t for s in self._sets[state] for cs, t in self._edges[s] if ch in cs}
            nxt = self._trans[key] = self._intern(self._closure(targets)) if targets else self.DEAD
        return nxt

    def walk(self, state: int, text: str) -> int:
        for ch in text:
            state = self.step(state, ch)
            if state == self.DEAD:
                break
        return state

    def forced(self, state: int, limit: int = 512) -> str:
        """The characters every reply from ``state`` writes next: the run up to the first
        choice, or to a point where the reply may end (empty when the next character is free)."""
        out: list[str] = []
        while len(out) < limit and state != self.DEAD and not self.is_accepting(state):
            chars = {c for s in self._sets[state] for cs, _ in self._edges[s] for c in cs}
            if len(chars) != 1:
                break
            (ch,) = chars
            out.append(ch)
            state = self.step(state, ch)
        return "".join(out)

    def is_accepting(self, state: int) -> bool:
        return state != self.DEAD and self._accept in self._sets[state]

    def can_continue(self, state: int) -> bool:
        """Whether any character may follow (False: only end-of-reply is left)."""
        return state != self.DEAD and any(self._edges[s] for s in self._sets[state])

    def matches(self, text: str) -> bool:
        return self.is_accepting(self.walk(self.start, text))


# -- GBNF ---------------------------------------------------------------------------------------


def to_gbnf(node: Node) -> str:
    """The same grammar in GBNF, as one ``root`` rule: the ``grammar`` field of llama.cpp's
    server, and the EBNF that xgrammar compiles for local decoding."""
    return f"root ::= {_gbnf(node)}\n"


def _gbnf(node: Node) -> str:
    if isinstance(node, Chars):
        return _gbnf_class(node.chars)
    if isinstance(node, Seq):
        # Runs of single characters become one quoted literal, which GBNF reads fastest.
        out: list[str] = []
        run = ""
        for p in _flat(node):
            if isinstance(p, Chars) and len(p.chars) == 1:
                run += next(iter(p.chars))
                continue
            if run:
                out.append(_gbnf_literal(run))
                run = ""
            out.append(f"({_gbnf(p)})" if isinstance(p, Alt) else _gbnf(p))
        if run:
            out.append(_gbnf_literal(run))
        return " ".join(out) if out else '""'
    if isinstance(node, Alt):
        return " | ".join(_gbnf(o) for o in node.options)
    inner = f"({_gbnf(node.node)})"
    if (node.min, node.max) == (0, 1):
        return inner + "?"
    bounds = f"{node.min}" if node.min == node.max else f"{node.min},{node.max}"
    return inner + "{" + bounds + "}"


def _flat(node: Seq) -> list[Node]:
    out: list[Node] = []
    for p in node.parts:
        out.extend(_flat(p) if isinstance(p, Seq) else [p])
    return out


_GBNF_ESCAPES = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _gbnf_literal(text: str) -> str:
    return '"' + "".join(_GBNF_ESCAPES.get(c, c) for c in text) + '"'


def _gbnf_class(chars: frozenset[str]) -> str:
    if len(chars) == 1:
        return _gbnf_literal(next(iter(chars)))
    return _bracket_class(chars, _gbnf_class_char)


def _gbnf_class_char(c: str) -> str:
    return "\\" + c if c in "\\]^-[" else _GBNF_ESCAPES.get(c, c)
