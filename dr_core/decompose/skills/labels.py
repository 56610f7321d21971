"""Skill labels: the grammar ``Verb[obj]`` / ``Verb[obj1, obj2]`` over a verb vocabulary.

The vocabulary is data (``verbs.toml`` beside this file, or a user's own file); this module only
knows the grammar.
"""

from __future__ import annotations

import difflib
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

from dr_core.exceptions import SkillLabelError
from dr_core.tomlio import read_toml

DEFAULT_VOCABULARY_PATH = Path(__file__).with_name("verbs.toml")

# Object names are identifiers as the scene names them (red_block, drawer_handle, peg-2).
_OBJECT_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")
_VERB_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass(frozen=True, kw_only=True)
class VerbSpec:
    """One verb of the vocabulary and the rules the post-processing applies to it."""

    name: str
    arity: tuple[int, ...]
    relational: bool = False
    carries: bool = False
    gripper: str | None = None  # "close" or "open": the transition that forces this verb
    description: str = ""

    def __post_init__(self) -> None:
        if not _VERB_RE.match(self.name):
            raise SkillLabelError(f"verb name {self.name!r} must be an identifier like 'Grasp'")
        if not self.arity or any(a not in (1, 2) for a in self.arity):
            raise SkillLabelError(
                f"verb {self.name!r}: arity must be a non-empty subset of [1, 2], got {self.arity}"
            )
        if self.gripper not in (None, "close", "open"):
            raise SkillLabelError(
                f"verb {self.name!r}: gripper must be 'close' or 'open', got {self.gripper!r}"
            )

    @property
    def arity_text(self) -> str:
        return " or ".join(f"{self.name}[obj]" if a == 1 else f"{self.name}[obj1, obj2]" for a in self.arity)


class Vocabulary:
    """The verb vocabulary V. Lookups are exact; the lower-case index only makes the error for
    ``grasp`` suggest ``Grasp``."""

    def __init__(self, verbs: Iterable[VerbSpec]):
        self._verbs: dict[str, VerbSpec] = {}
        for v in verbs:
            if v.name in self._verbs:
                raise SkillLabelError(f"verb {v.name!r} is defined twice in the vocabulary")
            self._verbs[v.name] = v
        if not self._verbs:
            raise SkillLabelError("the verb vocabulary is empty")
        self._by_lower = {name.lower(): name for name in self._verbs}
        self._grip = {v.gripper: v.name for v in self._verbs.values() if v.gripper}
        missing = {"close", "open"} - set(self._grip)
        if missing:
            raise SkillLabelError(
                "the vocabulary needs one verb with gripper = 'close' (Grasp) and one with "
                f"gripper = 'open' (Release); missing: {sorted(missing)}"
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Vocabulary:
        verbs = data.get("verbs")
        if not isinstance(verbs, Mapping):
            raise SkillLabelError("a vocabulary file needs a [verbs.<Name>] table per verb")
        specs = []
        for name, spec in verbs.items():
            unknown = set(spec) - {"arity", "relational", "carries", "gripper", "description"}
            if unknown:
                raise SkillLabelError(
                    f"verb {name!r}: unknown keys {sorted(unknown)}; valid keys are arity, "
                    "relational, carries, gripper, description"
                )
            specs.append(
                VerbSpec(
                    name=name,
                    arity=tuple(spec.get("arity", (1,))),
                    relational=bool(spec.get("relational", False)),
                    carries=bool(spec.get("carries", False)),
                    gripper=spec.get("gripper"),
                    description=str(spec.get("description", "")),
                )
            )
        return cls(specs)

    @classmethod
    def from_toml(cls, path: str | Path) -> Vocabulary:
        return cls.from_mapping(read_toml(path, "vocabulary", SkillLabelError))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._verbs)

    @property
    def grasp_verb(self) -> str:
        return self._grip["close"]

    @property
    def release_verb(self) -> str:
        return self._grip["open"]

    def __contains__(self, name: object) -> bool:
        return name in self._verbs

    def __iter__(self):
        return iter(self._verbs.values())

    def __len__(self) -> int:
        return len(self._verbs)

    def __getitem__(self, name: str) -> VerbSpec:
        try:
            return self._verbs[name]
        except KeyError:
            raise SkillLabelError(self._unknown_message(name)) from None

    def _unknown_message(self, name: str) -> str:
        cased = self._by_lower.get(name.lower())
        close = [cased] if cased else difflib.get_close_matches(name, self.names, n=1, cutoff=0.6)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        if cased:
            hint += " Verbs are spelled exactly as in the vocabulary (letter case counts)."
        return f"unknown verb {name!r}.{hint} Valid verbs: {', '.join(self.names)}"

    def check(self, label: SkillLabel) -> None:
        """Raise if ``label`` uses a verb outside the vocabulary or a wrong number of objects."""
        spec = self[label.verb]
        if len(label.objects) not in spec.arity:
            raise SkillLabelError(
                f"{label.verb} takes {' or '.join(map(str, spec.arity))} object(s), got "
                f"{len(label.objects)} in {str(label)!r}; valid form: {spec.arity_text}"
            )


@lru_cache(maxsize=1)
def default_vocabulary() -> Vocabulary:
    """The vocabulary shipped with dr_core (``dr_core/decompose/skills/verbs.toml``)."""
    return Vocabulary.from_toml(DEFAULT_VOCABULARY_PATH)


@dataclass(frozen=True, kw_only=True)
class SkillLabel:
    """An atomic skill ``Verb[obj]`` or ``Verb[obj1, obj2]`` with its provenance.

    Provenance (``source``: an annotator name or ``"human"``; ``labeled_at``: unix time) is not
    part of equality: ``Grasp[cup]`` from the VLM equals ``Grasp[cup]`` typed by a person.
    """

    verb: str
    objects: tuple[str, ...]
    source: str = field(default="unknown", compare=False)
    labeled_at: float | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(self.objects))
        if not _VERB_RE.match(self.verb or ""):
            raise SkillLabelError(f"verb {self.verb!r} must be an identifier like 'Grasp'")
        if len(self.objects) not in (1, 2):
            raise SkillLabelError(
                f"a skill label names 1 or 2 objects, got {len(self.objects)}: "
                f"{self.verb}[{', '.join(self.objects)}]"
            )
        for obj in self.objects:
            _check_object(obj, f"{self.verb}[{', '.join(self.objects)}]")

    @classmethod
    def parse(
        cls,
        text: str,
        vocabulary: Vocabulary | None = None,
        *,
        source: str = "unknown",
        labeled_at: float | None = None,
    ) -> SkillLabel:
        """Parse ``Verb[obj]`` / ``Verb[obj1, obj2]``; the verb must be in the vocabulary.

        The verb must be spelled as in the vocabulary (``Grasp``, not ``grasp``): the
        constrained grammar only produces that spelling, so another one is reported, not
        silently corrected. Spaces are normalised. Every failure raises
        :class:`SkillLabelError` naming the problem and the valid form.
        """
        vocab = vocabulary or default_vocabulary()
        if not isinstance(text, str) or not text.strip():
            raise SkillLabelError("empty skill label; expected Verb[obj] or Verb[obj1, obj2]")
        s = text.strip()
        opens, closes = s.count("["), s.count("]")
        if opens != 1 or closes != 1 or not s.endswith("]") or s.index("[") > s.index("]"):
            raise SkillLabelError(
                f"bad brackets in {s!r}: expected exactly one '[' ... ']' at the end, "
                "as in Grasp[red_block] or Place[red_block, plate]"
            )
        verb_text, inner = s[:-1].split("[", 1)
        verb_text = verb_text.strip()
        if not verb_text:
            raise SkillLabelError(f"missing verb in {s!r}; valid verbs: {', '.join(vocab.names)}")
        spec = vocab[verb_text]
        objects = tuple(o.strip() for o in inner.split(","))
        for obj in objects:
            _check_object(obj, s)
        label = cls(verb=spec.name, objects=objects, source=source, labeled_at=labeled_at)
        vocab.check(label)
        return label

    def __str__(self) -> str:
        return f"{self.verb}[{', '.join(self.objects)}]"

    @property
    def movable(self) -> str:
        """The first object (the movable one for relational verbs)."""
        return self.objects[0]

    @property
    def target(self) -> str | None:
        return self.objects[1] if len(self.objects) == 2 else None

    def with_provenance(self, source: str, labeled_at: float | None = None) -> SkillLabel:
        return replace(self, source=source, labeled_at=time.time() if labeled_at is None else labeled_at)

    def to_dict(self) -> dict[str, Any]:
        return {"text": str(self), "source": self.source, "labeled_at": self.labeled_at}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], vocabulary: Vocabulary | None = None) -> SkillLabel:
        return cls.parse(
            d["text"],
            vocabulary,
            source=d.get("source", "unknown"),
            labeled_at=d.get("labeled_at"),
        )


def _check_object(obj: str, whole: str) -> None:
    if not obj:
        raise SkillLabelError(
            f"empty object name in {whole!r}; write Verb[obj] or Verb[obj1, obj2] with names from the scene"
        )
    if not _OBJECT_RE.match(obj):
        hint = " (use underscores instead of spaces)" if " " in obj else ""
        raise SkillLabelError(
            f"bad object name {obj!r} in {whole!r}{hint}; object names use letters, digits, '_', '-' and '.'"
        )


def as_label(item: SkillLabel | str, vocabulary: Vocabulary | None = None) -> SkillLabel:
    """Accept a SkillLabel or its text (the retrieval API takes either)."""
    return item if isinstance(item, SkillLabel) else SkillLabel.parse(item, vocabulary)


def format_plan(labels: Iterable[SkillLabel | str]) -> str:
    """``Reach[a], Grasp[a], ...``: the plan text used in prompts and the CLI."""
    return ", ".join(str(x) for x in labels)


def parse_plan(text: str, vocabulary: Vocabulary | None = None) -> list[SkillLabel]:
    """Parse a plan written as labels separated by commas, ``->``, ``;`` or new lines."""
    labels: list[SkillLabel] = []
    for i, chunk in enumerate(_split_plan(text)):
        try:
            labels.append(SkillLabel.parse(chunk, vocabulary))
        except SkillLabelError as e:
            raise SkillLabelError(f"plan step {i + 1}: {e}") from None
    return labels


def _split_plan(text: str) -> list[str]:
    # Commas also separate the two objects inside brackets, so split only at depth 0.
    parts, depth, cur = [], 0, []
    s = text.replace("->", "\n").replace("→", "\n")
    for ch in s:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if depth == 0 and ch in ",;\n":
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]
