"""Every command in the README runs as written, with small limits appended.

The README's fenced ``bash`` blocks are the source: each command line is classified here and
run in order (an ``eval report`` reads the run that the ``eval`` before it wrote), from a scratch
folder that links the repository's ``assets`` and ``benchmarks``. A command that needs
something this machine cannot have (an LLM server, RLBench data) carries a ``# needs ...``
comment in the README and is only checked for that marker. A new README command without an
entry in :data:`LIMITS` fails the test, so the README cannot drift from what runs.
"""

from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
NEEDS = re.compile(r"#\s*needs\b", re.I)

# Appended to a command (argparse keeps the last value of a repeated flag), keyed by the
# command's leading words; the longest matching key wins. None: run as written.
LIMITS: dict[str, list[str] | None] = {
    "dr build-library": ["--episodes-per-task", "1", "--tasks", "@seen1", "--no-progress"],
    "dr retrieve": None,
    "dr rollout": ["--max-steps", "1"],
    "dr eval": [
        "--tasks",
        "@unseen1",
        "--episodes",
        "1",
        "--seeds",
        "1",
        "--limit",
        "2",
        "--no-progress",
        "--no-figures",
    ],
    # Two worker processes each load the embedded model: one episode of one step shows it runs.
    "dr eval --grid components --seeds 3 --episodes 5 --k-sim 4": [
        *("--tasks", "@unseen1", "--episodes", "1", "--seeds", "1", "--limit", "1", "--max-steps", "1"),
        *("--no-progress", "--no-figures"),
    ],
    "dr eval report": None,
    "dr eval quality": ["--tasks", "@unseen1", "--episodes", "1"],
    "dr eval trace": None,
    "python3 benchmarks/bench_retrieval.py": ["--sizes", "1000", "--repeats", "2"],
    "python3 benchmarks/bench_sim.py": ["--seeds", "1", "--tasks", "@seen1"],
    "python3 benchmarks/bench_library_build.py": ["--episodes-per-task", "1", "--tasks", "@seen1"],
    "python3 benchmarks/bench_llm.py": ["--n", "1", "--steps", "1", "--demos", "1", "--only", "validity"],
    "python3 benchmarks/bench_llm_runtimes.py": ["--tokens", "200", "--repeat", "1"],
    "python3 benchmarks/bench_encoders.py": ["--images", "2"],
    "python3 benchmarks/bench_predictors.py": [
        "--tasks",
        "@unseen1",
        "--seeds",
        "1",
        "--llm-seeds",
        "1",
        "--max-steps",
        "2",
        "--predictors",
        "recompose",
    ],
    "python3 benchmarks/bench_dashboard.py": None,
    "python3 benchmarks/bench_constraints.py": ["--runs", "1", "--actions", "1"],
    "python3 benchmarks/bench_store_kill.py": ["--kills", "2"],
    # The CPU bomb runs until the limit: a short one still shows it is stopped there.
    "python3 benchmarks/bench_pickle_bombs.py": ["--seconds", "15"],
    "python3 benchmarks/bench_eval.py": ["--tasks", "@unseen1", "--episodes", "1", "--workers", "1"],
    "python3 -m dr_core.llm.probe": ["--tokens", "4"],
    "python3 benchmarks/bench_library_load.py": ["--repeat", "1"],
    "dr export-lerobot": ["--limit", "3"],
    "dr import-lerobot": None,
    "dr export-rerun": None,
    "python3 benchmarks/bench_rule_annotator.py": None,
    "python3 benchmarks/bench_lerobot_import.py": ["--episodes", "2", "--frames", "60", "--size", "32"],
}
SETUP_APP = "bash scripts/setup.sh app && .venv/bin/python app.py"
SETUP_TEST = "bash scripts/setup.sh test && .venv/bin/python -m pytest"


def readme_commands() -> list[tuple[str, str]]:
    """(command, trailing comment) of every line in the README's ``bash`` fences."""
    out: list[tuple[str, str]] = []
    in_bash, pending = False, ""
    for line in README.read_text().splitlines():
        s = line.strip()
        if s.startswith("```"):
            in_bash = (not in_bash) and s[3:].strip() in ("bash", "sh", "shell")
            continue
        if not in_bash or not s or s.startswith(("#", "source ")):
            continue
        if s.endswith("\\"):
            pending += s[:-1] + " "
            continue
        s, pending = pending + s, ""
        cmd, _, comment = s.partition("  #")
        out.append((cmd.strip(), comment.strip()))
    return out


def _key(cmd: str) -> str | None:
    keys = [k for k in LIMITS if cmd == k or cmd.startswith(k + " ")]
    return max(keys, key=len) if keys else None


def _runnable() -> list[tuple[str, str]]:
    return [(c, m) for c, m in readme_commands() if c not in (SETUP_APP, SETUP_TEST)]


def test_the_readme_has_exactly_the_two_setup_commands_and_ci_runs_the_test_one():
    cmds = [c for c, _ in readme_commands()]
    assert SETUP_APP in cmds and SETUP_TEST in cmds
    assert sum("scripts/setup.sh" in c for c in cmds) == 2
    ci = (ROOT / ".ci" / "run").read_text()
    assert SETUP_TEST in ci


def test_every_readme_command_is_runnable_here_or_marked():
    for cmd, comment in _runnable():
        if NEEDS.search("#" + comment):
            continue
        assert _key(cmd) is not None, (
            f"README command {cmd!r} has no small-limit entry in tests/test_readme.py LIMITS; "
            "add one, or mark it '# needs <what>' in the README"
        )


def make_scratch(tmp_path_factory, name: str) -> Path:
    """A folder to run README commands from: the repository's assets and benchmarks linked in."""
    d = tmp_path_factory.mktemp(name)
    (d / "assets").symlink_to(ROOT / "assets")
    (d / "benchmarks").symlink_to(ROOT / "benchmarks")
    return d


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return make_scratch(tmp_path_factory, "readme")


def _bin(name: str) -> list[str]:
    exe = Path(sys.executable).parent / name
    if name == "dr":
        return [str(exe)] if exe.exists() else [sys.executable, "-m", "dr_core"]
    return [sys.executable]


def _expand(args: list[str]) -> list[str]:
    from dr_core.envs import task_names

    subst = {"@seen1": task_names("seen")[0], "@unseen1": task_names("unseen")[0]}
    return [subst.get(a, a) for a in args]


def _env(scratch: Path) -> dict[str, str]:
    return {
        **os.environ,
        "XDG_CACHE_HOME": str(scratch / "cache"),  # the default library is copied here, not ~/.cache
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "PYTHONPATH": str(ROOT),
    }


BENCHMARK = "python3 benchmarks/"


def runnable_commands(benchmarks: bool) -> list[str]:
    """The README commands this machine runs: the benchmarks, or all the others (in order).

    The benchmarks need nothing another command writes, so they run from their own module
    (tests/test_readme_benchmarks.py), which pytest-xdist gives to another worker.
    """
    return [c for c, m in _runnable() if not NEEDS.search("#" + m) and c.startswith(BENCHMARK) == benchmarks]


@pytest.mark.slow
@pytest.mark.parametrize("cmd", runnable_commands(benchmarks=False))
def test_readme_command_runs(cmd, scratch):
    run_readme_command(cmd, scratch)


def run_readme_command(cmd: str, scratch: Path) -> None:
    key = _key(cmd)
    assert key is not None
    argv = shlex.split(cmd)
    prog, rest = argv[0], argv[1:]
    if prog == "dr":
        full = _bin("dr") + rest
    elif prog in ("python", "python3"):
        full = [sys.executable, *rest]
    else:
        pytest.fail(f"README command {cmd!r}: only dr and python commands are run by this test")
    full += _expand(LIMITS[key] or [])
    r = subprocess.run(full, cwd=scratch, env=_env(scratch), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{' '.join(full)}\nstdout:\n{r.stdout[-2000:]}\nstderr:\n{r.stderr[-3000:]}"
    assert "Traceback" not in r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_the_readme_app_command_serves_the_dashboard(scratch):
    """`.venv/bin/python app.py` (after set-up): the shipped library on 127.0.0.1, offline."""
    port, vport = _free_port(), _free_port()
    log = scratch / "app.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "app.py"), "--port", str(port), "--viser-port", str(vport)],
            cwd=ROOT,
            env={**_env(scratch), "HF_HUB_OFFLINE": "1"},
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.time() + 180
        while True:
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5).read().decode()
                break
            except OSError:
                assert proc.poll() is None, log.read_text()[-3000:]
                assert time.time() < deadline, "the dashboard did not answer in 180 s"
                time.sleep(1)
        assert "gradio" in page.lower()
        assert (scratch / "cache" / "decompose-recompose" / "library" / "library.db").is_file()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert "Traceback" not in log.read_text()
