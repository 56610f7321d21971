"""The action text: the fields of an action list, their ranges, and one reader for both.

Two list grammars are written by the LLM and checked here:

- an absolute action ``[ix, iy, iz, iroll, ipitch, iyaw, gripper]``, every value a bin in
  ``0..upper`` (:attr:`dr_core.actions.ActionCodec.upper`);
- a relative step ``[dx, dy, dz, iroll, ipitch, iyaw, gripper]`` (the ``relative`` prompt
  style, :mod:`dr_core.recompose.prompting.relative`): the position is a signed voxel offset within
  ``-upper..upper``, the rest are bins as in an absolute action.

The ranges always come from the codec in use (the library's, the env's or the config's): there
is no default grid here. The reply parser, the relative style, the grammar constraints, the
codec and the robot panel read and check action lists with :class:`ActionGrammar`, so a value is
valid, and an error reads, the same wherever an action is written.

It imports only :mod:`dr_core.exceptions`, so every floor above may use it.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

from dr_core.exceptions import ConfigError

ACTION_FIELDS = ("ix", "iy", "iz", "iroll", "ipitch", "iyaw", "gripper")
STEP_FIELDS = ("dx", "dy", "dz", "iroll", "ipitch", "iyaw", "gripper")

# A bin index or an offset has at most a few digits; a longer number is no valid value, and is
# not converted (int() of thousands of digits is slow, and refused past 4300 digits).
MAX_DIGITS = 9
SHOWN = 80  # characters of reply text quoted in a message

# Python's \d and int() also take other scripts' digits ('٣' is 3); a bin is written in 0-9.
_INT = re.compile(r"[+-]?[0-9]+", re.ASCII)


def shorten(text: str, n: int = SHOWN) -> str:
    """``text`` cut to a length a message can quote."""
    return text if len(text) <= n else text[: n - 3] + "..."


def non_ascii_digit(text: str, offset: int = 0) -> str | None:
    """A note naming the first digit of another script in ``text`` and its position in the reply
    (``text`` starts at character ``offset``), or None when every digit is 0-9."""
    for k, ch in enumerate(text):
        if ch.isdecimal() and not ch.isascii():
            name = unicodedata.name(ch, "a digit")
            return f"{ch!r} (U+{ord(ch):04X} {name}) at character {offset + k} is not one of the digits 0-9"
    return None


def check_upper(upper: Sequence[int], error: type[Exception] = ConfigError) -> tuple[int, ...]:
    """``upper`` (a codec's largest value per field) as 7 ints, else ``error`` saying what it
    must be (each layer raises its own error type with the same message)."""
    u = tuple(int(x) for x in upper)
    if len(u) != len(ACTION_FIELDS) or any(x < 0 for x in u):
        raise error(f"upper must be {len(ACTION_FIELDS)} non-negative ints (ActionCodec.upper), got {u}")
    return u


def action_bounds(upper: Sequence[int]) -> tuple[tuple[int, int], ...]:
    """Valid range of each of an absolute action's 7 ints: ``0..upper``."""
    return tuple((0, hi) for hi in check_upper(upper))


def step_bounds(upper: Sequence[int]) -> tuple[tuple[int, int], ...]:
    """Valid range of each of a relative step's 7 ints: the position's offsets in
    ``-upper..upper`` (V-1 voxels either way), then the absolute bins."""
    u = check_upper(upper)
    return tuple((-hi, hi) for hi in u[:3]) + tuple((0, hi) for hi in u[3:])


@dataclass(frozen=True)
class LongNumber:
    """An ASCII integer written with more than :data:`MAX_DIGITS` digits: never a valid value,
    so it is kept as written rather than converted."""

    text: str

    def __str__(self) -> str:
        return shorten(self.text)


def scan_ints(text: str) -> tuple[int | LongNumber | str, ...]:
    """The values of one ``[a, b, ...]`` list (``text`` holds its brackets): each an int when it
    is an ASCII integer of at most :data:`MAX_DIGITS` digits, a :class:`LongNumber` when it has
    more, else the item as written (stripped). ``[]`` and ``[ ]`` have no values."""
    inner = text[1:-1]
    if not inner.strip():
        return ()
    out: list[int | LongNumber | str] = []
    for item in (x.strip() for x in inner.split(",")):
        if not _INT.fullmatch(item):
            out.append(item)
        elif len(item.lstrip("+-")) > MAX_DIGITS:
            out.append(LongNumber(item))
        else:
            out.append(int(item))
    return tuple(out)


@dataclass(frozen=True)
class FieldProblem:
    """One value of a list that is not valid for its field."""

    index: int
    field: str
    kind: str  # "not_integer" or "out_of_range"
    value: object  # the int, or the item as written (a LongNumber, a string, a JSON value)
    lo: int
    hi: int

    @property
    def message(self) -> str:
        """``ix=100 is out of range 0..99`` or ``ix must be an integer, got 'a'``."""
        if self.kind == "not_integer":
            return f"{self.field} must be an integer, got {self.value!r}"
        return f"{self.field}={self.value} is out of range {self.lo}..{self.hi}"

    @property
    def brief(self) -> str:
        """``ix=100 (valid 0..99)``: one of the fields a reply-parser message lists."""
        return f"{self.field}={self.value} (valid {self.lo}..{self.hi})"


@dataclass(frozen=True)
class ListIssue:
    """Why a list is not a valid action: an issue kind of the reply parser (``wrong_arity``,
    ``not_integer`` or ``out_of_range``) and a message that names the fields and their ranges."""

    kind: str
    message: str
    problems: tuple[FieldProblem, ...] = ()


@dataclass(frozen=True)
class ActionGrammar:
    """One action list's grammar: its fields in order and each field's valid range.

    ``long_number`` is the issue kind of a number past :data:`MAX_DIGITS` digits. An absolute
    action reports it with the other out-of-range bins; a relative step's rule is "an integer
    of at most MAX_DIGITS digits", so there it is ``not_integer``.
    """

    fields: tuple[str, ...]
    bounds: tuple[tuple[int, int], ...]
    long_number: str = "out_of_range"

    def __post_init__(self) -> None:
        if len(self.fields) != len(self.bounds):
            raise ConfigError(f"{len(self.fields)} fields need as many bounds, got {len(self.bounds)}")
        if self.long_number not in ("out_of_range", "not_integer"):
            raise ConfigError(
                f"long_number must be 'out_of_range' or 'not_integer', got {self.long_number!r}"
            )

    @classmethod
    def for_actions(cls, upper: Sequence[int]) -> ActionGrammar:
        """The absolute action ``[ix, iy, iz, iroll, ipitch, iyaw, gripper]`` of a codec's
        ``upper``."""
        return _for_actions(check_upper(upper))

    @classmethod
    def for_steps(cls, upper: Sequence[int]) -> ActionGrammar:
        """The relative step ``[dx, dy, dz, iroll, ipitch, iyaw, gripper]`` of a codec's
        ``upper``."""
        return _for_steps(check_upper(upper))

    @property
    def arity(self) -> int:
        return len(self.fields)

    def field_list(self) -> str:
        """``[ix, iy, iz, iroll, ipitch, iyaw, gripper]``."""
        return f"[{', '.join(self.fields)}]"

    def problems(self, values: Sequence[object]) -> tuple[FieldProblem, ...]:
        """Every value of ``values`` (as many as :attr:`arity`) that is not valid for its field,
        in field order. An int (not a bool) is checked against its range; a
        :class:`LongNumber` is of kind :attr:`long_number`; anything else is not an integer."""
        if len(values) != self.arity:
            raise ValueError(f"{self.arity} values needed, got {len(values)}")
        out = []
        for k, (field, v, (lo, hi)) in enumerate(zip(self.fields, values, self.bounds, strict=True)):
            if isinstance(v, int) and not isinstance(v, bool):
                if not lo <= v <= hi:
                    out.append(FieldProblem(k, field, "out_of_range", v, lo, hi))
            elif isinstance(v, LongNumber):
                out.append(FieldProblem(k, field, self.long_number, v, lo, hi))
            else:
                out.append(FieldProblem(k, field, "not_integer", v, lo, hi))
        return tuple(out)

    def check(
        self, values: Sequence[object], quote: str, note: str | None = None
    ) -> tuple[int, ...] | ListIssue:
        """The ints of a valid list, else its issue. The message starts with ``quote`` (the
        list as the message shows it); ``note`` adds why an item is not an integer (a digit of
        another script: :func:`non_ascii_digit`)."""
        if len(values) != self.arity:
            return ListIssue(
                kind="wrong_arity",
                message=f"{quote} has {len(values)} value(s); an action has {self.arity} {self.field_list()}",
            )
        problems = self.problems(values)
        bad = tuple(p for p in problems if p.kind == "not_integer")
        extra = f" ({note})" if note else ""
        if bad:
            if self.long_number == "not_integer":
                rule = f"every value must be an integer of at most {MAX_DIGITS} digits"
            else:
                listed = shorten(", ".join(repr(p.value) for p in bad))
                rule = f"{listed} not an integer; every value must be an integer bin"
            return ListIssue(kind="not_integer", message=f"{quote}: {rule}{extra}", problems=bad)
        if problems:
            listed = "; ".join(p.brief for p in problems)
            return ListIssue(kind="out_of_range", message=f"{quote}: {listed}", problems=problems)
        return tuple(values)  # type: ignore[arg-type]

    def read(self, text: str, quote: str, offset: int = 0) -> tuple[int, ...] | ListIssue:
        """The ints of the ``[a, b, ...]`` list ``text`` (at character ``offset`` of the reply),
        else its issue (see :meth:`check`)."""
        values = scan_ints(text)
        note = None
        if any(isinstance(v, str) for v in values):
            note = non_ascii_digit(text, offset)
        return self.check(values, quote, note)


@lru_cache(maxsize=64)
def _for_actions(upper: tuple[int, ...]) -> ActionGrammar:
    return ActionGrammar(ACTION_FIELDS, action_bounds(upper))


@lru_cache(maxsize=64)
def _for_steps(upper: tuple[int, ...]) -> ActionGrammar:
    return ActionGrammar(STEP_FIELDS, step_bounds(upper), long_number="not_integer")
