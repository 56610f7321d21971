"""Fuzzed config files against ``DRConfig.from_toml``: how many raise anything but ConfigError.

    python benchmarks/bench_config_fuzz.py [--files 1000] [--seed 0] [--limit-s 10]

Writes ``--files`` mutated TOML files (tests/security/toml_mutations.py, seeded: the same seed
gives the same files) to a temporary folder, loads each, and prints how many loaded, how many
were refused with a ConfigError, and how many raised anything else or took longer than
``--limit-s`` (the target is 0 for both), with the exception types and the first seeds of each.
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--files", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0, help="seed of the first file; file i uses seed + i")
    p.add_argument("--limit-s", type=int, default=10, help="seconds one file may take to load")
    args = p.parse_args()

    from dr_core.config import DRConfig
    from dr_core.exceptions import ConfigError
    from tests.security.toml_mutations import mutated_toml

    folder = Path(tempfile.mkdtemp(prefix="dr-config-fuzz-"))
    loaded = refused = 0
    others: Counter[str] = Counter()
    seeds: dict[str, list[int]] = defaultdict(list)
    longest = ""
    multiline = 0

    class Overtime(BaseException):
        pass

    def overtime(*_):
        raise Overtime

    signal.signal(signal.SIGALRM, overtime)
    start = time.perf_counter()
    for i in range(args.files):
        seed = args.seed + i
        path = folder / f"config{seed:05d}.toml"
        path.write_bytes(mutated_toml(seed))
        signal.alarm(args.limit_s)
        try:
            DRConfig.from_toml(path)
            loaded += 1
        except ConfigError as e:
            refused += 1
            multiline += "\n" in str(e)
            if len(str(e)) > len(longest):
                longest = str(e)
        except Overtime:
            others[f"over {args.limit_s} s"] += 1
            seeds[f"over {args.limit_s} s"].append(seed)
        except BaseException as e:  # noqa: BLE001 - counting exactly what escapes
            name = type(e).__name__
            others[name] += 1
            seeds[name].append(seed)
        finally:
            signal.alarm(0)
    dt = time.perf_counter() - start
    print(f"{args.files} fuzzed config files (seeds {args.seed}..{args.seed + args.files - 1}) in {dt:.1f} s")
    print(f"  loaded:                    {loaded}")
    print(f"  refused with ConfigError:  {refused}")
    print(f"  anything else:             {sum(others.values())}  (target 0)")
    for name, n in others.most_common():
        print(f"    {name}: {n} (seeds {', '.join(map(str, seeds[name][:8]))}{', ...' if n > 8 else ''})")
    print(f"  ConfigError messages of more than one line: {multiline}; longest: {len(longest)} characters")


if __name__ == "__main__":
    main()
