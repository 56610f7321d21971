"""The dashboard's file route against the path and database tricks (loopback only, bounded).

    python benchmarks/bench_file_serving.py [--gets 1500] [--trials 8] [--saves 20] [--max-s 900]

Three measurements, each against a real dashboard process (tests/security/_dashboard.py: the
real file guard and an edit endpoint that saves through the library store):

- ``..`` trick: ``images/evil/S/../kf000_front.png`` with ``S`` a symlink to a folder inside a
  demo's folder (so ``S/..`` is that demo's folder on disk, while a textual normalisation gives
  ``images/evil``), with an unlisted secret at ``images/evil/kf000_front.png``. Prints the
  status and whether the secret came back.
- symlink swap: another process replaces a known image by a symlink to a secret and back, as
  fast as it can, while ``--gets`` GETs ask for the image. Prints how many served the secret.
- hard link to the database: a known image path made a hard link to ``library.db`` and
  requested once; then the dashboard saves ``--saves`` times while two ``dr`` processes open,
  save and close the library. Per trial: the GET's status, saves acknowledged, refused, and
  acknowledged saves missing from the database afterwards.

Expected with the checked open (ui.files): 0 secrets, 0 leaks, 404 and 0 lost saves.
"""

from __future__ import annotations

import argparse
import http.client
import os
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import quote

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

ENV = {**os.environ, "PYTHONPATH": str(REPO), "GRADIO_ANALYTICS_ENABLED": "False"}
SECRET = b"SECRET-not-an-image-" * 8
SQLITE_MAGIC = b"SQLite format 3\x00"
FLIPPER = """
import os, sys
target, secret, original = sys.argv[1:4]
data = open(original, "rb").read()
print("flipping", flush=True)
while True:
    os.symlink(secret, target + ".link")
    os.replace(target + ".link", target)
    with open(target + ".copy", "wb") as f:
        f.write(data)
    os.replace(target + ".copy", target)
"""
DR_EDITS = """
import sys
from dr_core.data.store import LibraryStore
for i in range(int(sys.argv[3])):
    s = LibraryStore.open(sys.argv[1])
    s.mark_reviewed("pick-0000", source=f"{sys.argv[2]}-{i}")
    s.close()
"""


def fetch(port: int, path: str) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    conn.request("GET", "/gradio_api/file=" + quote(path, safe="/."))  # sent as is: no normalising
    try:
        resp = conn.getresponse()
        try:
            out = resp.status, resp.read()
        except http.client.IncompleteRead as e:  # a body that does not match its Content-Length
            out = -1, e.partial
    except (http.client.HTTPException, ConnectionError) as e:
        out = -1, repr(e).encode()
    finally:
        conn.close()
    return out


class Dashboard:
    """``tests/security/_dashboard.py`` serving ``lib`` in its own process."""

    def __init__(self, lib: Path):
        from tests.security.conftest import free_port

        self.port = free_port()
        self.proc = subprocess.Popen(
            [sys.executable, str(REPO / "tests" / "security" / "_dashboard.py"), str(lib), str(self.port)],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=ENV,
            cwd=REPO,
        )
        if self.proc.stdout.readline().strip() != "READY":
            raise SystemExit("the dashboard process did not start")

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()


def dotdot(work: Path) -> str:
    from tests.security.conftest import make_library

    lib = make_library(work / "dotdot" / "lib")
    images = lib / "images"
    (images / "evil").mkdir()
    (images / "evil" / "kf000_front.png").write_bytes(SECRET)
    (images / "pick-0000" / "sub").mkdir()
    (images / "evil" / "S").symlink_to(images / "pick-0000" / "sub")
    dash = Dashboard(lib)
    try:
        status, body = fetch(dash.port, f"{images}/evil/S/../kf000_front.png")
    finally:
        dash.close()
    return f"'..' trick: HTTP {status}, secret served: {SECRET in body}"


def swap_race(work: Path, gets: int) -> str:
    from tests.security.conftest import make_library

    lib = make_library(work / "swap" / "lib")
    image = lib / "images" / "pick-0000" / "kf001_front.png"
    original, secret = work / "swap" / "original.png", work / "swap" / "secret.txt"
    original.write_bytes(image.read_bytes())
    secret.write_bytes(SECRET)
    dash = Dashboard(lib)
    flipper = subprocess.Popen(
        [sys.executable, "-c", FLIPPER, str(image), str(secret), str(original)], stdout=subprocess.PIPE
    )
    try:
        flipper.stdout.readline()
        start = time.perf_counter()
        results = [fetch(dash.port, str(image)) for _ in range(gets)]
        wall = time.perf_counter() - start
    finally:
        flipper.kill()
        flipper.wait()
        dash.close()
    leaked = sum(SECRET[:20] in body for _, body in results)
    ok = sum(status == 200 and body == original.read_bytes() for status, body in results)
    refused = sum(status == 404 for status, _ in results)
    broken = sum(status == -1 for status, _ in results)  # a body not matching its Content-Length
    return (
        f"symlink swap: {gets} GETs in {wall:.1f} s: leaked {leaked}, image {ok}, refused {refused}, "
        f"broken responses {broken}"
    )


def hard_link_trial(work: Path, k: int, saves: int) -> tuple[int, int, int, int]:
    """(GET status, acknowledged, refused, acknowledged but lost) for one trial."""
    from gradio_client import Client

    from tests.security.conftest import make_library

    lib = make_library(work / f"link-{k}" / "lib")
    dash = Dashboard(lib)
    try:
        client = Client(f"http://127.0.0.1:{dash.port}/", verbose=False)
        client.predict("before", api_name="/edit")  # the WAL exists
        image = lib / "images" / "pick-0000" / "kf000_front.png"
        image.unlink()
        os.link(lib / "library.db", image)
        status, _ = fetch(dash.port, str(image))
        acked: list[str] = []
        refused = [0]

        def dashboard_saves() -> None:
            for i in range(saves):
                try:
                    client.predict(f"dash-{i}", api_name="/edit")
                    acked.append(f"dash-{i}")
                except Exception:
                    refused[0] += 1

        threads = [threading.Thread(target=dashboard_saves)]
        others = [
            subprocess.Popen([sys.executable, "-c", DR_EDITS, str(lib), f"dr{j}", "5"], env=ENV, cwd=REPO)
            for j in range(2)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        for p in others:
            p.wait(300)
    finally:
        dash.close()
    with sqlite3.connect(lib / "library.db") as c:
        stored = {r[0] for r in c.execute("SELECT source FROM label_history")}
    return status, len(acked), refused[0], len(set(acked) - stored)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gets", type=int, default=1500, help="GETs during the symlink swap")
    p.add_argument("--trials", type=int, default=8, help="hard-link trials")
    p.add_argument("--saves", type=int, default=20, help="dashboard saves per hard-link trial")
    p.add_argument("--max-s", type=float, default=900, help="start no hard-link trial after this many s")
    args = p.parse_args()
    start = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="dr-serve-"))
    print(dotdot(work), flush=True)
    print(swap_race(work, args.gets), flush=True)
    lost_trials = lost_total = trials = 0
    for k in range(args.trials):
        if time.perf_counter() - start > args.max_s:
            print(f"--max-s {args.max_s:.0f} reached: {trials} of {args.trials} hard-link trials run")
            break
        trials += 1
        status, acked, refused, lost = hard_link_trial(work, k, args.saves)
        lost_trials += lost > 0
        lost_total += lost
        print(
            f"hard link trial {k}: GET {status}, saves acknowledged {acked}, refused {refused}, lost {lost}"
        )
    print(
        f"hard link to library.db: acknowledged saves lost in {lost_trials} of {trials} trials "
        f"({lost_total} in all); wall {time.perf_counter() - start:.0f} s"
    )


if __name__ == "__main__":
    main()
