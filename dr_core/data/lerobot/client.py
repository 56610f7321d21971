"""The host side of the LeRobot bridge: finds an interpreter with ``lerobot``, starts
:mod:`~dr_core.data.lerobot.bridge` in it and sends it requests.

lerobot pins a torch older than this package's, so it usually lives in an env of its own
(``bash scripts/setup.sh lerobot`` makes ``.venv-lerobot``). Where the current interpreter
has lerobot, that one is used.
"""

from __future__ import annotations

import importlib.util
import json
import os
import selectors
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from dr_core.exceptions import LibraryError

BRIDGE = Path(__file__).with_name("bridge.py")
REPO_ENV = Path(__file__).resolve().parents[3] / ".venv-lerobot" / "bin" / "python"
LEROBOT_VERSION = "0.4.4"
PYTHON_ENV = "DR_LEROBOT_PYTHON"


class LeRobotError(LibraryError):
    """A LeRobot dataset cannot be read or written; the message says what and how to fix it."""


def find_lerobot_python(explicit: str | Path | None = None) -> Path:
    """The interpreter that runs the bridge: ``explicit``, else ``$DR_LEROBOT_PYTHON``, else this
    one if it has lerobot, else the repository's ``.venv-lerobot``."""
    for given, what in ((explicit, "--lerobot-python"), (os.environ.get(PYTHON_ENV), PYTHON_ENV)):
        if given:
            path = Path(given).expanduser()
            if not path.is_file():
                raise LeRobotError(f"{what} names {path}, which is not a file; give a python with lerobot")
            return path
    if importlib.util.find_spec("lerobot") is not None:
        return Path(sys.executable)
    if REPO_ENV.is_file():
        return REPO_ENV
    raise LeRobotError(
        f"no Python with lerobot {LEROBOT_VERSION} found: run `bash scripts/setup.sh lerobot` "
        f"(it makes .venv-lerobot), or give --lerobot-python / ${PYTHON_ENV} pointing at a "
        f"python where `pip install lerobot=={LEROBOT_VERSION}` was run"
    )


class LeRobotBridge:
    """One bridge process; use as a context manager. ``request`` returns the reply's fields."""

    def __init__(self, python: str | Path | None = None, timeout_s: float = 600.0) -> None:
        self.python = find_lerobot_python(python)
        self.timeout_s = timeout_s
        self.workdir = Path(tempfile.mkdtemp(prefix="dr-lerobot-"))
        self._stderr = open(self.workdir / "bridge.log", "w+b")  # noqa: SIM115 (closed in close)
        env = os.environ | {
            "HF_HUB_OFFLINE": "1",
            "HF_DATASETS_OFFLINE": "1",
            "HF_HUB_DISABLE_TELEMETRY": "1",
            "TOKENIZERS_PARALLELISM": "false",
        }
        env.pop("PYTHONPATH", None)  # the bridge imports lerobot's env, never this one's
        self._proc = subprocess.Popen(
            [str(self.python), str(BRIDGE)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            env=env,
            cwd=self.workdir,
        )
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._proc.stdout, selectors.EVENT_READ)  # type: ignore[arg-type]
        self._n = 0

    def scratch(self, name: str) -> str:
        """A fresh path in the bridge's work folder for an array file."""
        self._n += 1
        return str(self.workdir / f"{self._n:06d}-{name}.npz")

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        if self._proc.poll() is not None:
            raise LeRobotError(f"the LeRobot bridge has ended ({self._ended()})")
        try:
            self._proc.stdin.write((json.dumps({"op": op, **fields}) + "\n").encode())  # type: ignore[union-attr]
            self._proc.stdin.flush()  # type: ignore[union-attr]
        except BrokenPipeError:
            raise LeRobotError(f"the LeRobot bridge has ended ({self._ended()})") from None
        if not self._sel.select(self.timeout_s):
            self.close()
            raise LeRobotError(f"the LeRobot bridge gave no reply to {op!r} in {self.timeout_s:.0f} s")
        line = self._proc.stdout.readline()  # type: ignore[union-attr]
        if not line:
            self._proc.wait(timeout=10)
            raise LeRobotError(f"the LeRobot bridge ended during {op!r} ({self._ended()})")
        reply = json.loads(line)
        if not reply.pop("ok"):
            raise LeRobotError(reply["error"])
        return reply

    def _ended(self) -> str:
        code = self._proc.returncode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        self._stderr.flush()
        self._stderr.seek(0)
        tail = self._stderr.read()[-1500:].decode(errors="replace").strip()
        return f"{how}, python {self.python}" + (f"; its last output:\n{tail}" if tail else "")

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self._proc.stdin.write(b'{"op": "close"}\n')  # type: ignore[union-attr]
                self._proc.stdin.close()  # type: ignore[union-attr]
                self._proc.wait(timeout=30)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()
        self._sel.close()
        self._stderr.close()
        shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> LeRobotBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
