"""Native LLM inference in a child process, so a crash there cannot take the caller down.

llama.cpp is C++: a bad CPU kernel or a corrupt GGUF ends the process with a signal, and in the
dashboard that process is the web server. :class:`WorkerLLM` runs the real client in a spawned
child and forwards ``complete`` / ``count_tokens`` to it over a pipe. When the child dies, the
request in flight raises :class:`~dr_core.llm.exceptions.LLMWorkerCrashedError` (with the signal
and what to do); the next request starts a new child, and after ``max_crashes`` crashes in a row
the fallback backend (for the embedded model: its transformers runtime) takes over.

The child is a fresh interpreter (``python -m dr_core.llm.worker FD``), not a fork: forking a
multi-threaded server (Gradio, uvicorn, viser) can deadlock the child on a lock some other
thread held, and multiprocessing's ``spawn`` re-runs the caller's main script, which a script
without a ``__main__`` guard does not survive.
"""

from __future__ import annotations

import pickle
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

from dr_core.llm.base import ChatMessage, Completion, GenerationSettings
from dr_core.llm.exceptions import LLMCancelledError, LLMError, LLMTimeoutError, LLMWorkerCrashedError
from dr_core.llm.threads import child_env

if TYPE_CHECKING:
    from dr_core.llm.constraints import OutputConstraint
    from dr_core.llm.registry import LLMSpec


PROGRESS_EVERY_S = 0.25  # how often the child tells the parent its decoded token count


def _innermost(client: Any) -> Any:
    """The client a chain of wrappers (record/replay, the memo) ends in: the one that decodes."""
    while "inner" in getattr(client, "__dict__", {}):
        client = client.inner
    return client


def _forward_progress(conn: Connection, client: Any) -> None:
    """Send ``client``'s decoding count to the parent as it goes (at most every
    PROGRESS_EVERY_S; the end of a reply at once)."""
    last = [0.0]

    def send(n: int, limit: int) -> None:
        now = time.monotonic()
        if n >= 0 and now - last[0] < PROGRESS_EVERY_S:
            return
        last[0] = now
        conn.send(("progress", (n, limit)))

    _innermost(client).on_progress = send


def _serve(conn: Connection) -> None:
    """The child's loop: build the client once, answer requests until the socket closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the parent, which ends us
    spec, build = conn.recv()
    client = None
    while True:
        try:
            op, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if client is None:
                client = build({**spec, "isolation": "none"})
                _forward_progress(conn, client)
            if op == "complete":
                result: Any = client.complete(*args)
            elif op == "count_tokens":
                result = client.count_tokens(*args)
            elif op == "info":
                result = client.runtime_info() if hasattr(client, "runtime_info") else {}
            elif op == "ping":
                result = "pong"
            else:
                raise LLMError(f"unknown worker request {op!r}")
            conn.send(("ok", result))
        except Exception as e:  # every error goes back to the caller, as itself where it pickles
            conn.send(("error", _portable(e)))


def _portable(e: BaseException) -> BaseException:
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:
        return LLMError(f"{type(e).__name__}: {e}")


def describe_exit(code: int | None) -> str:
    """'signal SIGSEGV (a native crash)' or 'exit code 3' for a child's exit code."""
    if code is None:
        return "no exit code"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        native = (
            " (a crash in native code)"
            if -code in (signal.SIGSEGV, signal.SIGBUS, signal.SIGILL, signal.SIGFPE, signal.SIGABRT)
            else ""
        )
        return f"signal {name}{native}"
    return f"exit code {code}"


class _Worker:
    """One child interpreter and our end of the socket pair it answers on."""

    def __init__(self, spec: dict[str, Any], build: Callable[[dict[str, Any]], Any]):
        ours, theirs = socket.socketpair()
        fd = theirs.fileno()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dr_core.llm.worker", str(fd)],
            pass_fds=(fd,),
            stdin=subprocess.DEVNULL,
            # OpenMP's wait policy has to be in the environment before the child loads llama.cpp.
            env=child_env(PYTHONUNBUFFERED="1"),
        )
        theirs.close()
        self.conn = Connection(ours.detach())
        self.conn.send((spec, build))  # build goes by reference: the child imports it

    @property
    def exitcode(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
        if self.proc.poll() is None:
            self.proc.kill()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


class WorkerLLM:
    """An :class:`~dr_core.llm.base.LLMClient` whose model runs in a child process.

    Args:
        spec: the real client's :class:`~dr_core.llm.registry.LLMSpec`.
        build: makes the in-process client from a spec's fields (``make_llm``); a module-level
            function, sent to the child by reference, so this module needs no registry.
        fallback: the spec that takes over after ``max_crashes`` crashes in a row (None: keep
            restarting the same backend).
        request_timeout_s: a request that takes longer ends its worker (a hung native call).
        max_crashes: crashes in a row before the fallback takes over.
    """

    def __init__(
        self,
        spec: LLMSpec,
        *,
        build: Callable[[dict[str, Any]], Any],
        fallback: LLMSpec | None = None,
        request_timeout_s: float = 900.0,
        max_crashes: int = 2,
    ):
        self.spec = spec
        self._build = build
        self.fallback = fallback
        self.request_timeout_s = request_timeout_s
        self.max_crashes = max_crashes
        self.crashes = 0  # in a row
        self.events: list[str] = []  # crashes and fall-backs, for the dashboard's log
        # Built here only for its name and model and to fail now on a bad setting; it loads
        # nothing (every client loads on its first request).
        probe = build({**spec.to_dict(), "isolation": "none", "record_path": None})
        self.name, self.model = probe.name, probe.model
        self._lock = threading.Lock()
        self._worker: _Worker | None = None
        self._cancelled = False
        self._caller: int | None = None  # the thread whose request is in flight
        self._progress: tuple[int, int] | None = None  # the child's last decoding count

    @property
    def using_fallback(self) -> bool:
        return self.fallback is not None and self.spec is self.fallback

    @property
    def pid(self) -> int | None:
        """The worker's process id (None before the first request and after a crash)."""
        w = self._worker
        return w.proc.pid if w is not None and w.alive() else None

    def complete(
        self,
        messages: Sequence[ChatMessage],
        settings: GenerationSettings | None = None,
        constraint: OutputConstraint | None = None,
    ) -> Completion:
        return self._call("complete", (list(messages), settings, constraint))

    def count_tokens(self, text: str) -> int:
        return int(self._call("count_tokens", (text,)))

    def runtime_info(self) -> dict[str, Any]:
        """The worker's :meth:`~dr_core.llm.llama_cpp_local.LlamaCppClient.runtime_info` (its
        thread choice and OpenMP settings) with its pid; only ``pid: None`` before a worker runs
        (asking starts none)."""
        if self.pid is None:
            return {"pid": None}
        return {"pid": self.pid, **self._call("info", ())}

    def decode_progress(self, thread: int | None = None) -> tuple[int, int] | None:
        """(tokens decoded so far, the most the reply may take) of the request in flight, as
        the child last told it; None between requests and before its first count. ``thread``:
        only a request sent from that thread (one model serves every dashboard session)."""
        if not self._lock.locked() or (thread is not None and self._caller != thread):
            return None
        return self._progress

    def cancel(self, thread: int | None = None) -> bool:
        """End the request in flight (its caller gets LLMCancelledError); True if one ran.

        ``thread``: cancel only a request sent from that thread (``threading.get_ident()``). One
        model serves every dashboard session, so a session's Stop names its own rollout thread
        and never ends another session's request."""
        w = self._worker
        if w is None or not self._lock.locked():
            return False
        if thread is not None and self._caller != thread:
            return False
        self._cancelled = True
        w.stop()
        return True

    def close(self) -> None:
        with self._lock:
            if self._worker is not None:
                self._worker.stop()
                self._worker = None

    def __del__(self) -> None:
        w = getattr(self, "_worker", None)
        if w is not None:
            w.stop()

    # -- the request loop -------------------------------------------------------------------
    def _call(self, op: str, args: tuple[Any, ...]) -> Any:
        with self._lock:
            self._cancelled = False
            self._caller = threading.get_ident()
            if self._worker is None or not self._worker.alive():
                self._worker = _Worker(self.spec.to_dict(), self._build)
            w = self._worker
            t0 = time.monotonic()
            self._progress = None
            try:
                w.conn.send((op, args))
                while True:
                    while not w.conn.poll(0.2):
                        if not w.alive():
                            raise EOFError
                        if time.monotonic() - t0 > self.request_timeout_s:
                            w.stop()
                            self._worker = None
                            raise LLMTimeoutError(
                                f"{self.name} ({self.model}) gave no reply in "
                                f"{self.request_timeout_s:.0f} s; its worker was ended and a new one "
                                "starts on the next request"
                            )
                    status, value = w.conn.recv()
                    if status != "progress":
                        break
                    n, limit = value
                    self._progress = None if n < 0 else (n, limit)
            except (EOFError, OSError, BrokenPipeError):
                self._worker = None
                if self._cancelled:
                    raise LLMCancelledError(f"{self.name} ({self.model}): request cancelled") from None
                raise self._crashed(w) from None
        self.crashes = 0
        if status == "error":
            raise value
        return value

    def _crashed(self, w: _Worker) -> LLMWorkerCrashedError:
        try:
            w.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            w.proc.kill()
        how = describe_exit(w.exitcode)
        self.crashes += 1
        what = f"{self.name} ({self.model}, runtime {self.spec.runtime})"
        msg = f"the LLM worker of {what} died with {how} while answering; the dashboard is unaffected."
        if self.fallback is not None and not self.using_fallback and self.crashes >= self.max_crashes:
            self.spec = self.fallback
            probe = self._build({**self.fallback.to_dict(), "isolation": "none", "record_path": None})
            self.name, self.model = probe.name, probe.model
            self.crashes = 0
            msg += (
                f" After {self.max_crashes} crashes in a row the {self.fallback.runtime} runtime takes over "
                "from the next request."
            )
        else:
            msg += (
                " A new worker starts on the next request. If it keeps crashing, choose the transformers "
                "runtime (Settings, or --llm-runtime transformers) or rebuild llama.cpp portably "
                "(bash scripts/setup.sh)."
            )
        self.events.append(msg)
        return LLMWorkerCrashedError(msg, exitcode=w.exitcode)


if __name__ == "__main__":  # the child: python -m dr_core.llm.worker FD
    _serve(Connection(int(sys.argv[1])))
