"""llama.cpp's threads: OpenMP waits passively in every process that runs it (the worker child,
the set-up probe's child, this one), the thread count follows the free cores and
DR_LLM_THREADS, and re-deciding it per request leaves greedy replies unchanged. Real llama.cpp
on the embedded model; CI sets DR_REQUIRE_LLAMA_CPP=1, so these fail there instead of skipping."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import ActionListConstraint, GenerationSettings, LLMConfigError, make_llm, system_user
from dr_core.llm.threads import (
    OPENMP_ENV,
    THREADS_ENV,
    CoreLoad,
    ThreadChoice,
    allowed_cpus,
    available_cores,
    decide_threads,
    waits_passively,
)

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71

ROOT = Path(__file__).resolve().parents[2]
PASSIVE = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"}
SYSTEM = (
    "You are a Franka Panda robot with a parallel gripper. Demonstrations are given as "
    "[instruction, observation] > [7-dim action_1, ..., action_N]. Output only the action list.\n"
    "[pick up the red cube, {red_cube: [52, 40, 3]}] > "
    "[[52, 40, 12, 36, 18, 36, 1], [52, 40, 3, 36, 18, 36, 0]]"
)


@pytest.fixture
def clean_env(monkeypatch):
    """No OpenMP wait settings and no forced thread count from the caller's shell."""
    for k in (*OPENMP_ENV, THREADS_ENV):
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


class ScriptedLoad:
    """A load monitor that reports the given busy-core figures, one per request."""

    def __init__(self, figures):
        self.figures = list(figures)

    def busy_elsewhere(self):
        return self.figures.pop(0)


def _environ_of(pid: int) -> dict[str, str]:
    """The environment a process was started with (Linux)."""
    raw = Path(f"/proc/{pid}/environ").read_bytes()
    return dict(kv.split("=", 1) for kv in raw.decode(errors="replace").split("\0") if "=" in kv)


# -- OpenMP's wait policy ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("user", "expected", "reason"),
    [
        ({}, PASSIVE, "passive waits"),
        ({"OMP_WAIT_POLICY": "ACTIVE"}, {"OMP_WAIT_POLICY": "ACTIVE", "GOMP_SPINCOUNT": None}, "free cores"),
    ],
    ids=["default", "user-choice"],
)
def test_the_worker_child_starts_with_passive_openmp_waits(
    needs_llama_cpp, clean_env, user, expected, reason
):
    if not Path("/proc/self/environ").exists():
        pytest.skip("reads /proc/<pid>/environ (Linux)")
    for k, v in user.items():
        clean_env.setenv(k, v)
    w = make_llm({"backend": "embedded", "runtime": "llama-cpp", "isolation": "process"})
    try:
        w.complete(system_user(SYSTEM, "[pick up the blue cube] >"), GenerationSettings(max_new_tokens=2))
        started_with = _environ_of(w.pid)
        assert {k: started_with.get(k) for k in OPENMP_ENV} == expected
        info = w.runtime_info()
        assert info["pid"] == w.pid and info["openmp"] == expected
        assert info["threads"]["reason"] == reason  # all cores where waits sleep, else the free ones
        assert 1 <= info["threads"]["threads"] <= available_cores()
    finally:
        w.close()


@pytest.mark.parametrize(
    ("user", "expected", "reason"),
    [
        ({}, PASSIVE, "passive waits"),
        ({"GOMP_SPINCOUNT": "300000"}, {"OMP_WAIT_POLICY": None, "GOMP_SPINCOUNT": "300000"}, "free cores"),
    ],
    ids=["default", "user-choice"],
)
def test_the_probe_child_starts_with_passive_waits(needs_llama_cpp, clean_env, user, expected, reason):
    from dr_core.llm.probe import probe

    for k, v in user.items():
        clean_env.setenv(k, v)
    r = probe(tokens=4)
    assert r.ok, r.detail
    assert r.openmp == expected
    assert "thread" in r.threads and reason in r.threads


def test_libgomp_reads_the_passive_wait_when_llama_cpp_loads(needs_llama_cpp, clean_env):
    """libgomp's own account of its settings (OMP_DISPLAY_ENV), in a process that only loads
    llama.cpp the way the runtime does."""
    code = "from dr_core.llm.llama_cpp_local import require_llama_cpp; require_llama_cpp()"
    r = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_DISPLAY_ENV": "VERBOSE"},
    )
    assert r.returncode == 0, r.stderr[-500:]
    assert "OMP_WAIT_POLICY = 'PASSIVE'" in r.stderr
    assert "GOMP_SPINCOUNT = '0'" in r.stderr, [ln for ln in r.stderr.splitlines() if "SPIN" in ln]


# -- the thread count ---------------------------------------------------------------------------
def test_spinning_waits_get_one_thread_per_free_core_and_at_least_one(clean_env):
    cores = available_cores()
    for busy, want in [(0.0, cores), (0.1, cores), (float(cores), 1), (cores + 3.0, 1)]:
        c = decide_threads(load=ScriptedLoad([busy]), passive=False)
        assert c == ThreadChoice(want, cores, "free cores", busy), busy
        assert 1 <= c.threads <= cores
    if cores >= 2:  # one busy core leaves cores - 1
        assert decide_threads(load=ScriptedLoad([1.0]), passive=False).threads == cores - 1
    unreadable = decide_threads(load=ScriptedLoad([None]), passive=False)
    assert unreadable.threads == cores and unreadable.reason == "load unknown"
    busy = decide_threads(load=ScriptedLoad([float(cores)]), passive=False).describe()
    assert busy == f"1 thread (free cores: {cores:.1f} of {cores} cores busy with other work)"


def test_passive_waits_get_every_core_unless_free_cores_are_asked_for(clean_env):
    cores = available_cores()
    busy = ScriptedLoad([float(cores)])
    assert decide_threads(load=busy, passive=True) == ThreadChoice(cores, cores, "passive waits")
    clean_env.setenv(THREADS_ENV, "free")
    assert decide_threads(load=busy, passive=True) == ThreadChoice(1, cores, "free cores", float(cores))
    clean_env.setenv(THREADS_ENV, "auto")
    assert decide_threads(load=busy, passive=True).reason == "passive waits"


def test_which_openmp_settings_wait_passively():
    assert waits_passively(PASSIVE)
    assert waits_passively({"OMP_WAIT_POLICY": "passive"})
    assert waits_passively({"GOMP_SPINCOUNT": "0"})
    assert not waits_passively({})  # libgomp's default spins first
    assert not waits_passively({"OMP_WAIT_POLICY": "ACTIVE"})
    assert not waits_passively({"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "10000"})
    assert not waits_passively({"GOMP_SPINCOUNT": "infinite"})


def test_the_real_load_monitor_gives_a_thread_count_within_the_cores(clean_env):
    c = decide_threads(load=CoreLoad(), passive=False)
    assert 1 <= c.threads <= available_cores()
    assert c.reason == "free cores" and 0.0 <= c.busy <= available_cores()


def test_the_load_monitor_reads_busy_ticks_less_its_own_time(tmp_path):
    """/proc/stat's busy share of this process's cores over the window, from a written file."""
    stat = tmp_path / "stat"
    cpus = allowed_cpus()

    def write(busy: int, idle: int) -> None:
        lines = ["cpu  0 0 0 0 0 0 0 0 0 0"] + [f"cpu{c} {busy} 0 0 {idle} 0 0 0 0 0 0" for c in cpus]
        stat.write_text("\n".join(lines) + "\nprocs_running 3\n")

    load = CoreLoad(window_s=0.0, probe_s=0.01, stat_path=str(stat))
    write(1000, 1000)
    assert load.busy_elsewhere() is None  # no ticks passed in the probe window
    time.sleep(0.3)  # this process idles, so its own share is small
    write(1075, 1025)  # 75 of every 100 ticks busy on each core
    busy = load.busy_elsewhere()
    assert 0.75 * len(cpus) - 0.2 <= busy <= 0.75 * len(cpus)
    assert CoreLoad(stat_path=str(tmp_path / "missing")).busy_elsewhere() is None


def test_drllm_threads_forces_the_count(clean_env):
    cores = available_cores()
    clean_env.setenv(THREADS_ENV, "1")
    assert decide_threads(load=ScriptedLoad([0.0]), passive=False) == ThreadChoice(1, cores, THREADS_ENV)
    clean_env.setenv(THREADS_ENV, str(cores))
    assert decide_threads(load=ScriptedLoad([float(cores)]), passive=False).threads == cores
    assert decide_threads(passive=True).threads == cores
    assert decide_threads(threads=1).reason == "client setting"  # a client's own setting wins


@pytest.mark.parametrize("raw", ["many", "0", "-1", "1.5", "999"])
def test_bad_drllm_threads_is_refused_naming_the_variable_and_valid_values(clean_env, tmp_path, raw):
    from dr_core.llm.llama_cpp_local import LlamaCppClient

    clean_env.setenv(THREADS_ENV, raw)
    msg = rf"DR_LLM_THREADS must be an integer from 1 to {available_cores()} .*'free'.*'auto'.*got '{raw}'"
    with pytest.raises(LLMConfigError, match=msg):
        decide_threads()
    f = tmp_path / "m.gguf"
    f.write_bytes(b"GGUF")
    with pytest.raises(LLMConfigError, match=msg):  # when the client is made, not at its first request
        LlamaCppClient(str(f))


# -- re-threading per request ------------------------------------------------------------------
def _greedy_ids(llm, prompt, n, threads_at) -> list[int]:
    from dr_core.llm.llama_cpp_local import set_threads

    def argmax() -> int:
        return int(np.argmax(np.ctypeslib.as_array(llm._ctx.get_logits_ith(-1), shape=(llm.n_vocab(),))))

    llm.reset()
    set_threads(llm, threads_at(0))
    llm.eval(prompt)
    out = [argmax()]
    for i in range(1, n):
        set_threads(llm, threads_at(i))
        llm.eval([out[-1]])
        out.append(argmax())
    return out


def test_changing_threads_between_passes_gives_the_same_greedy_tokens(llama_embedded):
    import llama_cpp

    cores = available_cores()
    llm = llama_embedded.load()
    prompt = llm.tokenize(SYSTEM.encode(), add_bos=True, special=False)
    fixed = _greedy_ids(llm, prompt, 48, lambda i: cores)
    switching = _greedy_ids(llm, prompt, 48, lambda i: 1 + i % cores)
    assert llama_cpp.llama_n_threads(llm.ctx) == 1 + 47 % cores
    assert switching == fixed


def test_per_request_thread_choice_gives_the_same_greedy_replies(llama_embedded, clean_env):
    """A client whose thread count follows the load (1, all, 1, all: DR_LLM_THREADS=free) answers
    as one with a fixed count: the unconstrained loop and the batched constrained decoder alike."""
    import llama_cpp

    from dr_core.llm.embedded import EmbeddedLlamaCpp

    cores = available_cores()
    clean_env.setenv(THREADS_ENV, "free")
    fixed = EmbeddedLlamaCpp(threads=cores, prefix_cache=False)
    auto = EmbeddedLlamaCpp(prefix_cache=False)
    auto.core_load = ScriptedLoad([float(cores), 0.0, float(cores), 0.0])
    greedy = GenerationSettings(max_new_tokens=32, temperature=0.0)
    actions = ActionListConstraint(upper=UPPER)
    requests = [
        ("[pick up the blue cube, {blue_cube: [30, 60, 3]}] >", None),
        ("[pick up the green cube, {green_cube: [41, 22, 3]}] >", actions),
        ("Describe the workspace in one sentence.", None),
        ("[pick up the red cube, {red_cube: [18, 70, 3]}] >", actions),
    ]
    for i, (query, con) in enumerate(requests):
        want = fixed.complete(system_user(SYSTEM, query), greedy, con)
        got = auto.complete(system_user(SYSTEM, query), greedy, con)
        threads = 1 if i % 2 == 0 else cores
        assert auto.thread_choice.threads == threads and auto.thread_choice.reason == "free cores"
        assert llama_cpp.llama_n_threads(auto.load().ctx) == threads
        assert (got.text, got.completion_tokens) == (want.text, want.completion_tokens), i
    assert auto.runtime_info()["threads"]["threads"] == cores
