"""Embedded llama.cpp decoding on an idle machine against the same with two busy-looping
processes beside it, under the old settings and the new defaults, in one run.

    python benchmarks/bench_decode_under_load.py                      # ~3-6 minutes on 2 cores
    python benchmarks/bench_decode_under_load.py --configs old,new --tokens 128 --repeat 5

Configurations (each in a child process of its own: libgomp reads its wait policy when it loads):

- ``old``: libgomp's default wait (a waiting thread polls 300,000 times before it sleeps) and
  threads = all cores, as before the thread decision existed.
- ``free``: the default wait, one thread per free core, decided per round (the runtime's choice
  where the user sets a spin).
- ``passive-free``: passive wait, one thread per free core (``DR_LLM_THREADS=free``).
- ``new``: the defaults: passive wait, and so all cores.

Each repeat runs a round of every configuration idle, then one of each loaded (beside
``--busy`` child processes that busy-loop, bounded in time and killed after the round), so a
drifting background weighs on all of them alike. The model is the embedded SmolLM2 Q8_0 file
``make_llm("embedded")`` loads. A round decides the thread count afresh, evaluates a
``--prompt``-token prompt from scratch (prefill tokens/s), then decodes ``--tokens`` tokens
greedily, one pass a token (decode tokens/s); a phase stops at ``--max-s`` seconds and counts
what it did. Each figure is the median of the rounds; the ratio is loaded / idle of one
configuration, and the goal is the new defaults' decode ratio >= 0.5.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CONFIGS = {
    "old": "spin wait (libgomp default), all cores",
    "free": "spin wait (libgomp default), free cores",
    "passive-free": "passive wait, free cores",
    "new": "passive wait, all cores (the defaults)",
}
LIBGOMP_DEFAULT_SPIN = "300000"  # libgomp's spin count where no wait policy is set
BUSY_LOOP = (  # a CPU-bound neighbour that ends by itself after argv[1] seconds
    "import sys, time\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"
)
TEXT = (
    "instruction: stack the red block on the green block\n"
    'observation: {"green_block": [37, 26, 1], "red_block": [52, 38, 1]}\n'
    "(Reach[red_block], [52, 38, 15, 0, 36, 35, 1])\n(Grasp[red_block], [52, 38, 5, 71, 35, 35, 0])\n"
    "(Lift[red_block], [52, 38, 28, 71, 35, 35, 0])\n(Release[red_block], [37, 26, 10, 71, 36, 35, 1])\n\n"
)


def config_env(config: str, cores: int) -> dict[str, str]:
    """The child's environment: this one without OpenMP or thread settings, then the config's."""
    from dr_core.llm.threads import OPENMP_ENV, THREADS_ENV, child_env

    base = {k: v for k, v in os.environ.items() if k not in (*OPENMP_ENV, THREADS_ENV)}
    # An explicit spin count is a user's choice, so the runtime's passive default stays out.
    env = {**base, "GOMP_SPINCOUNT": LIBGOMP_DEFAULT_SPIN} if config in ("old", "free") else child_env(base)
    if config == "old":
        env[THREADS_ENV] = str(cores)
    elif config == "passive-free":
        env[THREADS_ENV] = "free"
    return env


# -- the child: one configuration, a round per request ------------------------------------------
def serve_rounds(tokens: int, prompt_len: int, max_s: float) -> None:
    """Load the model, then answer each ``round`` line on stdin with one JSON line of figures."""
    import numpy as np

    from dr_core.llm.embedded import make_embedded
    from dr_core.llm.threads import OPENMP_ENV, CoreLoad

    client = make_embedded(runtime="llama-cpp", prefix_cache=False)
    loaded = client.loaded()
    llm = loaded.llm
    ids = llm.tokenize(TEXT.encode() * (prompt_len // 60 + 2), add_bos=True, special=False)[:prompt_len]
    openmp = {k: os.environ.get(k) for k in OPENMP_ENV}

    def argmax() -> int:
        return int(np.argmax(np.ctypeslib.as_array(llm._ctx.get_logits_ith(-1), shape=(llm.n_vocab(),))))

    print(json.dumps({"ready": True, "openmp": openmp}), flush=True)
    for line in sys.stdin:
        if line.strip() != "round":
            break
        # A fresh load monitor: the decision sees the machine as it is now, not the other
        # configurations' rounds since this one's last.
        client.core_load = CoreLoad()
        with loaded.lock:
            choice = client.apply_threads()
            llm.reset()
            t0 = time.perf_counter()
            done = 0
            while done < len(ids) and time.perf_counter() - t0 < max_s:
                chunk = ids[done : done + llm.n_batch]
                llm.eval(chunk)
                done += len(chunk)
            prefill = done / (time.perf_counter() - t0)
            tok, n = argmax(), 0
            t0 = time.perf_counter()
            while n < tokens and time.perf_counter() - t0 < max_s:
                llm.eval([tok])
                tok, n = argmax(), n + 1
            decode = n / (time.perf_counter() - t0)
        short = n < tokens or done < len(ids)
        out = {"prefill": prefill, "decode": decode, "threads": choice.threads, "short": short}
        print(json.dumps(out), flush=True)


# -- the parent ---------------------------------------------------------------------------------
class Child:
    """One configuration's process, asked for a round at a time."""

    def __init__(self, config: str, args: argparse.Namespace, cores: int):
        sizes = ["--tokens", str(args.tokens), "--prompt", str(args.prompt), "--max-s", str(args.max_s)]
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--child", *sizes],
            env=config_env(config, cores),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.failure = ""
        self.ask(None, 180.0)  # loaded and ready

    def ask(self, line: str | None, timeout_s: float) -> dict | None:
        if self.failure:
            return None
        try:
            if line is not None:
                self.proc.stdin.write(line + "\n")
                self.proc.stdin.flush()
            ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
            reply = self.proc.stdout.readline() if ready else ""
        except OSError as e:
            reply, self.failure = "", f"pipe error {e}"
        if not reply:
            code = self.proc.poll()
            self.failure = self.failure or (
                f"no answer in {timeout_s:.0f} s" if code is None else f"exited with code {code}"
            )
            self.stop()
            return None
        return json.loads(reply)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def busy_loops(n: int, seconds: float) -> list[subprocess.Popen]:
    return [
        subprocess.Popen([sys.executable, "-c", BUSY_LOOP, str(seconds)], stdin=subprocess.DEVNULL)
        for _ in range(n)
    ]


@dataclass
class Figures:
    """One configuration's rounds in one machine state."""

    rounds: list[dict] = field(default_factory=list)

    def median(self, key: str) -> float | None:
        return statistics.median(r[key] for r in self.rounds) if self.rounds else None

    @property
    def threads(self) -> str:
        return ",".join(str(t) for t in sorted({r["threads"] for r in self.rounds})) or "-"

    @property
    def short(self) -> bool:
        return any(r["short"] for r in self.rounds)


def run_rounds(configs: list[str], args: argparse.Namespace, cores: int) -> dict[tuple[str, str], Figures]:
    """Rounds interleaved: per repeat, idle then loaded, every configuration in each (starting
    with a different one each repeat), so a drifting background weighs on all alike."""
    figures = {(c, s): Figures() for c in configs for s in ("idle", "loaded")}
    round_s = 2 * args.max_s + 30
    children = {c: Child(c, args, cores) for c in configs}
    try:
        for r in range(args.repeat):
            order = configs[r % len(configs) :] + configs[: r % len(configs)]
            for state in ("idle", "loaded"):
                loops = busy_loops(args.busy, round_s * len(configs) + 10) if state == "loaded" else []
                try:
                    if loops:
                        time.sleep(0.5)  # running before the children look at the load
                    for c in order:
                        got = children[c].ask("round", round_s)
                        if got is not None:
                            figures[c, state].rounds.append(got)
                finally:
                    for p in loops:
                        p.kill()
                    for p in loops:
                        p.wait()
            print(f"  round {r + 1} of {args.repeat} done", flush=True)
    finally:
        for ch in children.values():
            ch.stop()
    for c, ch in children.items():
        if ch.failure:
            print(f"  {c}: {ch.failure}")
    return figures


def fmt(x: float | None, spec: str = "7.1f") -> str:
    return "-" if x is None else format(x, spec)


def ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of: {', '.join(CONFIGS)}")
    ap.add_argument("--tokens", type=int, default=96, help="tokens decoded a round")
    ap.add_argument("--prompt", type=int, default=384, help="prompt tokens evaluated a round")
    ap.add_argument("--repeat", type=int, default=3, help="rounds; each figure is their median")
    ap.add_argument("--max-s", type=float, default=20.0, help="seconds a phase of a round may take")
    ap.add_argument("--busy", type=int, default=2, help="busy-looping processes in the loaded rounds")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        serve_rounds(args.tokens, args.prompt, args.max_s)
        return 0
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    bad = [c for c in configs if c not in CONFIGS]
    if bad or not configs:
        ap.error(f"unknown config(s) {', '.join(bad) or '(none given)'}; valid: {', '.join(CONFIGS)}")

    from dr_core.llm.threads import available_cores

    cores = available_cores()
    print("$ " + shlex.join(["python", "benchmarks/bench_decode_under_load.py", *sys.argv[1:]]))
    print(
        f"{cores} cores, load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} at the start; "
        f"loaded = {args.busy} busy-looping processes; {args.tokens} decoded and {args.prompt} prompt "
        f"tokens a round, median of {args.repeat} rounds",
        flush=True,
    )
    figures = run_rounds(configs, args, cores)
    print(f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} at the end")
    print(
        f"{'configuration':44s} {'threads':>13s}  {'decode tok/s':>17s} {'ratio':>6s}  "
        f"{'prefill tok/s':>17s} {'ratio':>6s}\n"
        f"{'':44s} {'idle / loaded':>13s}  {'idle / loaded':>17s} {'':6s}  {'idle / loaded':>17s}"
    )
    decode: dict[str, tuple[float | None, float | None]] = {}
    for c in configs:
        idle, loaded = figures[c, "idle"], figures[c, "loaded"]
        cells = []
        for key in ("decode", "prefill"):
            a, b = idle.median(key), loaded.median(key)
            cells.append(f"{fmt(a)} / {fmt(b)} {fmt(ratio(b, a), '6.2f')}")
            if key == "decode":
                decode[c] = (a, b)
        notes = [
            f"{s}: a round stopped at --max-s" for s, f in (("idle", idle), ("loaded", loaded)) if f.short
        ]
        threads = f"{idle.threads} / {loaded.threads}"
        line = f"{c + ': ' + CONFIGS[c]:44s} {threads:>13s}  {cells[0]}  {cells[1]}"
        print(line + (f"  [{'; '.join(notes)}]" if notes else ""), flush=True)
    if "new" in decode:
        idle_new, loaded_new = decode["new"]
        r = ratio(loaded_new, idle_new)
        verdict = "-" if r is None else ("meets" if r >= 0.5 else "misses")
        print(f"new defaults: loaded decode keeps {fmt(r, '.0%')} of idle ({verdict} the >= 50% goal)")
        loaded_old = decode.get("old", (None, None))[1]
        if loaded_old and loaded_new:
            print(f"new defaults, loaded: {loaded_new / loaded_old:.1f}x the old settings' decode speed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
