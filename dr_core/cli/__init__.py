"""The ``dr`` command line (also ``python -m dr_core``).

Each subcommand lives in its own module with ``register(subparsers)``; the module declares
``add_parser(...)`` with ``set_defaults(func=run)`` where ``run(args) -> int``. To add one,
write the module and list it in ``_SUBCOMMANDS``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dr_core.exceptions import DRError

_SUBCOMMANDS = [
    "dr_core.cli.build_library",
    "dr_core.cli.evaluate",
    "dr_core.cli.import_rlbench",
    "dr_core.cli.labels",
    "dr_core.cli.lerobot",
    "dr_core.cli.retrieve",
    "dr_core.cli.rollout",
    "dr_core.cli.train_embedded",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dr",
        description="Decompose & Recompose: skill libraries, dual-library retrieval and "
        "skill-augmented in-context learning for robot manipulation.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in _SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except DRError as e:
        # Errors we raise on purpose already say what is wrong and what is valid.
        print(f"dr {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dr {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head or less that closed early
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
