"""Seeded mutations of a valid config TOML (shared by the tests and benchmarks/bench_config_fuzz.py).

Each mutation starts from the default config's TOML and applies a few edits an attacker, a
typo or a broken generator could make: a value swapped for a hostile one (booleans, huge or
hex integers, infinities, text, deep arrays and inline tables), a key made a deep dotted key,
a line duplicated or dropped, a table header added, characters or bytes inserted, deleted or
flipped. The same seed gives the same file.
"""

from __future__ import annotations

import random

from dr_core.config import DRConfig

BASE = DRConfig().to_toml()


def _deep(rng: random.Random) -> str:
    depth = rng.choice([5, 50, 300, 1000, 3000])
    if rng.random() < 0.5:
        return "[" * depth + "1" + "]" * depth
    return "{a = " * depth + "1" + "}" * depth


def _hostile_value(rng: random.Random) -> str:
    digits = rng.choice([20, 400, 4300, 4301, 6000])
    choices = [
        "true",
        "false",
        str(2**63 - 1),
        str(-(2**63)),
        "1" * digits,
        "-" + "9" * digits,
        "0x" + "f" * digits,
        "0o" + "7" * digits,
        "0b" + "1" * digits,
        "1" * digits + ".5",
        "1e400",
        "-1e400",
        "inf",
        "-inf",
        "+inf",
        "nan",
        "-nan",
        "-0.0",
        "1e-320",
        "-1",
        "1000001",
        "2.5",
        '"text"',
        "'0.5'",
        '""',
        '"' + "x" * digits + '"',
        "[]",
        "[1, 2]",
        "[1, 2, 3]",
        "[true, false, true]",
        "[0.1, inf, 0.2]",
        "[[1, 2, 3]]",
        "{}",
        "{x = 1}",
        "1979-05-27T07:32:00Z",
        "07:32:00",
        "1979-05-27",
        _deep(rng),
    ]
    return rng.choice(choices)


def _lines(text: str) -> list[str]:
    return text.splitlines()


def _mutate_once(rng: random.Random, text: str) -> str:
    lines = _lines(text)
    kind = rng.randrange(9)
    value_lines = [i for i, line in enumerate(lines) if " = " in line]
    if kind <= 2 and value_lines:  # a hostile value (the most common edit)
        i = rng.choice(value_lines)
        key = lines[i].split(" = ", 1)[0]
        lines[i] = f"{key} = {_hostile_value(rng)}"
    elif kind == 3 and value_lines:  # a deep dotted key
        i = rng.choice(value_lines)
        key, value = lines[i].split(" = ", 1)
        lines[i] = key + ".b" * rng.choice([1, 10, 2000, 20000]) + " = " + value
    elif kind == 4 and lines:  # a duplicated, dropped or swapped line
        i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
        op = rng.randrange(3)
        if op == 0:
            lines.insert(j, lines[i])
        elif op == 1:
            del lines[i]
        else:
            lines[i], lines[j] = lines[j], lines[i]
    elif kind == 5:  # a table header
        header = rng.choice(
            ["[retrieval]", "[codec]", "[x]", "[retrieval.alpha]", "[[retrieval]]", "[codec.a.b]", "[]"]
        )
        lines.insert(rng.randrange(len(lines) + 1), header)
    elif kind == 6:  # a key that is not a field, or a whole section as a value
        extra = rng.choice(["alfa = 0.5", "retrieval = 3", "codec = []", '"" = 1', "k_sim.k_cov = 1"])
        lines.insert(rng.randrange(len(lines) + 1), extra)
    else:  # characters inserted or deleted
        text = "\n".join(lines)
        pos = rng.randrange(len(text) + 1)
        if kind == 7:
            junk = rng.choice(["=", "[", "]", "{", '"', "'", "\\", ".", ",", "#", "\n", "\x00", "é", " "])
            return text[:pos] + junk * rng.choice([1, 1, 2, 50]) + text[pos:]
        return text[:pos] + text[pos + rng.randrange(1, 20) :]
    return "\n".join(lines) + "\n"


def mutated_toml(seed: int) -> bytes:
    """One mutated config file's bytes (1 to 4 edits; now and then a flipped byte)."""
    rng = random.Random(seed)
    text = BASE
    for _ in range(rng.randint(1, 4)):
        text = _mutate_once(rng, text)
    data = bytearray(text.encode("utf-8"))
    if data and rng.random() < 0.1:  # a flipped byte: perhaps no longer UTF-8
        data[rng.randrange(len(data))] = rng.randrange(256)
    return bytes(data)
