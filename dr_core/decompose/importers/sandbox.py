"""Run untrusted RLBench episode imports in a child process with memory and time limits.

The restricted unpickler refuses code and bounds what a pickle may ask for, but a dataset is
still untrusted input: a bug in numpy, PIL or our own checks should cost one episode, not the
dashboard. So :class:`ImportSandbox` reads each episode in a ``spawn``-ed child (a fresh
interpreter: no threads or locks inherited from a server) whose address space is capped with
``resource.setrlimit(RLIMIT_AS)``. A child is started, and says it is ready, under its own
start-up limit before an episode's clock starts; from then the parent waits at most
``seconds_per_episode`` in all for the episode and kills a child that overruns, so no episode
runs longer than that limit, first in a fresh child or not. The child answers in JSON (never
pickle: the parent trusts nothing it sends), and a replacement child is started for the next
episode after a kill or a crash; an episode is never sent twice.
"""

from __future__ import annotations

import json
import multiprocessing
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dr_core.data.records import Demo
from dr_core.decompose.importers.exceptions import RLBenchImportError

_MAX_REPLY_BYTES = 256 * 1024**2  # one episode's Demo as JSON is a few hundred kB
_READY = b'{"ready": true}'  # the child's first message, once its imports and limits are set


@dataclass(frozen=True, kw_only=True)
class SandboxLimits:
    """Limits of the import child.

    Args:
        memory_bytes: address space the child may map beyond what it holds once started
            (its interpreter, numpy, scipy, PIL); an episode asking for more fails alone.
        seconds_per_episode: wall-clock time for one episode in all, from sending it to the
            child to its answer; the child is killed when it runs over.
        start_timeout_s: time for a child to start (import numpy, scipy and dr_core), waited
            for before an episode is sent and never counted in an episode's time.
    """

    memory_bytes: int = 2 * 1024**3
    seconds_per_episode: float = 120.0
    start_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        if not (isinstance(self.memory_bytes, int) and self.memory_bytes >= 64 * 1024**2):
            raise RLBenchImportError(f"memory_bytes must be at least 64 MiB, got {self.memory_bytes!r}")
        for name in ("seconds_per_episode", "start_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v < 1e6):
                raise RLBenchImportError(f"{name} must be a positive number of seconds, got {v!r}")


@dataclass(frozen=True, kw_only=True)
class SandboxResult:
    """One episode's outcome as measured in the child: seconds and the child's peak RSS."""

    seconds: float
    peak_rss_bytes: int | None


def _vm_size_bytes() -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _peak_rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # Linux: kB


def _child_main(conn: Any, config: Any, memory_bytes: int) -> None:
    """The child: cap the address space, then import episodes sent as JSON until told to stop."""
    from dr_core.decompose.importers.rlbench import EpisodeRef, import_episode
    from dr_core.exceptions import DRError

    base = _vm_size_bytes() or 0
    limit = base + memory_bytes
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    conn.send_bytes(_READY)
    while True:
        try:
            raw = conn.recv_bytes()
        except (EOFError, OSError):
            return
        msg = json.loads(raw)
        if msg.get("stop"):
            return
        start = time.perf_counter()
        try:
            ref = EpisodeRef(
                path=Path(msg["path"]),
                task=msg["task"],
                episode=int(msg["episode"]),
                variation=msg["variation"],
                root=Path(msg["root"]) if msg.get("root") else None,
            )
            demo, warnings = import_episode(ref, config)
            reply: dict[str, Any] = {"ok": True, "demo": demo.to_dict(), "warnings": list(warnings)}
        except MemoryError:
            reply = {
                "ok": False,
                "error": f"the episode needs more than the import's memory limit of "
                f"{memory_bytes / 1024**3:.1f} GiB; refused (a decompression bomb?)",
            }
        except RecursionError:
            reply = {"ok": False, "error": "the episode's data is nested too deeply to read; refused"}
        except DRError as e:
            reply = {"ok": False, "error": str(e)[:2000]}
        except Exception as e:  # one bad episode must not end the child
            reply = {"ok": False, "error": f"{type(e).__name__}: {str(e)[:500]}"}
        reply["seconds"] = time.perf_counter() - start
        reply["peak_rss"] = _peak_rss_bytes()
        try:
            data = json.dumps(reply).encode("utf-8")
        except (TypeError, ValueError) as e:
            data = json.dumps({"ok": False, "error": f"the demo cannot be sent back: {e}"}).encode()
        conn.send_bytes(data)


class ImportSandbox:
    """A child process importing one episode at a time under :class:`SandboxLimits`.

    Use as a context manager; :meth:`import_episode` raises :class:`RLBenchImportError` for a
    bad, oversized or overlong episode, and the next episode gets a fresh child if needed.
    """

    def __init__(self, config: Any, limits: SandboxLimits | None = None):
        self.config = config
        self.limits = limits or SandboxLimits()
        self.last: SandboxResult | None = None
        self._proc: Any = None
        self._conn: Any = None
        self._ctx = multiprocessing.get_context("spawn")
        self.starts = 0  # children started so far (one more after each kill or crash)

    def __enter__(self) -> ImportSandbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start(self) -> None:
        """Start a child and wait (``start_timeout_s`` at most) until it says it is ready."""
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_child_main,
            args=(child, self.config, self.limits.memory_bytes),
            name="dr-import-sandbox",
            daemon=True,
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self.starts += 1
        start = time.perf_counter()
        try:
            answered = parent.poll(self.limits.start_timeout_s)
            if answered and parent.recv_bytes(1024) == _READY:
                return
        except (EOFError, OSError):
            answered = True
        if answered:  # closed the pipe or said something else: it died starting
            raise self._died("starting")
        self._kill()
        raise RLBenchImportError(
            f"the import process did not start within {self.limits.start_timeout_s:g} s (its start-up "
            f"limit; waited {time.perf_counter() - start:.1f} s); the machine may be overloaded; skipped"
        )

    def _kill(self) -> None:
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join(5)
            self._proc.close()
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def close(self) -> None:
        """Stop the child (politely, then by force)."""
        if self._conn is not None:
            try:
                self._conn.send_bytes(b'{"stop": true}')
            except OSError:
                pass
            if self._proc is not None:
                self._proc.join(2)
        self._kill()

    def _peak_of_running_child(self) -> int | None:
        try:
            for line in Path(f"/proc/{self._proc.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
        except (OSError, ValueError, IndexError, AttributeError):
            pass
        return None

    def import_episode(self, ref: Any) -> tuple[Demo, list[str]]:
        """Import one :class:`~dr_core.decompose.importers.rlbench.EpisodeRef` in the child, in at most
        ``seconds_per_episode`` once a child is ready."""
        self.last = None
        if self._proc is None:
            self._start()
        msg = {
            "path": str(ref.path),
            "task": ref.task,
            "episode": ref.episode,
            "variation": ref.variation,
            "root": str(ref.root) if getattr(ref, "root", None) else None,
        }
        limit = self.limits.seconds_per_episode
        start = time.perf_counter()
        try:
            self._conn.send_bytes(json.dumps(msg).encode("utf-8"))
            ready = self._conn.poll(limit)
        except OSError:
            ready = False
        if not ready:
            peak = self._peak_of_running_child()
            alive = self._proc.is_alive()
            self._kill()
            spent = time.perf_counter() - start
            self.last = SandboxResult(seconds=spent, peak_rss_bytes=peak)
            if alive:
                raise RLBenchImportError(
                    f"reading the episode took longer than {limit:g} s, the import's time limit per "
                    f"episode (stopped after {spent:.1f} s); skipped"
                )
            raise self._died()
        try:
            raw = self._conn.recv_bytes(_MAX_REPLY_BYTES)
        except (EOFError, OSError):
            self.last = SandboxResult(seconds=time.perf_counter() - start, peak_rss_bytes=None)
            raise self._died() from None
        try:
            reply = json.loads(raw)
        except ValueError:
            self._kill()
            raise RLBenchImportError("the import process sent an unreadable answer; skipped") from None
        self.last = SandboxResult(
            seconds=float(reply.get("seconds", 0.0)), peak_rss_bytes=reply.get("peak_rss")
        )
        if not reply.get("ok"):
            raise RLBenchImportError(str(reply.get("error", "unknown error"))[:2000])
        try:
            demo = Demo.from_dict(reply["demo"])
        except Exception as e:  # the child checked the demo; this is a protocol bug
            raise RLBenchImportError(
                f"the import process sent a malformed demo ({type(e).__name__}: {e})"
            ) from None
        return demo, [str(w) for w in reply.get("warnings", [])]

    def _died(self, doing: str = "reading the episode") -> RLBenchImportError:
        code = None
        if self._proc is not None:
            self._proc.join(5)
            code = self._proc.exitcode
        self._kill()
        how = f"signal {-code}" if isinstance(code, int) and code < 0 else f"exit code {code}"
        return RLBenchImportError(
            f"the import process died {doing} ({how}), e.g. over its memory limit of "
            f"{self.limits.memory_bytes / 1024**3:.1f} GiB; skipped"
        )
