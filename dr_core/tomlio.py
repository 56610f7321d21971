"""Reading the project's TOML files (configs, the verb vocabulary, task sets) with one kind of
error: what file, and what is wrong with it (missing, unreadable, too big, or malformed)."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path
from typing import Any

from dr_core.exceptions import DRError

# The project's TOML files are a few kB; a bigger one is not one of them (and tomllib holds
# all of it in memory at once).
MAX_TOML_BYTES = 1024**2
# tomllib checks every prefix of a dotted key or table name against each other: quadratic in
# its parts (20,000 parts take seconds, a megabyte of them hours). No key here has more than a
# few, so a line with more dots than this is refused before parsing.
MAX_DOTS_PER_LINE = 64


def read_toml(path: str | Path, what: str, error: type[DRError]) -> dict[str, Any]:
    """The parsed file; a missing, unreadable, oversized or invalid one raises ``error`` naming
    ``what``, the path and the problem."""
    try:
        path = Path(path)
        with path.open("rb") as f:
            raw = f.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise error(f"{what} file not found: {path}") from None
    except IsADirectoryError:
        raise error(f"the {what} path {path} is a folder; give a TOML file") from None
    except (OSError, ValueError) as e:  # ValueError: a path with a NUL byte
        raise error(f"cannot read the {what} file {path}: {getattr(e, 'strerror', None) or e}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise error(
            f"{what} file {path} is over {MAX_TOML_BYTES // 1024**2} MiB; the parser reads at most "
            f"{MAX_TOML_BYTES:,} bytes (a {what} file is a few kB)"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{what} file {path} is not UTF-8 text (byte {e.start}): not valid TOML") from None
    for number, line in enumerate(text.splitlines(), start=1):
        dots = line.count(".")
        if dots > MAX_DOTS_PER_LINE:
            raise error(
                f"{what} file {path} line {number} has {dots:,} '.' characters; a line here has at "
                f"most {MAX_DOTS_PER_LINE} (a key or table name of that many dotted parts is not one of ours)"
            )
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{what} file {path} is not valid TOML: {e}") from None
    except RecursionError:
        raise error(
            f"{what} file {path} nests arrays or inline tables too deeply to read; "
            f"a {what} file needs a few levels at most"
        ) from None
    except ValueError as e:
        # tomllib converts decimal integers with int(), which refuses more digits than this.
        if "integer string conversion" in str(e):
            raise error(
                f"{what} file {path} has an integer of more than {sys.get_int_max_str_digits()} digits; "
                "the values in a TOML file here are small numbers"
            ) from None
        raise error(f"{what} file {path} is not valid TOML: {e}") from None
