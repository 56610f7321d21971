"""Probe llama.cpp in a child process: load the embedded model, decode a few tokens, time it.

``python -m dr_core.llm.probe`` is what ``scripts/setup.sh`` runs after installing
llama-cpp-python. A build whose CPU kernels do not suit this machine dies with a signal on the
first decode; that has to happen here, in a throw-away process, and not in the dashboard.
Exit status 0: the build works (the line printed gives the decode speed, the thread count
chosen for this machine's load and OpenMP's wait policy).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass

from dr_core.llm.threads import OPENMP_ENV, child_env
from dr_core.llm.worker import describe_exit


@dataclass(frozen=True)
class ProbeResult:
    ok: bool
    detail: str  # what went wrong, or the build's CPU features
    tokens_per_s: float | None = None
    seconds: float = 0.0
    threads: str = ""  # the child's thread choice, described
    openmp: dict[str, str | None] | None = None  # the OpenMP wait variables the child started with


def _decode_in_this_process(tokens: int) -> dict[str, object]:
    """Load the embedded GGUF (re-encoded as Q8_0, as at run time) and decode ``tokens`` tokens,
    with the thread count and OpenMP settings a request gets at run time."""
    import os

    from dr_core.llm.embedded import embedded_q8_path
    from dr_core.llm.llama_cpp_local import require_llama_cpp, set_threads
    from dr_core.llm.threads import decide_threads

    inherited = {k: os.environ.get(k) for k in OPENMP_ENV}  # what this process started with
    llama_cpp = require_llama_cpp()  # sets the wait policy first where the parent did not
    llm = llama_cpp.Llama(model_path=str(embedded_q8_path()), n_ctx=512, verbose=False)
    choice = decide_threads()
    set_threads(llm, choice.threads)
    t0 = time.perf_counter()
    out = llm.create_completion("The robot picks up the", max_tokens=tokens, temperature=0.0)
    dt = time.perf_counter() - t0
    n = int(out["usage"]["completion_tokens"])
    system_info = llama_cpp.llama_print_system_info().decode(errors="replace")
    llm.close()
    return {
        "tokens": n,
        "seconds": dt,
        "version": llama_cpp.__version__,
        "system_info": system_info,
        "threads": choice.describe(),
        "openmp": inherited,
    }


def probe(tokens: int = 32, timeout_s: float = 300.0) -> ProbeResult:
    """Run the decode in a child process and report how it went (never raises for a crash)."""
    t0 = time.perf_counter()
    try:
        r = subprocess.run(
            [sys.executable, "-m", "dr_core.llm.probe", "--child", "--tokens", str(tokens)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=child_env(),  # OpenMP reads its wait policy when the child loads llama.cpp
        )
    except subprocess.TimeoutExpired:
        return ProbeResult(False, f"no answer in {timeout_s:.0f} s", seconds=time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
        return ProbeResult(
            False, f"the child died with {describe_exit(r.returncode)}: {' | '.join(tail)}", seconds=dt
        )
    try:
        info = json.loads(r.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return ProbeResult(False, f"the child printed no result: {r.stdout[-200:]!r}", seconds=dt)
    rate = info["tokens"] / info["seconds"] if info["seconds"] > 0 else None
    detail = f"llama-cpp-python {info['version']}: {info['system_info'].strip()}"
    return ProbeResult(True, detail, rate, dt, threads=info["threads"], openmp=info["openmp"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--tokens", type=int, default=32)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(_decode_in_this_process(args.tokens)))
        return 0
    r = probe(args.tokens)
    if r.ok:
        wait = ", ".join(f"{k}={v}" for k, v in (r.openmp or {}).items() if v is not None) or "default wait"
        print(
            f"llama.cpp probe: ok, {r.tokens_per_s:.0f} tokens/s decoding the embedded model with "
            f"{r.threads}, {wait} ({r.detail})"
        )
        return 0
    print(f"llama.cpp probe: FAILED: {r.detail}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
