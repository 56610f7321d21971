"""Reply parsing time on runs of whitespace: linear in the reply's length, and capped.

    python benchmarks/bench_reply_parser.py [--repeat 3] [--reference]

Times ``parse_relative`` and ``parse_actions`` on replies of 1k, 4k, 16k and 64k spaces
(alone, after a label, and inside a list), then on a 1 MB reply (refused unread by the size
cap). ``--reference`` also times the line grammar as the single regular expression it once was
(cubic in a run of blanks) on 250 to 1,000 spaces, for comparison.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PLAN = ("Reach[red_block]", "Grasp[red_block]")
_REFERENCE = re.compile(
    r"(?m)^[ \t]*(?P<label>[^:\n\[]+(?:\[[^\]\n]*\])?)[ \t]*:[ \t]*(?P<list>\[[^\[\]\n]*\]?)"
)


def shapes(n: int) -> dict[str, str]:
    blank = " " * n
    return {
        "spaces": blank,
        "label+spaces": "Reach[red_block]" + blank,
        "in a list": "Reach[red_block]: [" + blank + "0, 0, 1, 0, 36, 18, 1]",
    }


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--reference", action="store_true", help="also time the old single regex (slow)")
    args = p.parse_args()

    from dr_core.actions import ActionCodec
    from dr_core.recompose.prompting import parse_actions
    from dr_core.recompose.prompting.parser import MAX_REPLY_CHARS
    from dr_core.recompose.prompting.relative import parse_relative

    codec = ActionCodec.rlbench()
    print(f"size cap: {MAX_REPLY_CHARS:,} characters; best of {args.repeat} runs")
    print(f"{'reply':>22s} {'chars':>9s} {'parse_relative':>15s} {'parse_actions':>14s}  result")
    sizes = [1_000, 4_000, 16_000, 64_000]
    for name in shapes(1):
        for n in sizes:
            reply = shapes(n)[name]
            rel = best(lambda reply=reply: parse_relative(reply, PLAN, codec), args.repeat)
            act = best(lambda reply=reply: parse_actions(reply, codec), args.repeat)
            kinds = ",".join(i.kind for i in parse_relative(reply, PLAN, codec).issues)
            print(f"{name:>22s} {len(reply):9,d} {rel * 1000:12.2f} ms {act * 1000:11.2f} ms  {kinds}")
    reply = " " * 1_048_576
    rel = best(lambda: parse_relative(reply, PLAN, codec), args.repeat)
    act = best(lambda: parse_actions(reply, codec), args.repeat)
    message = parse_relative(reply, PLAN, codec).issues[0].message
    name = "1 MB of spaces"
    print(f"{name:>22s} {len(reply):9,d} {rel * 1000:12.2f} ms {act * 1000:11.2f} ms  {message[:64]}")

    if args.reference:
        print("\nthe old single regex on a line of spaces (cubic):")
        for n in (250, 500, 1_000):
            t = best(lambda n=n: list(_REFERENCE.finditer(" " * n)), 1)
            print(f"{n:>9,d} spaces {t:9.3f} s")


if __name__ == "__main__":
    main()
