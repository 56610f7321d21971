"""Dashboards for other libraries. A dashboard serves one library, so a library imported from
it opens for review in a dashboard process of its own, started with this one's settings (its
backends, login and data roots) on a free port, and stopped with it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dr_core.exceptions import DRError

APP = Path(__file__).resolve().parents[1] / "app.py"
PARENT_ENV = "DR_PARENT_PID"  # a review dashboard exits when the process of this pid is gone
# Flags that name this dashboard's own library, ports and public link: a review dashboard gets
# its own. The login travels in DR_AUTH, not on a command line that `ps` shows.
_OWN_FLAGS = ("--library", "--port", "--viser-port", "--public-url", "--auth")
_OWN_SWITCHES = ("--share",)
START_LIMIT_S = 240.0  # a busy 2-core machine starts a dashboard in 15-60 s


def review_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` less the flags that only this dashboard may use (``--port 7860`` and
    ``--port=7860`` alike)."""
    out: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
            continue
        name = a.split("=", 1)[0]
        if name in _OWN_SWITCHES:
            continue
        if name in _OWN_FLAGS:
            skip = "=" not in a
            continue
        out.append(a)
    return out


def free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host if host not in ("0.0.0.0", "::") else "127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class ReviewServers:
    """Starts (once per library) and stops the review dashboards of one dashboard.

    Args:
        argv: this dashboard's command-line flags (those naming its library and ports are dropped).
        host: the address this dashboard binds; review dashboards bind the same.
        auth: ``user:password`` where this dashboard has a login.
        viser: whether this dashboard has a 3D view (review dashboards then have one too).
        log_dir: where each review dashboard's output goes.
    """

    argv: Sequence[str]
    host: str = "127.0.0.1"
    auth: str = ""
    viser: bool = True
    log_dir: Path = field(default_factory=lambda: Path.cwd())
    _running: dict[Path, tuple[subprocess.Popen, int]] = field(default_factory=dict, init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False)

    def open(self, library: str | Path, limit_s: float = START_LIMIT_S) -> tuple[int, bool]:
        """(port, started) of a dashboard serving ``library``, started if none runs; waits until
        it answers. A dashboard that fails to start is a DRError with the end of its log."""
        library = Path(library).resolve()
        with self._lock:
            running = self._running.get(library)
            if running is not None and running[0].poll() is None:
                return running[1], False
            port = free_port(self.host)
            argv = [sys.executable, str(APP), *review_argv(self.argv), "--library", str(library)]
            argv += ["--host", self.host, "--port", str(port)]
            argv += ["--viser-port", str(free_port(self.host) if self.viser else 0)]
            env = {**os.environ, PARENT_ENV: str(os.getpid())}
            env.pop("GRADIO_SHARE", None)
            if self.auth:
                env["DR_AUTH"] = self.auth
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log = self.log_dir / f"review-{library.name}-{port}.log"
            with open(log, "w") as out:
                proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=APP.parent)
            self._running[library] = (proc, port)
        self._wait(proc, port, log, limit_s)
        return port, True

    def _wait(self, proc: subprocess.Popen, port: int, log: Path, limit_s: float) -> None:
        import httpx

        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                tail = log.read_text(errors="replace").strip().splitlines()[-3:]
                raise DRError(f"the review dashboard stopped (exit {proc.returncode}): {' | '.join(tail)}")
            try:
                status = httpx.head(f"http://{host}:{port}/", timeout=10.0, trust_env=False).status_code
                if status in (200, 401, 302, 307):
                    return
            except httpx.HTTPError:
                pass
            time.sleep(1.0)
        proc.terminate()
        raise DRError(f"the review dashboard did not answer on port {port} within {limit_s:.0f} s; see {log}")

    def close(self) -> None:
        with self._lock:
            for proc, _ in self._running.values():
                if proc.poll() is None:
                    proc.terminate()
            for proc, _ in self._running.values():
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
            self._running.clear()


def exit_with_parent() -> None:
    """In a review dashboard: exit once the dashboard that started it is gone (it may be killed
    with no chance to stop its children)."""
    parent = os.environ.get(PARENT_ENV, "")
    if not parent.isdigit():
        return

    def watch() -> None:
        while os.getppid() == int(parent):
            time.sleep(2.0)
        os._exit(0)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def review_url(port: int, host_header: str, scheme: str = "http") -> str:
    """The address of a review dashboard as this browser reaches this one: the same host name,
    the review dashboard's port."""
    host = host_header or "127.0.0.1"
    if host.startswith("["):  # [::1]:7860
        name = host.split("]", 1)[0] + "]"
    else:
        name = host.rsplit(":", 1)[0] if ":" in host else host
    return f"{scheme}://{name}:{port}/"


def open_for_review(servers: ReviewServers | None, library: str, host_header: str = "") -> str:
    """Start (or find) the dashboard of the library at ``library``; returns a Markdown link to
    it as the browser reaches this dashboard."""
    from dr_core.data.store import DB_NAME

    if not library.strip():
        raise DRError("give the library folder to open (the new library folder of an import)")
    folder = Path(library.strip()).expanduser()
    if not (folder / DB_NAME).is_file():
        raise DRError(f"no library at {folder}: import into it first, or give a library folder")
    if servers is None:
        raise DRError(f"this dashboard cannot start another; open it with: python3 app.py --library {folder}")
    port, started = servers.open(folder)
    return (
        f"**[Open {folder.name} for review]({review_url(port, host_header)})** · its own dashboard "
        f"on port {port} ({'started' if started else 'already running'}), with this one's settings; "
        "through an ssh tunnel, forward that port too."
    )
