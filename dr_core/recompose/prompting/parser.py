"""Parse an LLM reply into 7-int actions, reporting every deviation.

X-ICM takes every innermost ``[...]`` with 7 ints and silently substitutes a default action on
failure. Here nothing is substituted: a list that is not a valid action is dropped and reported
with its kind and position, so a user can see exactly why a prompt led to a bad action. Each
list is read and checked by :class:`dr_core.action_text.ActionGrammar` on the ranges of the
codec in use, the reader the relative style, the grammar constraints and the robot panel share.

Issue kinds (errors make ``ok`` False; warnings do not):
- errors: ``no_list``, ``wrong_arity``, ``not_integer``, ``out_of_range``, ``unclosed_list``,
  ``too_many``, ``too_long`` (a reply over :data:`MAX_REPLY_CHARS`, refused unread)
- warnings: ``prose`` (text besides the lists), ``skill_label`` (the model echoed a label such
  as ``Grasp[cup]``; the system prompt asks for actions only), ``plan_mismatch`` (the number
  of actions differs from the number of plan skills, when the plan is known: one action per
  skill is what the prompt asks for)
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from dr_core.action_text import SHOWN, ActionGrammar, shorten
from dr_core.data.records import DiscreteAction

if TYPE_CHECKING:
    from dr_core.actions import ActionCodec

ERROR_KINDS = (
    "no_list",
    "wrong_arity",
    "not_integer",
    "out_of_range",
    "unclosed_list",
    "too_many",
    "too_long",
)
WARNING_KINDS = ("prose", "skill_label", "plan_mismatch")

# A reply the grammar allows is a few kB (25 actions of 7 short ints); anything far longer is
# an unconstrained server or a degenerate model, and is refused before it is scanned.
MAX_REPLY_CHARS = 65_536

_INNER = re.compile(r"\[[^\[\]]*\]")


@dataclass(frozen=True, kw_only=True)
class ParseIssue:
    kind: str
    message: str
    span: tuple[int, int]  # character offsets in the reply
    text: str

    @classmethod
    def of_reply(cls, kind: str, message: str, reply: str, quoted: int = 0) -> ParseIssue:
        """An issue of the whole reply (none of it is a list, too many actions): its span is
        all of it, and it quotes the reply's first ``quoted`` characters."""
        return cls(kind=kind, message=message, span=(0, len(reply)), text=reply[:quoted])

    @property
    def is_error(self) -> bool:
        return self.kind in ERROR_KINDS

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "message": self.message, "span": list(self.span), "text": self.text}


@dataclass(frozen=True, kw_only=True)
class ParseResult:
    reply: str
    actions: tuple[DiscreteAction, ...]
    issues: tuple[ParseIssue, ...]

    @property
    def ok(self) -> bool:
        """At least one action and no error-level issue."""
        return bool(self.actions) and not self.errors

    @property
    def errors(self) -> tuple[ParseIssue, ...]:
        return tuple(i for i in self.issues if i.is_error)

    @property
    def warnings(self) -> tuple[ParseIssue, ...]:
        return tuple(i for i in self.issues if not i.is_error)

    def against_plan(self, plan_skills: int | None) -> ParseResult:
        """This result with a ``plan_mismatch`` warning when its action count differs from the
        plan's number of skills (the prompt asks for one action per skill); ``None``: no plan."""
        issues = [i for i in self.issues if i.kind != "plan_mismatch"]
        n = len(self.actions)
        if plan_skills is not None and n and n != plan_skills:
            more = "more" if n > plan_skills else "fewer"
            issues.append(
                ParseIssue(
                    kind="plan_mismatch",
                    message=f"{n} action(s) against a {plan_skills}-skill plan: {more} actions than "
                    f"plan skills (expected {plan_skills}, one per skill)",
                    span=(0, len(self.reply)),
                    text="",
                )
            )
        issues.sort(key=lambda i: i.span[0])
        return replace(self, issues=tuple(issues))

    def summary(self) -> str:
        head = f"{len(self.actions)} action(s), {len(self.errors)} error(s), {len(self.warnings)} warning(s)"
        return "\n".join([head] + [f"  {i.kind}: {i.message}" for i in self.issues])

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "actions": [list(a) for a in self.actions],
            "issues": [i.to_dict() for i in self.issues],
        }


def _label_before(reply: str, start: int) -> int | None:
    """Start of an identifier directly before ``reply[start]`` (``Grasp[cup]``), else None.

    Scans backwards over whitespace and identifier characters only, so over a whole reply the
    scans never overlap: parsing stays linear in the reply's length.
    """
    i = start
    while i > 0 and reply[i - 1].isspace():
        i -= 1
    end = i
    while i > 0 and (reply[i - 1].isascii() and (reply[i - 1].isalnum() or reply[i - 1] == "_")):
        i -= 1
    while i < end and reply[i].isdigit():  # an identifier starts with a letter or '_'
        i += 1
    return i if i < end else None


def too_long(reply: str) -> ParseIssue | None:
    """The ``too_long`` error of a reply over :data:`MAX_REPLY_CHARS`, else None."""
    if len(reply) <= MAX_REPLY_CHARS:
        return None
    return ParseIssue.of_reply(
        "too_long",
        f"reply is {len(reply):,} characters; the parser reads at most {MAX_REPLY_CHARS:,} "
        "(a reply of actions is a few thousand), so none of it was read",
        reply,
        SHOWN,
    )


def _prose_issues(reply: str, covered: list[tuple[int, int]]) -> list[ParseIssue]:
    """Runs of text outside every bracket group that are more than list punctuation."""
    issues = []
    pos = 0
    for start, end in [*sorted(covered), (len(reply), len(reply))]:
        chunk = reply[pos:start]
        text = chunk.strip(" \t\r\n,[]()`:")
        # Punctuation between lists and code-fence language tags are formatting, not prose.
        if re.search(r"[A-Za-z0-9]", text) and text.lower() not in ("json", "python"):
            issues.append(
                ParseIssue(
                    kind="prose",
                    message=f"text outside the action lists: {text[:60]!r}",
                    span=(pos, start),
                    text=text,
                )
            )
        pos = max(pos, end)
    return issues


def parse_actions(
    reply: str,
    codec: ActionCodec,
    max_actions: int | None = None,
    plan_skills: int | None = None,
) -> ParseResult:
    """Every valid 7-int action in ``reply``, in order, and a report of everything else;
    ``codec`` gives each value's range (the library's or the env's codec), and ``plan_skills``
    (the plan's length, when known) adds a warning for a different count."""
    grammar = ActionGrammar.for_actions(codec.upper)
    reply = reply if isinstance(reply, str) else str(reply)
    refused = too_long(reply)
    if refused is not None:
        return ParseResult(reply=reply, actions=(), issues=(refused,))
    actions: list[DiscreteAction] = []
    issues: list[ParseIssue] = []
    covered: list[tuple[int, int]] = []

    for m in _INNER.finditer(reply):
        span = (m.start(), m.end())
        covered.append(span)
        text = m.group(0)
        verb_start = _label_before(reply, m.start())
        if verb_start is not None:
            # ``Grasp[cup]``: a skill label, not an action list.
            verb = reply[verb_start : m.start()].rstrip()
            covered.append((verb_start, m.start()))
            issues.append(
                ParseIssue(
                    kind="skill_label",
                    message=f"skill label {shorten(verb + text)!r} in the reply "
                    "(the model should output actions only)",
                    span=(verb_start, m.end()),
                    text=verb + text,
                )
            )
            continue
        read = grammar.read(text, quote=shorten(text), offset=m.start())
        if isinstance(read, tuple):
            actions.append(read)  # type: ignore[arg-type]
        else:
            issues.append(ParseIssue(kind=read.kind, message=read.message, span=span, text=text))

    # A '[' never closed: typically a reply cut off by the token limit.
    unmatched: list[int] = []
    for i, ch in enumerate(reply):
        if ch == "[":
            unmatched.append(i)
        elif ch == "]" and unmatched:
            unmatched.pop()
    if unmatched:
        start = unmatched[-1]
        tail = reply[start:]
        if "]" in tail:  # only an outer list is open; every action in it was complete
            message, span = "the outer list is not closed (reply cut off?)", (len(reply), len(reply))
        else:
            message, span = f"unclosed '[' (reply cut off?): {tail[:60]!r}", (start, len(reply))
            covered.append(span)
        issues.append(ParseIssue(kind="unclosed_list", message=message, span=span, text=reply[span[0] :]))

    if not actions and not any(i.kind in ("wrong_arity", "not_integer", "out_of_range") for i in issues):
        issues.append(
            ParseIssue.of_reply("no_list", f"no {grammar.field_list()} list in the reply", reply, 200)
        )
    if max_actions is not None and len(actions) > max_actions:
        extra = actions[max_actions:]
        actions = actions[:max_actions]
        issues.append(
            ParseIssue.of_reply(
                "too_many",
                f"{len(actions) + len(extra)} actions, at most {max_actions} allowed; "
                f"dropped the last {len(extra)}",
                reply,
            )
        )
    issues.extend(_prose_issues(reply, covered))
    issues.sort(key=lambda i: i.span[0])
    return ParseResult(reply=reply, actions=tuple(actions), issues=tuple(issues)).against_plan(plan_skills)
