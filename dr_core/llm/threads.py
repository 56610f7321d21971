"""How many CPU threads llama.cpp computes with, and how its idle OpenMP threads wait.

llama.cpp (built with OpenMP) splits each op of a forward pass over ``n`` threads and meets
them at an OpenMP barrier after it. Two things can make that collapse on a busy machine:

- **Spinning.** libgomp's waiting threads spin (300,000 polls by default) before they sleep, at
  those barriers and between passes, so they burn the cores the other programs and their own
  partner thread need. ``OMP_WAIT_POLICY=PASSIVE`` (with ``GOMP_SPINCOUNT=0``) makes them sleep
  at once. libgomp reads both once, when it loads: they have to be in the environment before
  ``import llama_cpp`` (or ``import torch``, whose bundled libgomp.so.1 llama.cpp then shares),
  and in the environment of every child process that runs llama.cpp.
- **Descheduled threads.** Every barrier waits for the slowest thread. While waiting spins, a
  thread that lost its core stalls the others on every op, so fewer threads (one per free core)
  do better. Once waiting sleeps, a waiting thread costs nothing and each thread claims its
  share of a busy core, so all cores beat one thread beside busy processes
  (``benchmarks/bench_decode_under_load.py`` measures both).

So :func:`decide_threads` gives every core when the waits sleep, and one thread per free core
(re-measured per request) when they spin: the user asked for a spin, or libgomp loaded before
the wait policy was set. ``DR_LLM_THREADS`` fixes the count, or asks for the free cores always.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from dr_core.llm.exceptions import LLMConfigError

THREADS_ENV = "DR_LLM_THREADS"  # threads per process; the evaluation pool sets it per worker
THREAD_MODES = ("auto", "free")  # DR_LLM_THREADS' words; else an integer count
# Passive waits, unless the user chose a wait policy or a spin count: an explicit choice wins.
OPENMP_ENV: dict[str, str] = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"}
# A core counts as free when at least this share of it was idle.
FREE_SHARE = 0.75

log = logging.getLogger(__name__)
_openmp_late_warned = False
# The OpenMP variables libgomp read when it loaded in this process (None: not known yet).
_openmp_seen: dict[str, str | None] | None = None


# -- OpenMP's wait policy ----------------------------------------------------------------------
def openmp_env(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The OpenMP variables a llama.cpp process should get on top of ``environ`` (default: this
    process's): :data:`OPENMP_ENV`, or nothing when the user set either variable."""
    env = os.environ if environ is None else environ
    if any(k in env for k in OPENMP_ENV):
        return {}
    return dict(OPENMP_ENV)


def child_env(environ: Mapping[str, str] | None = None, **extra: str) -> dict[str, str]:
    """The environment of a child process that runs llama.cpp: ``environ`` (default: this
    process's), the passive-wait defaults where the user set no policy, and ``extra``."""
    env = dict(os.environ if environ is None else environ)
    return {**env, **openmp_env(env), **extra}


def openmp_loaded() -> bool:
    """Whether a libgomp.so.1 is mapped into this process already (Linux; False elsewhere)."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return any(Path(line.rsplit(" ", 1)[-1]).name.startswith("libgomp.so") for line in maps.splitlines())


def apply_openmp_env(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Put the passive-wait defaults into this process's environment (before llama.cpp loads);
    return what was added. Warns once when libgomp is loaded already, so they come too late."""
    global _openmp_late_warned, _openmp_seen
    env = os.environ if environ is None else environ
    before = {k: env.get(k) for k in OPENMP_ENV}
    added = openmp_env(env)
    env.update(added)
    if environ is not None:
        return added
    late = openmp_loaded()
    if _openmp_seen is None:  # the first call, where llama.cpp loads next
        _openmp_seen = before if late else {k: env.get(k) for k in OPENMP_ENV}
    if added and late and not _openmp_late_warned:
        _openmp_late_warned = True
        log.warning(
            "libgomp was loaded before llama.cpp (by torch?), so its threads keep the default "
            "busy wait; set %s in the environment before starting Python for passive waits",
            " ".join(f"{k}={v}" for k, v in added.items()),
        )
    return added


def waits_passively(openmp: Mapping[str, str | None] | None = None) -> bool:
    """Whether libgomp's waiting threads sleep at once under ``openmp`` (its two variables;
    default: what libgomp read in this process, else the environment now)."""
    env = openmp if openmp is not None else (_openmp_seen or {k: os.environ.get(k) for k in OPENMP_ENV})
    spin = (env.get("GOMP_SPINCOUNT") or "").strip()
    if spin:
        try:
            return int(spin) == 0
        except ValueError:  # "infinite", or a count with a k/M/G suffix
            return False
    return (env.get("OMP_WAIT_POLICY") or "").strip().upper() == "PASSIVE"


# -- how many threads ---------------------------------------------------------------------------
def allowed_cpus() -> list[int]:
    """The CPU numbers this process may run on (all of them where affinity is unknown)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return list(range(os.cpu_count() or 1))


def available_cores() -> int:
    """The cores this process may run on."""
    return max(1, len(allowed_cpus()))


def thread_mode(environ: Mapping[str, str] | None = None) -> int | str:
    """``DR_LLM_THREADS``: a thread count, "free" (one per free core, always) or "auto" (unset:
    all cores where OpenMP waits passively, else the free ones); an error names the valid values."""
    env = os.environ if environ is None else environ
    raw = env.get(THREADS_ENV, "").strip()
    if raw.lower() in ("", *THREAD_MODES):
        return raw.lower() or "auto"
    cores = available_cores()
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if not 1 <= n <= cores:
        raise LLMConfigError(
            f"{THREADS_ENV} must be an integer from 1 to {cores} (the cores this process may run on), "
            f"'free' (one thread per free core) or 'auto' (the default, as when unset); got {raw!r}"
        )
    return n


@dataclass(frozen=True)
class ThreadChoice:
    """A thread count and why: ``reason`` is "client setting", "DR_LLM_THREADS", "passive
    waits" (all cores), "free cores" or "load unknown" (all cores); ``busy`` the cores other
    work kept busy, where measured."""

    threads: int
    cores: int
    reason: str
    busy: float | None = None

    def describe(self) -> str:
        n = f"{self.threads} thread{'s' if self.threads != 1 else ''}"
        if self.busy is None:
            return f"{n} ({self.reason}; {self.cores} cores available)"
        return f"{n} ({self.reason}: {self.busy:.1f} of {self.cores} cores busy with other work)"

    def to_dict(self) -> dict[str, object]:
        return {"threads": self.threads, "cores": self.cores, "reason": self.reason, "busy": self.busy}


@dataclass(frozen=True)
class _Sample:
    t: float  # monotonic seconds
    busy: int  # /proc/stat ticks busy on our cores (user, nice, system, irq, softirq, steal)
    total: int  # all ticks on our cores
    own: float  # this process's CPU seconds (every thread)


class CoreLoad:
    """How many of this process's cores other work keeps busy, from ``/proc/stat``.

    The busy time of our cores less this process's own CPU time (all its threads: a simulator
    running in the same process does not count as load), over the window since an earlier
    call (at least ``window_s`` back where one is that old, at most ``stale_s``). With no usable
    earlier call it waits ``probe_s`` to measure. So a request pays nothing when requests come
    steadily, and ``probe_s`` after a pause.
    """

    def __init__(
        self,
        *,
        window_s: float = 0.25,
        stale_s: float = 5.0,
        probe_s: float = 0.05,
        stat_path: str = "/proc/stat",
    ):
        self.window_s, self.stale_s, self.probe_s = window_s, stale_s, probe_s
        self.stat_path = stat_path
        self._samples: deque[_Sample] = deque()
        self._lock = threading.Lock()

    def _sample(self, cpus: Sequence[int]) -> _Sample | None:
        try:
            lines = Path(self.stat_path).read_text().splitlines()
        except OSError:
            return None
        wanted = {f"cpu{c}" for c in cpus}
        busy = total = 0
        for line in lines:
            name, *fields = line.split()
            if name not in wanted:
                continue
            v = [int(x) for x in fields[:8]] + [0] * (8 - len(fields[:8]))
            user, nice, system, idle, iowait, irq, softirq, steal = v
            busy += user + nice + system + irq + softirq + steal
            total += user + nice + system + idle + iowait + irq + softirq + steal
        if total == 0:
            return None
        return _Sample(time.monotonic(), busy, total, time.process_time())

    def busy_elsewhere(self) -> float | None:
        """Cores kept busy by other processes (None where ``/proc/stat`` cannot be read)."""
        cpus = allowed_cpus()
        with self._lock:
            now = self._sample(cpus)
            if now is None:
                return None
            q = self._samples
            while q and now.t - q[0].t > self.stale_s:
                q.popleft()
            while len(q) >= 2 and now.t - q[1].t >= self.window_s:
                q.popleft()  # the next one is old enough: keep the shortest full window
            if not q or now.t - q[0].t < self.probe_s:
                q.append(now)
                time.sleep(self.probe_s)
                now = self._sample(cpus)
                if now is None:
                    return None
            ref = q[0]
            q.append(now)
            if now.total <= ref.total or now.t <= ref.t:
                return None
        busy_cores = len(cpus) * (now.busy - ref.busy) / (now.total - ref.total)
        own_cores = (now.own - ref.own) / (now.t - ref.t)
        return min(float(len(cpus)), max(0.0, busy_cores - own_cores))


_CORE_LOAD = CoreLoad()  # one per process: every model in it sees the same machine


def decide_threads(
    threads: int | None = None, load: CoreLoad | None = None, *, passive: bool | None = None
) -> ThreadChoice:
    """The thread count for the next request, from 1 to the available cores.

    ``threads`` (a client's fixed setting) wins, then a count in ``DR_LLM_THREADS``. Otherwise
    every core where OpenMP waits passively (``passive``; default: :func:`waits_passively`),
    and where it spins, or ``DR_LLM_THREADS=free``, one thread per free core (at least one):
    the cores less what other work kept busy lately (``load``; default: this process's monitor).
    """
    cores = available_cores()
    if threads is not None:
        if threads < 1:
            raise LLMConfigError(f"threads must be >= 1, got {threads}")
        return ThreadChoice(threads, cores, "client setting")
    mode = thread_mode()
    if isinstance(mode, int):
        return ThreadChoice(mode, cores, THREADS_ENV)
    if mode == "auto" and (waits_passively() if passive is None else passive):
        return ThreadChoice(cores, cores, "passive waits")
    busy = (load or _CORE_LOAD).busy_elsewhere()
    if busy is None:
        return ThreadChoice(cores, cores, "load unknown")
    free = math.floor(cores - busy + (1.0 - FREE_SHARE))
    return ThreadChoice(max(1, min(cores, free)), cores, "free cores", round(busy, 2))
