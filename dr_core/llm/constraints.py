"""Output constraints: the action grammar and the skill-label grammar.

A constraint is used three ways, all from one grammar (:mod:`dr_core.llm.grammar`):

- local backends mask the logits while decoding (:class:`GrammarLogitsProcessor`, or
  xgrammar on the same grammar's GBNF: :func:`grammar_processor`), so every reply is in the
  grammar;
- remote backends send the grammar in the form the server reads: a JSON schema
  (:meth:`GrammarConstraint.json_schema`, from the same parts, :mod:`dr_core.llm.schema`), the
  GBNF (:attr:`GrammarConstraint.gbnf`) or the regex (:attr:`GrammarConstraint.regex`);
- every backend validates the reply with :meth:`GrammarConstraint.validate`, which parses it and
  raises :class:`ConstraintViolation` with a message that says what is valid (the text fed back
  to the model on a retry).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
import weakref
from collections import OrderedDict
from collections.abc import Collection, Sequence
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

from dr_core.action_text import ActionGrammar, check_upper
from dr_core.decompose.skills import SkillLabel, Vocabulary, default_vocabulary, parse_plan
from dr_core.exceptions import SkillLabelError
from dr_core.llm.exceptions import ConstraintViolation, LLMConfigError
from dr_core.llm.grammar import Automaton, Node, Rep, alt, int_range, opt, seq, to_gbnf, to_regex
from dr_core.llm.schema import (
    action_list_schema,
    json_array_form,
    json_string_form,
    json_tuple_form,
    string_list_schema,
    string_schema,
)
from dr_core.llm.token_vocab import TokenVocab, token_vocab

_SEP = seq(",", opt(" "))  # ", " or "," between items
_FENCE_RE = re.compile(r"^```[a-zA-Z]*\s*(.*?)\s*```$", re.S)
_OBJ_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


@runtime_checkable
class OutputConstraint(Protocol):
    """What a backend needs to enforce and check a reply format."""

    name: str

    @property
    def key(self) -> str: ...  # stable identity, part of record/replay keys

    @property
    def regex(self) -> str: ...

    def automaton(self) -> Automaton: ...

    def validate(self, text: str) -> Any: ...

    def feedback(self, error: str) -> str: ...


_AUTOMATA: OrderedDict[str, Automaton] = OrderedDict()  # by constraint key, least recently used first
_AUTOMATA_LOCK = threading.Lock()
_MAX_AUTOMATA = 64


class GrammarConstraint:
    """Base: a grammar, its regex and automaton, and a parser that explains failures."""

    name = "grammar"
    description = "a reply in the required format"

    def grammar(self) -> Node:
        raise NotImplementedError

    @cached_property
    def regex(self) -> str:
        """The whole-reply regex (vLLM ``structured_outputs.regex`` / ``guided_regex``)."""
        return to_regex(self.grammar())

    @cached_property
    def gbnf(self) -> str:
        """The whole-reply GBNF (llama.cpp server's ``grammar`` field; xgrammar locally)."""
        return to_gbnf(self.grammar())

    def json_schema(self) -> dict[str, Any]:
        """The JSON schema of the reply's JSON form (a server's ``response_format``)."""
        raise NotImplementedError

    def json_grammar(self) -> Node:
        """The grammar of the JSON form's text (what a server that honours the schema writes)."""
        raise NotImplementedError

    @cached_property
    def key(self) -> str:
        return f"{self.name}:{hashlib.sha256(self.regex.encode()).hexdigest()[:16]}"

    def automaton(self) -> Automaton:
        """The character automaton; built once per grammar (shared by equal constraints: a
        predictor makes a new constraint per query, and the automaton's lazily built states and
        the token masks cached on it are what make decoding fast)."""
        a = self.__dict__.get("_automaton")
        if a is None:
            with _AUTOMATA_LOCK:
                a = _AUTOMATA.get(self.key)
                if a is None:
                    a = _AUTOMATA[self.key] = Automaton(self.grammar())
                    while len(_AUTOMATA) > _MAX_AUTOMATA:
                        _AUTOMATA.popitem(last=False)
                else:
                    _AUTOMATA.move_to_end(self.key)
            self.__dict__["_automaton"] = a
        return a

    def json_automaton(self) -> Automaton:
        a = self.__dict__.get("_json_automaton")
        if a is None:
            a = self.__dict__["_json_automaton"] = Automaton(self.json_grammar())
        return a

    def complies(self, text: str, *, partial: bool = False) -> bool:
        """Whether ``text`` is exactly a reply of the grammar, in its plain or its JSON form:
        what a server that enforces the constraint writes (no prose, no code fence, unlike the
        lenient :meth:`validate`). ``partial``: a reply cut off by the token limit or a stop
        string counts when it is the start of one."""
        s = text.strip()
        for a in (self.automaton(), self.json_automaton()):
            st = a.walk(a.start, s)
            if a.is_accepting(st) or (partial and st != a.DEAD):
                return True
        return False

    def validate(self, text: str) -> Any:
        raise NotImplementedError

    def feedback(self, error: str) -> str:
        """The retry message: the error, then what to write instead."""
        return f"That reply was not valid: {error}. Reply again with only {self.description}, nothing else."

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.key})"


def _strip(text: str) -> str:
    s = text.strip()
    m = _FENCE_RE.match(s)
    return m.group(1).strip() if m else s


def _bracketed(items: Sequence[Node]) -> Node:
    """``[a, b, ...]``: the items in order, ``,`` or ``, `` between them."""
    return seq("[", items[0], *[p for i in items[1:] for p in (_SEP, i)], "]")


class ActionListConstraint(GrammarConstraint):
    """Replies like ``[[50, 20, 30, 36, 18, 36, 1], [...]]``: 1..max_actions lists of 7 ints,
    each int within its bin range ``0..upper`` (the codec's ``ActionCodec.upper``; on the
    paper's grid 0..99 for positions, 0..71 for rotations, 0/1 for the gripper).

    ``lenient`` accepts prose around the list (the outermost ``[[ ... ]]`` span is parsed);
    with ``lenient=False`` the reply must be the list alone.
    """

    name = "action_list"

    def __init__(
        self,
        *,
        upper: Sequence[int],
        max_actions: int = 10,
        min_actions: int = 1,
        lenient: bool = True,
    ):
        self.upper = check_upper(upper, LLMConfigError)
        self.action_grammar = ActionGrammar.for_actions(self.upper)
        if not 1 <= min_actions <= max_actions:
            raise LLMConfigError(
                f"need 1 <= min_actions <= max_actions, got min={min_actions} max={max_actions}"
            )
        self.max_actions = max_actions
        self.min_actions = min_actions
        self.lenient = lenient
        self.description = (
            f"a list of {min_actions} to {max_actions} actions, each a list of 7 integers "
            f"{self.action_grammar.field_list()} with {self.range_text()}, "
            "e.g. [[50, 40, 30, 36, 18, 36, 1]]"
        )

    def range_text(self) -> str:
        u = self.upper
        return f"ix, iy, iz in 0..{u[0]}/{u[1]}/{u[2]}, angles in 0..{u[3]}/{u[4]}/{u[5]}, gripper 0..{u[6]}"

    def grammar(self) -> Node:
        action = _bracketed([int_range(u) for u in self.upper])
        more = Rep(seq(_SEP, action), self.min_actions - 1, self.max_actions - 1)
        return seq("[", action, more, "]")

    def json_schema(self) -> dict[str, Any]:
        return action_list_schema(self.upper, self.min_actions, self.max_actions)

    def json_grammar(self) -> Node:
        action = json_tuple_form([int_range(u) for u in self.upper])
        return json_array_form(action, self.min_actions, self.max_actions)

    def validate(self, text: str) -> tuple[tuple[int, ...], ...]:
        """Parse the reply into 7-int tuples; raise ConstraintViolation naming the problem."""
        s = _strip(text)
        if self.lenient and not s.startswith("["):
            i, j = s.find("["), s.rfind("]")
            if i < 0 or j < i:
                raise ConstraintViolation(f"no list found in the reply {_short(text)}")
            s = s[i : j + 1]
        try:
            data = json.loads(s)
        except json.JSONDecodeError as e:
            raise ConstraintViolation(
                f"the reply is not a list of 7-integer lists ({e.msg} at char {e.pos}): {_short(text)}"
            ) from None
        if not isinstance(data, list) or not data:
            raise ConstraintViolation(f"expected a non-empty list of actions, got {_short(text)}")
        if data and all(isinstance(v, int) and not isinstance(v, bool) for v in data):
            data = [data]  # a single bare action
        if not self.min_actions <= len(data) <= self.max_actions:
            raise ConstraintViolation(
                f"expected {self.min_actions} to {self.max_actions} actions, got {len(data)}"
            )
        out = []
        for k, a in enumerate(data):
            if not isinstance(a, list) or len(a) != self.action_grammar.arity:
                n = len(a) if isinstance(a, list) else type(a).__name__
                raise ConstraintViolation(f"action {k + 1} must be a list of 7 integers, got {n}: {a!r}")
            problems = self.action_grammar.problems(a)
            if problems:
                first = problems[0]
                valid = "" if first.kind == "not_integer" else f"; valid: {self.range_text()}"
                raise ConstraintViolation(f"action {k + 1}: {first.message}{valid}")
            out.append(tuple(a))
        return tuple(out)


class SkillActionConstraint(GrammarConstraint):
    """Replies of the ``relative`` prompt style: one ``Skill: [dx, dy, dz, iroll, ipitch, iyaw,
    gripper]`` line per plan skill, the skills given (the grammar spells them out, so the model
    writes only the actions). dx, dy, dz are signed voxel offsets within +-bounds[0..2]; the
    rest are bins within 0..upper. The JSON form (for servers that take only a schema) is the
    list of the actions alone."""

    name = "skill_actions"

    def __init__(self, skills: Sequence[str], *, upper: Sequence[int]):
        self.skills = tuple(str(s) for s in skills)
        if not self.skills:
            raise LLMConfigError("a skill-action reply needs at least one plan skill")
        if any(("\n" in s or ":" in s) for s in self.skills):
            raise LLMConfigError(f"skill labels cannot hold ':' or a newline: {self.skills}")
        self.upper = check_upper(upper, LLMConfigError)
        self.step_grammar = ActionGrammar.for_steps(self.upper)
        self.description = (
            f"{len(self.skills)} lines, one per plan skill in order, each 'Skill: [dx, dy, dz, iroll, "
            f"ipitch, iyaw, gripper]' with dx, dy, dz in -{self.upper[0]}..{self.upper[0]}, angles in "
            f"0..{self.upper[3]}, gripper 0..1, e.g. '{self.skills[0]}: [0, 0, 5, 0, 36, 18, 1]'"
        )

    def _ints(self) -> list[Node]:
        return [seq(opt("-"), int_range(u)) for u in self.upper[:3]] + [int_range(u) for u in self.upper[3:]]

    def _action(self) -> Node:
        return _bracketed(self._ints())

    def grammar(self) -> Node:
        lines = [seq(f"{s}: ", self._action()) for s in self.skills]
        return seq(lines[0], *[seq("\n", line) for line in lines[1:]])

    def json_schema(self) -> dict[str, Any]:
        n = len(self.skills)
        schema = action_list_schema(self.upper, n, n)
        for k in range(3):
            u = self.upper[k]
            schema["items"]["prefixItems"][k] = {"type": "integer", "minimum": -u, "maximum": u}
        return schema

    def json_grammar(self) -> Node:
        n = len(self.skills)
        return json_array_form(json_tuple_form(self._ints()), n, n)

    def validate(self, text: str) -> tuple[tuple[int, ...], ...]:
        s = _strip(text)
        if s.startswith("[["):  # the JSON form
            try:
                data = json.loads(s)
            except json.JSONDecodeError as e:
                raise ConstraintViolation(
                    f"the reply is not a list of 7-integer lists ({e.msg}): {_short(text)}"
                ) from None
            lines = [f"{sk}: {json.dumps(a)}" for sk, a in zip(self.skills, data, strict=False)]
            s = "\n".join(lines)
        out = []
        rows = [r for r in s.splitlines() if r.strip()]
        if len(rows) != len(self.skills):
            raise ConstraintViolation(
                f"expected {len(self.skills)} skill lines, got {len(rows)}: {_short(text)}"
            )
        for k, (row, skill) in enumerate(zip(rows, self.skills, strict=True)):
            head, sep, body = row.strip().partition(": ")
            if head != skill or not sep:
                raise ConstraintViolation(f"line {k + 1} must start with {skill + ': '!r}, got {_short(row)}")
            try:
                a = json.loads(body)
            except json.JSONDecodeError:
                raise ConstraintViolation(
                    f"line {k + 1}: {_short(body)} is not a list of 7 integers"
                ) from None
            problems = (
                self.step_grammar.problems(a)
                if isinstance(a, list) and len(a) == self.step_grammar.arity
                else None
            )
            if problems is None or any(p.kind == "not_integer" for p in problems):
                raise ConstraintViolation(f"line {k + 1}: {_short(body)} is not a list of 7 integers")
            if problems:
                raise ConstraintViolation(f"line {k + 1}: {problems[0].message}")
            out.append(tuple(a))
        return tuple(out)


def _check_objects(objects: Collection[str]) -> tuple[str, ...]:
    objs = tuple(dict.fromkeys(objects))
    if not objs:
        raise LLMConfigError("a skill-label constraint needs at least one scene object name")
    bad = [o for o in objs if not _OBJ_NAME_RE.match(o)]
    if bad:
        raise LLMConfigError(
            f"object names {bad} cannot appear in a skill label; use letters, digits, '_', '-', '.'"
        )
    return objs


# Up to this many scene objects the grammar spells out every ordered pair, so a two-object
# label can never name one object twice; beyond it the pair table grows too large and
# validation alone rejects Verb[a, a].
MAX_OBJECTS_FOR_PAIRS = 12


def _label_grammar(vocab: Vocabulary, objects: Sequence[str], graspable: Sequence[str] | None = None) -> Node:
    """Labels over ``objects``; with ``graspable`` given, the grasp verb takes only those (and
    is left out when there are none: nothing in the scene can be picked up)."""
    obj = alt(*objects)
    if 1 < len(objects) <= MAX_OBJECTS_FOR_PAIRS:
        pair = alt(*[seq(a, _SEP, alt(*[b for b in objects if b != a])) for a in objects])
        one_or_pair = alt(*[seq(a, opt(seq(_SEP, alt(*[b for b in objects if b != a])))) for a in objects])
    else:
        pair = seq(obj, _SEP, obj)
        one_or_pair = seq(obj, opt(seq(_SEP, obj)))
    by_arity: dict[tuple[int, ...], list[str]] = {}
    for spec in vocab:
        if graspable is not None and spec.name == vocab.grasp_verb:
            continue
        by_arity.setdefault(tuple(sorted(spec.arity)), []).append(spec.name)
    forms = []
    if graspable:
        forms.append(seq(vocab.grasp_verb, "[", alt(*graspable), "]"))
    for arity, verbs in sorted(by_arity.items()):
        v = alt(*verbs)
        if arity == (1,):
            forms.append(seq(v, "[", obj, "]"))
        elif arity == (2,):
            forms.append(seq(v, "[", pair, "]"))
        else:
            forms.append(seq(v, "[", one_or_pair, "]"))
    return alt(*forms)


def _check_distinct(label: SkillLabel) -> None:
    if len(label.objects) == 2 and label.objects[0] == label.objects[1]:
        raise ConstraintViolation(f"{label} names {label.objects[0]!r} twice; use two different objects")


class SkillPlanConstraint(GrammarConstraint):
    """Plans like ``Reach[cup], Grasp[cup], Place[cup, plate]``: 1..max_steps labels over the
    vocabulary's verbs (with their arities) and the scene's object names."""

    name = "skill_plan"

    def __init__(
        self,
        *,
        objects: Collection[str],
        vocabulary: Vocabulary | None = None,
        max_steps: int = 12,
        min_steps: int = 1,
        graspable: Collection[str] | None = None,
    ):
        self.vocabulary = vocabulary or default_vocabulary()
        self.objects = _check_objects(objects)
        # None: any scene object may be grasped; a collection (maybe empty): only those.
        self.graspable = None if graspable is None else tuple(o for o in self.objects if o in set(graspable))
        if not 1 <= min_steps <= max_steps:
            raise LLMConfigError(f"need 1 <= min_steps <= max_steps, got min={min_steps} max={max_steps}")
        self.max_steps = max_steps
        self.min_steps = min_steps
        self.description = (
            f"{min_steps} to {max_steps} skill labels separated by ', ', each Verb[obj] or "
            f"Verb[obj1, obj2] with verbs from {', '.join(self.vocabulary.names)} and objects from "
            f"{', '.join(self.objects)}"
        )
        if self.graspable is not None:
            self.description += (
                f"; {self.vocabulary.grasp_verb} only on {', '.join(self.graspable)}"
                if self.graspable
                else f"; no {self.vocabulary.grasp_verb} (nothing in the scene can be grasped)"
            )

    def grammar(self) -> Node:
        label = _label_grammar(self.vocabulary, self.objects, self.graspable)
        return seq(label, Rep(seq(_SEP, label), self.min_steps - 1, self.max_steps - 1))

    def json_schema(self) -> dict[str, Any]:
        """An array of label strings, each matching the label grammar."""
        label = _label_grammar(self.vocabulary, self.objects, self.graspable)
        return string_list_schema(label, self.min_steps, self.max_steps)

    def json_grammar(self) -> Node:
        label = json_string_form(_label_grammar(self.vocabulary, self.objects, self.graspable))
        return json_array_form(label, self.min_steps, self.max_steps)

    def validate(self, text: str) -> tuple[SkillLabel, ...]:
        """Parse the plan (``Reach[cup], Grasp[cup]`` or its JSON form ``["Reach[cup]",
        "Grasp[cup]"]``); every object must be a scene object."""
        s = _strip(text)
        s = re.sub(r"^(plan|skills?|answer)\s*:\s*", "", s, flags=re.I)
        items = _json_strings(s) if s.startswith("[") else None
        try:
            if items is None:
                labels = parse_plan(s, self.vocabulary)
            else:
                labels = [SkillLabel.parse(x.strip(), self.vocabulary) for x in items]
        except SkillLabelError as e:
            raise ConstraintViolation(str(e)) from None
        if not self.min_steps <= len(labels) <= self.max_steps:
            raise ConstraintViolation(
                f"expected {self.min_steps} to {self.max_steps} steps, got {len(labels)}"
            )
        for i, lab in enumerate(labels):
            try:
                _check_distinct(lab)
            except ConstraintViolation as e:
                raise ConstraintViolation(f"plan step {i + 1}: {e}") from None
            unknown = [o for o in lab.objects if o not in self.objects]
            if unknown:
                raise ConstraintViolation(
                    f"plan step {i + 1} ({lab}): object(s) {unknown} are not in the scene; "
                    f"scene objects: {', '.join(self.objects)}"
                )
            if (
                self.graspable is not None
                and lab.verb == self.vocabulary.grasp_verb
                and lab.objects[0] not in self.graspable
            ):
                raise ConstraintViolation(
                    f"plan step {i + 1} ({lab}): {lab.objects[0]!r} cannot be grasped; graspable: "
                    f"{', '.join(self.graspable) or 'none (use another verb)'}"
                )
        return tuple(labels)


class SkillLabelConstraint(GrammarConstraint):
    """Exactly one skill label (the VLM annotator's reply). ``lenient`` also accepts a reply
    with prose around a single label, e.g. ``The skill is Grasp[cup].``"""

    name = "skill_label"
    _CANDIDATE_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*\[[^\[\]]+\]")

    def __init__(
        self, *, objects: Collection[str], vocabulary: Vocabulary | None = None, lenient: bool = True
    ):
        self.vocabulary = vocabulary or default_vocabulary()
        self.objects = _check_objects(objects)
        self.lenient = lenient
        self.description = (
            f"one skill label Verb[obj] or Verb[obj1, obj2], verbs: {', '.join(self.vocabulary.names)}; "
            f"objects: {', '.join(self.objects)}"
        )

    def grammar(self) -> Node:
        return _label_grammar(self.vocabulary, self.objects)

    def json_schema(self) -> dict[str, Any]:
        return string_schema(self.grammar())

    def json_grammar(self) -> Node:
        return json_string_form(self.grammar())

    def validate(self, text: str) -> SkillLabel:
        s = _strip(text).rstrip(".")
        if s.startswith('"'):  # the JSON form: one string
            try:
                v = json.loads(s)
            except json.JSONDecodeError:
                v = None
            if isinstance(v, str):
                s = v.strip()
        try:
            return self._parse(s)
        except ConstraintViolation as strict_error:
            if not self.lenient:
                raise
            ok = set()
            for cand in {m.group(0) for m in self._CANDIDATE_RE.finditer(s)}:
                try:
                    ok.add(self._parse(cand))
                except ConstraintViolation:
                    pass
            if len(ok) == 1:
                return ok.pop()
            if not ok:
                raise strict_error from None  # its message says what is wrong with the label
            raise ConstraintViolation(
                f"expected one skill label, found {len(ok)} valid labels in {_short(text)}"
            ) from None

    def _parse(self, s: str) -> SkillLabel:
        try:
            label = SkillLabel.parse(s, self.vocabulary)
        except SkillLabelError as e:
            raise ConstraintViolation(str(e)) from None
        _check_distinct(label)
        unknown = [o for o in label.objects if o not in self.objects]
        if unknown:
            raise ConstraintViolation(
                f"object(s) {unknown} in {label} are not in the scene; "
                f"scene objects: {', '.join(self.objects)}"
            )
        return label


def _json_strings(s: str) -> list[str] | None:
    """The items of a JSON array of strings, or None when ``s`` is not one."""
    try:
        v = json.loads(s)
    except json.JSONDecodeError:
        return None
    if isinstance(v, list) and v and all(isinstance(x, str) for x in v):
        return v
    return None


def _short(text: str, n: int = 160) -> str:
    t = text.strip().replace("\n", " ")
    return repr(t if len(t) <= n else t[:n] + "...")


# -- local enforcement: token index + logits processor -------------------------------------------


# automaton -> {(id(index), eos): (index, successors, allowed)}; the index is kept to detect id reuse.
_STEP_TABLES: weakref.WeakKeyDictionary[
    Automaton, dict[tuple[int, tuple[int, ...]], tuple[Any, dict, dict]]
] = weakref.WeakKeyDictionary()


def _step_tables(automaton: Automaton, index: TokenVocab, eos: tuple[int, ...]) -> tuple[dict, dict]:
    """The (successors, allowed ids) tables of an automaton under a token index. Keyed by the
    index's id while the index lives (an index is kept as long as its tokenizer)."""
    with _AUTOMATA_LOCK:
        per = _STEP_TABLES.setdefault(automaton, {})
        key = (id(index), eos)
        entry = per.get(key)
        if entry is None or entry[0] is not index:
            entry = per[key] = (index, {}, {})
        return entry[1], entry[2]


class GrammarLogitsProcessor:
    """A transformers ``LogitsProcessor`` that only lets grammar-continuing tokens through.

    The allowed-token set of each automaton state is computed once by walking the token trie
    with the automaton (dead branches are cut at their first character) and cached, so a step
    costs a dictionary lookup after warm-up. End-of-sequence tokens are allowed exactly when the
    text so far is a complete reply.

    With ``max_new_tokens`` the processor is budget-aware: a token is allowed only if the reply
    can still be completed in the tokens left (every single character is a token, so the
    automaton's character distance to acceptance bounds that). A reply is then never cut off
    mid-list by the token limit; near the limit the model is steered to close it.
    """

    def __init__(
        self,
        constraint: OutputConstraint,
        tokenizer: Any,
        eos_token_ids: Sequence[int],
        prompt_len: int,
        max_new_tokens: int | None = None,
    ):
        self.automaton = constraint.automaton()
        self.index = token_vocab(tokenizer)
        self.trie = self.index.trie(self.automaton.alphabet)
        self.eos = [int(e) for e in eos_token_ids]
        if not self.eos:
            raise LLMConfigError("constrained decoding needs the model's end-of-sequence token id")
        self.prompt_len = prompt_len
        self.max_new_tokens = max_new_tokens
        need = self.automaton.distance(self.automaton.start)
        if max_new_tokens is not None and need > max_new_tokens:
            # The budget counts a token per character (the worst case), so the mask would end
            # the reply at once: an empty reply that says nothing of why.
            raise LLMConfigError(
                f"the shortest reply the {constraint.name} grammar allows is {need:.0f} characters, and "
                f"max_new_tokens={max_new_tokens} must cover it (the constrained decoder counts one "
                f"token per character at worst); raise max_new_tokens to at least {need:.0f}"
            )
        # Per automaton and token index, shared by every processor of the same grammar and
        # tokenizer: a state's successors are found once (a trie walk), not once per request.
        self._next, self._allowed = _step_tables(self.automaton, self.index, tuple(self.eos))
        self._rows: dict[int, tuple[int, int]] = {}  # row -> (tokens consumed, state)
        self._masks: dict[tuple[Any, ...], Any] = {}

    def successors(self, state: int) -> list[tuple[int, int]]:
        """Every (token id, state after it) that keeps the reply in the grammar."""
        nxt = self._next.get(state)
        if nxt is None:
            nxt = []
            stack = [(self.trie, state)]
            a = self.automaton
            while stack:
                node, st = stack.pop()
                for ch, child in node.items():
                    if ch is None:
                        continue
                    nst = a.step(st, ch)
                    if nst != a.DEAD:
                        nxt.extend((tid, nst) for tid in child.get(None, ()))
                        stack.append((child, nst))
            self._next[state] = nxt
        return nxt

    def allowed(self, state: int, budget: int | None = None) -> list[int]:
        """Allowed token ids in ``state`` with ``budget`` tokens left after this one."""
        a = self.automaton
        full = self._allowed.get(state)
        if full is None:
            full = [tid for tid, _ in self.successors(state)]
            if a.is_accepting(state) or not full:
                full.extend(self.eos)  # complete (or stuck): let the reply end
            self._allowed[state] = full
        if budget is None:
            return full
        succ = self.successors(state)
        if all(a.distance(n) <= budget for _, n in succ):
            return full
        ids = [tid for tid, n in succ if a.distance(n) <= budget]
        if a.is_accepting(state) or not ids:
            ids.extend(self.eos)
        return ids

    def _max_distance(self, state: int) -> float:
        return max((self.automaton.distance(n) for _, n in self.successors(state)), default=0)

    def state_of(self, row: int, generated: Sequence[int]) -> int:
        done, st = self._rows.get(row, (0, self.automaton.start))
        for tid in generated[done:]:
            if int(tid) in self.eos:
                break
            st = self.automaton.walk(st, self.index.texts.get(int(tid), "\x00"))
        self._rows[row] = (len(generated), st)
        return st

    def step_key(self, row: int, generated: Sequence[int]) -> tuple[int, int | None]:
        """(automaton state, token budget or None) of a row: what its mask depends on."""
        st = self.state_of(row, generated)
        budget = None
        if self.max_new_tokens is not None:
            # Tokens left after this one; far from the limit it cannot bite (cache one mask).
            left = self.max_new_tokens - len(generated) - 1
            budget = left if left < self._max_distance(st) else None
        return st, budget

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        import torch

        for row in range(input_ids.shape[0]):
            st, budget = self.step_key(row, input_ids[row, self.prompt_len :].tolist())
            key = (st, budget, scores.shape[-1], str(scores.device))
            mask = self._masks.get(key)
            if mask is None:
                mask = torch.full((scores.shape[-1],), float("-inf"), device=scores.device)
                ids = [i for i in self.allowed(st, budget) if i < scores.shape[-1]]
                mask[torch.tensor(ids, dtype=torch.long, device=scores.device)] = 0.0
                self._masks[key] = mask
            scores[row] = scores[row] + mask
        return scores


class NumpyGrammarProcessor(GrammarLogitsProcessor):
    """The same grammar mask for llama-cpp-python: one row of numpy logits in vocabulary order,
    ``input_ids`` being the prompt and the reply so far."""

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        import numpy as np

        st, budget = self.step_key(0, [int(t) for t in input_ids[self.prompt_len :]])
        key = (st, budget, scores.shape[-1])
        mask = self._masks.get(key)
        if mask is None:
            mask = np.full(scores.shape[-1], -np.inf, dtype=scores.dtype)
            mask[[i for i in self.allowed(st, budget) if i < scores.shape[-1]]] = 0.0
            self._masks[key] = mask
        return scores + mask


# -- choosing the local grammar engine -----------------------------------------------------------

GRAMMAR_ENGINES = ("masks", "xgrammar")
GRAMMAR_ENGINE_ENV = "DR_GRAMMAR_ENGINE"
# The hand-written masks stay the default: benchmarks/bench_constraints.py measures them at
# least as fast as xgrammar on the embedded model, and they are budget-aware.
DEFAULT_GRAMMAR_ENGINE = "masks"


def grammar_engine(engine: str | None = None) -> str:
    """The local grammar engine: ``engine``, else ``DR_GRAMMAR_ENGINE``, else the default."""
    e = (engine or os.environ.get(GRAMMAR_ENGINE_ENV) or DEFAULT_GRAMMAR_ENGINE).strip().lower()
    if e not in GRAMMAR_ENGINES:
        raise LLMConfigError(
            f"unknown grammar engine {e!r} (from {'the argument' if engine else GRAMMAR_ENGINE_ENV}); "
            f"valid: {', '.join(GRAMMAR_ENGINES)}"
        )
    return e


def grammar_processor(
    constraint: OutputConstraint,
    tokenizer: Any,
    eos_token_ids: Sequence[int],
    prompt_len: int,
    max_new_tokens: int | None = None,
    *,
    scores: str = "torch",
    engine: str | None = None,
) -> Any:
    """The logits processor that holds local decoding to ``constraint``.

    ``scores``: ``"torch"`` for transformers (a ``LogitsProcessor``), ``"numpy"`` for
    llama-cpp-python. ``engine``: ``"masks"`` (:class:`GrammarLogitsProcessor` /
    :class:`NumpyGrammarProcessor`) or ``"xgrammar"`` (:mod:`dr_core.llm.xgrammar_masks`, on the
    constraint's GBNF), default from ``DR_GRAMMAR_ENGINE``.
    """
    if scores not in ("torch", "numpy"):
        raise LLMConfigError(f"scores must be 'torch' or 'numpy', got {scores!r}")
    if grammar_engine(engine) == "xgrammar":
        from dr_core.llm.xgrammar_masks import XGrammarLogitsProcessor, XGrammarNumpyProcessor

        cls: Any = XGrammarNumpyProcessor if scores == "numpy" else XGrammarLogitsProcessor
    else:
        cls = NumpyGrammarProcessor if scores == "numpy" else GrammarLogitsProcessor
    return cls(constraint, tokenizer, eos_token_ids, prompt_len, max_new_tokens=max_new_tokens)
