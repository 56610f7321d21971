"""Native inference in a worker process: replies cross the pipe whole, and a worker killed in
the middle of a request costs that request only. CI sets DR_REQUIRE_LLAMA_CPP=1, so these
tests fail there instead of skipping."""

from __future__ import annotations

import os
import pickle
import signal
import threading
import time

import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import ActionListConstraint, GenerationSettings, LLMSpec, make_llm, system_user
from dr_core.llm.exceptions import (
    ConstraintFailedError,
    LLMCancelledError,
    LLMConfigError,
    LLMServerError,
    LLMWorkerCrashedError,
)
from dr_core.llm.worker import WorkerLLM, describe_exit

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71

SYSTEM = (
    "You are a Franka Panda robot with a parallel gripper. Demonstrations are given as "
    "[instruction, observation] > [7-dim action_1, ..., action_N]. Output only the action list.\n"
    "[pick up the red cube, {red_cube: [52, 40, 3]}] > "
    "[[52, 40, 12, 36, 18, 36, 1], [52, 40, 3, 36, 18, 36, 0]]"
)
QUERY = "[pick up the blue cube, {blue_cube: [30, 60, 3]}] >"


@pytest.fixture
def worker(needs_llama_cpp):
    w = make_llm({"backend": "embedded", "runtime": "llama-cpp", "threads": 2, "isolation": "process"})
    yield w
    w.close()


def _kill_mid_request(w: WorkerLLM, sig: int, after_s: float = 0.4):
    """Start a long unconstrained request in a thread, send ``sig`` to the worker meanwhile."""
    result: dict[str, object] = {}

    def run() -> None:
        try:
            result["reply"] = w.complete(
                system_user(SYSTEM, "Describe a kitchen in detail."),
                GenerationSettings(max_new_tokens=400, temperature=0.0),
            )
        except Exception as e:  # the assertion below says which
            result["error"] = e

    t = threading.Thread(target=run)
    t.start()
    time.sleep(after_s)
    assert w.pid is not None
    os.kill(w.pid, sig)
    t.join(timeout=60)
    assert not t.is_alive()
    return result


def test_replies_and_token_counts_come_from_the_worker(worker):
    assert isinstance(worker, WorkerLLM)
    assert worker.name == "embedded" and "@llama.cpp-q8_0" in worker.model  # "+lora-…" when tuned
    c = worker.complete(
        system_user(SYSTEM, QUERY),
        GenerationSettings(max_new_tokens=64, temperature=0.0),
        ActionListConstraint(upper=UPPER, max_actions=2),
    )
    assert c.guided == "logits" and 1 <= len(c.value) <= 2
    assert all(len(a) == 7 for a in c.value)
    assert worker.pid is not None and worker.pid != os.getpid()
    assert worker.count_tokens("Reach[red_block]") > 1


def test_a_worker_killed_mid_request_fails_that_request_and_the_next_one_works(worker):
    worker.count_tokens("warm up")  # the model is loaded: the kill lands during decoding
    first_pid = worker.pid
    result = _kill_mid_request(worker, signal.SIGSEGV)
    err = result.get("error")
    assert isinstance(err, LLMWorkerCrashedError), result
    assert "SIGSEGV" in str(err) and "new worker starts on the next request" in str(err)
    assert err.exitcode == -signal.SIGSEGV
    assert worker.events and "SIGSEGV" in worker.events[-1]
    c = worker.complete(
        system_user(SYSTEM, QUERY),
        GenerationSettings(max_new_tokens=64, temperature=0.0),
        ActionListConstraint(upper=UPPER, max_actions=2),
    )
    assert len(c.value) >= 1 and worker.pid != first_pid and worker.crashes == 0


def test_repeated_crashes_hand_over_to_the_fallback(worker):
    worker.fallback = LLMSpec.from_dict({**worker.spec.to_dict(), "threads": 1})
    worker.max_crashes = 2
    worker.count_tokens("warm up")
    for _ in range(2):  # two in a row: no request succeeds in between
        err = _kill_mid_request(worker, signal.SIGKILL).get("error")
        assert isinstance(err, LLMWorkerCrashedError)
    assert worker.using_fallback and "takes over" in str(err)
    assert worker.count_tokens("Reach[red_block]") > 1


def test_cancel_ends_the_request_in_flight(worker):
    worker.count_tokens("warm up")
    out: dict[str, object] = {}

    def run() -> None:
        try:
            worker.complete(system_user(SYSTEM, "Tell a long story."), GenerationSettings(max_new_tokens=400))
        except Exception as e:
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.4)
    assert worker.cancel()
    t.join(timeout=30)
    assert isinstance(out.get("error"), LLMCancelledError)
    assert worker.count_tokens("again") > 0  # a new worker answers


def test_cancel_for_another_thread_leaves_the_request_running(worker):
    """One model serves every dashboard session: a Stop names its own rollout thread, and a
    request another session's thread sent runs on."""
    worker.count_tokens("warm up")
    out: dict[str, object] = {}

    def run() -> None:
        try:
            out["reply"] = worker.complete(
                system_user(SYSTEM, "Say hello."), GenerationSettings(max_new_tokens=120, temperature=0.0)
            )
        except Exception as e:
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.3)
    assert t.is_alive()  # the request is in flight
    assert not worker.cancel(thread=threading.get_ident())  # this test's thread sent nothing
    t.join(timeout=60)
    assert "error" not in out and out["reply"].text
    assert not worker.cancel(thread=t.ident)  # nothing in flight any more


def test_errors_raised_in_the_worker_arrive_as_themselves(worker):
    with pytest.raises(LLMConfigError, match="text model"):
        from dr_core.llm.base import ChatMessage

        worker.complete([ChatMessage(role="user", content="hi", images=(b"\x89PNG",))])


def test_error_types_with_keyword_fields_survive_pickling():
    e = ConstraintFailedError("no valid reply", attempts=[("x", "bad")], completions=[])
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is ConstraintFailedError and back.attempts == [("x", "bad")]
    s = pickle.loads(pickle.dumps(LLMServerError("502", status=502, body="gateway")))
    assert s.status == 502 and s.body == "gateway"
    c = pickle.loads(pickle.dumps(LLMWorkerCrashedError("died", exitcode=-11)))
    assert c.exitcode == -11


def test_isolation_auto_picks_a_worker_for_native_runtimes_only():
    assert LLMSpec(backend="openai", isolation="auto").native() is False
    assert LLMSpec(backend="llama-cpp", model="x.gguf", isolation="auto").native() is True
    assert LLMSpec(backend="embedded", runtime="transformers").native() is False
    with pytest.raises(LLMConfigError, match="valid: none, process, auto"):
        LLMSpec(isolation="thread")
    with pytest.raises(LLMConfigError, match="valid: auto, llama-cpp, transformers"):
        LLMSpec(runtime="onnx")


def test_the_embedded_worker_falls_back_to_transformers(needs_llama_cpp):
    pytest.importorskip("transformers")
    w = make_llm({"backend": "embedded", "runtime": "llama-cpp", "isolation": "auto"})
    assert isinstance(w, WorkerLLM) and w.fallback is not None and w.fallback.runtime == "transformers"
    assert w.pid is None  # nothing starts before the first request


def test_exit_codes_are_described():
    assert describe_exit(-signal.SIGSEGV) == "signal SIGSEGV (a crash in native code)"
    assert describe_exit(-signal.SIGKILL) == "signal SIGKILL"
    assert describe_exit(3) == "exit code 3"


def test_the_decoded_token_count_reaches_the_caller_while_the_worker_decodes(worker):
    """The child sends its count over the pipe as it decodes: the caller's thread reads it."""
    seen: set[tuple[int, int]] = set()
    done = threading.Event()

    def watch(caller: int) -> None:
        while not done.is_set():
            got = worker.decode_progress(thread=caller)
            if got is not None:
                seen.add(got)
                assert worker.decode_progress(thread=caller + 1) is None  # another thread's request
            time.sleep(0.01)

    t = threading.Thread(target=watch, args=(threading.get_ident(),))
    t.start()
    try:
        c = worker.complete(
            system_user(SYSTEM, "Describe a kitchen in detail."),
            GenerationSettings(max_new_tokens=160, temperature=0.0),
        )
    finally:
        done.set()
        t.join()
    assert seen, "no count arrived while the reply was decoded"
    assert all(0 <= n <= c.completion_tokens and limit == 160 for n, limit in seen)
    assert max(n for n, _ in seen) > 0
    assert worker.decode_progress() is None  # between requests
