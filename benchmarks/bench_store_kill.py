"""kill -9 during saves: every save a writer acknowledged is in the library afterwards.

    python benchmarks/bench_store_kill.py [--kills 100] [--min-s 0.05] [--max-s 0.6] [--seed 0]

Each round starts a writer process that saves label changes and reviews as fast as it can
(one SQLite transaction each, through LibraryStore) and prints every save once it returned;
the round kills it with SIGKILL at a random moment, reopens the library and checks that every
acknowledged save is in the label history, that the demo versions count every save, and that
``PRAGMA integrity_check`` passes. Prints saves, kills and edits lost (expected: 0).
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

WRITER = """
import sys
from dr_core.data.store import LibraryStore
store = LibraryStore.open(sys.argv[1])
ids = store.demo_ids()
tag = sys.argv[2]
labels = ["Reach[red_block]", "Grasp[red_block]"]
print("ready", flush=True)
n = 0
while True:
    demo = ids[n % len(ids)]
    source = f"{tag}-{n}"
    if n % 3 == 2:
        store.mark_reviewed(demo, source=source)
    else:
        now = store.get_demo(demo).skills[0]
        store.set_label(demo, 0, labels[1] if str(now) == labels[0] else labels[0], source=source)
    print(source, flush=True)  # only after the transaction returned
    n += 1
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=100)
    p.add_argument("--min-s", type=float, default=0.05, help="earliest kill after the writer is ready")
    p.add_argument("--max-s", type=float, default=0.6)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    from tests.security.conftest import make_library

    rng = random.Random(args.seed)
    lib = make_library(Path(tempfile.mkdtemp(prefix="dr-kill-")) / "lib", demos=3)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    acked: list[str] = []
    lost_total, start = 0, time.perf_counter()
    for k in range(args.kills):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(lib), f"r{k}"], stdout=subprocess.PIPE, text=True, env=env
        )
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(args.min_s, args.max_s))
        os.kill(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        acked += [line for line in out.split() if line]
        with sqlite3.connect(lib / "library.db") as c:
            ok = c.execute("PRAGMA integrity_check").fetchone()[0]
            stored = {r[0] for r in c.execute("SELECT source FROM label_history")}
            versions = sum(r[0] - 1 for r in c.execute("SELECT version FROM demos"))
        lost = [s for s in acked if s not in stored]
        lost_total = len(lost)
        if ok != "ok" or lost:
            print(f"round {k}: integrity {ok}, {len(lost)} acknowledged saves missing, e.g. {lost[:3]}")
        # A killed save may land without its acknowledgement, never the other way round.
        if versions < len(acked):
            print(f"round {k}: versions count {versions} saves, {len(acked)} were acknowledged")
    elapsed = time.perf_counter() - start
    print(f"library: {lib}")
    print(f"kill -9 rounds: {args.kills}, acknowledged saves: {len(acked)}, wall {elapsed:.1f} s")
    print(f"edits lost: {lost_total}")


if __name__ == "__main__":
    main()
