"""A run directory: ``run.db`` (SQLite) with the run's config and one row per finished episode.

Layout::

    RUN_DIR/run.db                   runs + episodes (traces as JSON)
    RUN_DIR/episodes/<task>.json     the stored initial states of the test episodes
    RUN_DIR/llm/<method>/<task>/<episode>-s<seed>.jsonl   recorded LLM replies
    RUN_DIR/report.md, report.json, figures/*.html

Each episode is committed as it finishes, so an interrupted run loses only the episodes in
flight; ``resume`` skips what is stored (episodes that failed inside the harness are retried).
"""

from __future__ import annotations

import json
import re
import sqlite3
import stat
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from dr_core.evaluation.exceptions import EvalError
from dr_core.evaluation.protocol import EvalConfig

HARNESS_ERROR = "harness_error"  # the episode raised inside the harness: retried on resume

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    created REAL NOT NULL,
    config_json TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    code_version TEXT NOT NULL,
    methods_json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    run INTEGER NOT NULL REFERENCES runs(id),
    method TEXT NOT NULL,
    task TEXT NOT NULL,
    episode INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    env_seed INTEGER NOT NULL,
    variation INTEGER,
    success INTEGER NOT NULL,
    outcome TEXT NOT NULL,
    reason TEXT NOT NULL,
    steps INTEGER NOT NULL,
    trace_json TEXT NOT NULL,
    wall_s REAL NOT NULL,
    code_version TEXT NOT NULL,
    finished REAL NOT NULL,
    PRIMARY KEY (run, method, task, episode, seed)
);
"""


@lru_cache(maxsize=1)
def code_version() -> str:
    """``dr_core.__version__``, plus ``git describe`` of the checkout where there is one."""
    import dr_core

    version = dr_core.__version__
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=Path(dr_core.__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        if out.returncode == 0 and out.stdout.strip():
            version += f"+{out.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    return version


@dataclass(frozen=True, kw_only=True)
class EpisodeRow:
    """One finished episode of one method at one evaluation seed."""

    method: str
    task: str
    episode: int
    seed: int
    env_seed: int
    variation: int | None
    success: bool
    outcome: str
    reason: str
    steps: int
    wall_s: float
    trace: dict[str, Any]

    @property
    def key(self) -> tuple[str, str, int, int]:
        return (self.method, self.task, self.episode, self.seed)

    def to_dict(self, with_trace: bool = True) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "trace"}
        if with_trace:
            d["trace"] = self.trace
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeRow:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})


def _diff(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


APPLICATION_ID = 0x44527275  # "DRru" in run.db's header: a D&R run database
_COLUMNS = {  # the tables and columns every run.db holds (see _SCHEMA)
    "runs": {"id", "created", "config_json", "config_hash", "code_version", "methods_json"},
    "episodes": {
        "run",
        "method",
        "task",
        "episode",
        "seed",
        "env_seed",
        "variation",
        "success",
        "outcome",
        "reason",
        "steps",
        "trace_json",
        "wall_s",
        "code_version",
        "finished",
    },
}


def check_run_file(db: Path) -> Path:
    """``db`` resolved, when it is a regular file whose SQLite side files a reader may write.

    A reader of a WAL database writes its ``-shm`` file (and may create ``-wal``), so a side
    file that is a link to another file would be written through; SQLite itself refuses a
    symbolic link there, and this refuses a hard link or anything that is not a plain file."""
    real = db.resolve()
    if not real.is_file():
        raise EvalError(f"{db} is not a regular file, so not a run database (dr eval writes run.db)")
    for suffix in ("-wal", "-shm"):
        side = real.with_name(real.name + suffix)
        try:
            st = side.lstat()
        except FileNotFoundError:
            continue
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            raise EvalError(
                f"{side} is a link or not a plain file; a run database's side files are plain "
                "files that belong to it alone (remove it if no dr eval is running)"
            )
    return real


def check_run_schema(conn: sqlite3.Connection, db: Path, *, tables_may_be_in_wal: bool = False) -> None:
    """Refuse a database that is not a D&R run: another application id, or missing tables.
    ``tables_may_be_in_wal``: an empty schema passes (``conn`` reads the main file only, and a
    run being written may hold its first commits in the WAL)."""
    app_id = int(conn.execute("PRAGMA application_id").fetchone()[0])
    if app_id not in (0, APPLICATION_ID):  # 0: runs stored before the id was written
        raise EvalError(
            f"{db} belongs to another application (SQLite application id {app_id:#x}); "
            f"a D&R run database has {APPLICATION_ID:#x}. It was left unchanged"
        )
    if tables_may_be_in_wal and conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0] == 0:
        return
    for table, wanted in _COLUMNS.items():
        have = {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}
        if not wanted <= have:
            missing = ", ".join(sorted(wanted - have))
            raise EvalError(
                f"{db} is an SQLite database but not a D&R run database (table {table} lacks "
                f"{missing}); dr eval --out DIR makes one. It was left unchanged"
            )


def _peek_schema(real: Path, db: Path) -> None:
    """Check the schema from the main file alone (SQLite ``immutable``: no lock, no side file),
    so a foreign WAL database is refused without a ``-shm`` or ``-wal`` made beside it."""
    try:
        peek = sqlite3.connect(f"{real.as_uri()}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error:
        return  # the locked open that follows reports it
    try:
        wal = real.with_name(real.name + "-wal").exists()
        check_run_schema(peek, db, tables_may_be_in_wal=wal)
    except sqlite3.DatabaseError:
        pass  # not a database, or a page torn by a concurrent checkpoint: the locked open decides
    finally:
        peek.close()


class RunStore:
    """The SQLite store of one run directory (one run per directory)."""

    def __init__(self, run_dir: str | Path, conn: sqlite3.Connection, run_id: int):
        self.run_dir = Path(run_dir)
        self._conn = conn
        self.run_id = run_id

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def create(
        cls, run_dir: str | Path, config: EvalConfig, methods: list[dict[str, Any]], *, resume: bool = False
    ) -> RunStore:
        """Start a run in ``run_dir``, or with ``resume`` continue the one there (same config).
        An existing ``run.db`` is checked read-only first: a file that is not a D&R run database
        is refused unchanged."""
        run_dir = Path(run_dir)
        db = run_dir / "run.db"
        if db.exists() and db.stat().st_size > 0:  # zero bytes: a start that died before the schema
            with cls.open(run_dir) as old_store:
                old = old_store.config()
                n = old_store.count()
            if old.config_hash() != config.config_hash():
                raise EvalError(
                    f"{run_dir} holds a run with other settings (differ: "
                    f"{', '.join(_diff(old.to_dict(), config.to_dict()))}); pick another --out"
                )
            if not resume and n:
                raise EvalError(
                    f"{run_dir} already holds {n} finished episode(s) of this run; pass --resume to "
                    "continue it or pick another --out"
                )
            conn = cls._connect(check_run_file(db))  # the checked file, not what a link names now
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            row = conn.execute("SELECT id FROM runs ORDER BY id LIMIT 1").fetchone()
            return cls(run_dir, conn, int(row[0]))
        run_dir.mkdir(parents=True, exist_ok=True)
        conn = cls._connect(db)
        with conn:
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            cur = conn.execute(
                "INSERT INTO runs (created, config_json, config_hash, code_version, methods_json) "
                "VALUES (?, ?, ?, ?, ?)",
                (
                    time.time(),
                    json.dumps(config.to_dict(), sort_keys=True),
                    config.config_hash(),
                    code_version(),
                    json.dumps(methods),
                ),
            )
        return cls(run_dir, conn, int(cur.lastrowid))

    @classmethod
    def open(cls, run_dir: str | Path) -> RunStore:
        """An existing run directory, read-only (the error says what a run directory holds).

        Nothing is written to ``run.db``: it is opened with SQLite's ``mode=ro`` and checked to
        be a D&R run database (its application id and tables) before any row is read."""
        run_dir = Path(run_dir)
        db = run_dir / "run.db"
        if not db.exists():
            raise EvalError(
                f"{run_dir} is not a run directory (no run.db); start one with `dr eval --out DIR`"
            )
        real = check_run_file(db)
        _peek_schema(real, db)
        try:
            conn = sqlite3.connect(f"{real.as_uri()}?mode=ro", uri=True, timeout=30)
        except sqlite3.Error as e:
            raise EvalError(f"cannot read {db}: {e}") from None
        try:
            check_run_schema(conn, db)
            row = conn.execute("SELECT id FROM runs ORDER BY id LIMIT 1").fetchone()
        except sqlite3.Error as e:
            conn.close()
            raise EvalError(f"cannot read {db}: {e}") from None
        except EvalError:
            conn.close()
            raise
        if row is None:
            conn.close()
            raise EvalError(f"{db} holds no run")
        return cls(run_dir, conn, int(row[0]))

    @staticmethod
    def _connect(db: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(db, timeout=30)
        conn.execute("PRAGMA journal_mode=WAL")  # readers (a report, the dashboard) never block the run
        conn.executescript(_SCHEMA)
        return conn

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- the run ------------------------------------------------------------------------------
    def _run_row(self) -> tuple[str, str, str, str, float]:
        return self._conn.execute(
            "SELECT config_json, config_hash, code_version, methods_json, created FROM runs WHERE id = ?",
            (self.run_id,),
        ).fetchone()

    def config(self) -> EvalConfig:
        return EvalConfig.from_dict(json.loads(self._run_row()[0]))

    def info(self) -> dict[str, Any]:
        cfg, digest, version, methods, created = self._run_row()
        return {
            "config": json.loads(cfg),
            "config_hash": digest,
            "code_version": version,
            "methods": json.loads(methods),
            "created": created,
        }

    # -- episodes -----------------------------------------------------------------------------
    def add(self, row: EpisodeRow) -> None:
        """Store (or replace) one episode, committed at once."""
        with self._conn:
            self._conn.execute(
                "INSERT OR REPLACE INTO episodes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    self.run_id,
                    row.method,
                    row.task,
                    row.episode,
                    row.seed,
                    row.env_seed,
                    row.variation,
                    int(row.success),
                    row.outcome,
                    row.reason,
                    row.steps,
                    json.dumps(row.trace),
                    row.wall_s,
                    code_version(),
                    time.time(),
                ),
            )

    def finished(self) -> set[tuple[str, str, int, int]]:
        """Keys (method, task, episode, seed) that resume skips."""
        rows = self._conn.execute(
            "SELECT method, task, episode, seed FROM episodes WHERE run = ? AND outcome != ?",
            (self.run_id, HARNESS_ERROR),
        )
        return {(m, t, int(e), int(s)) for m, t, e, s in rows}

    def count(self) -> int:
        return int(
            self._conn.execute("SELECT COUNT(*) FROM episodes WHERE run = ?", (self.run_id,)).fetchone()[0]
        )

    def rows(self, *, with_trace: bool = False, method: str | None = None) -> Iterator[EpisodeRow]:
        cols = "method, task, episode, seed, env_seed, variation, success, outcome, reason, steps, wall_s"
        sql = f"SELECT {cols}, {'trace_json' if with_trace else 'NULL'} FROM episodes WHERE run = ?"
        args: list[Any] = [self.run_id]
        if method is not None:
            sql += " AND method = ?"
            args.append(method)
        for r in self._conn.execute(sql + " ORDER BY method, task, episode, seed", args):
            yield EpisodeRow(
                method=r[0],
                task=r[1],
                episode=int(r[2]),
                seed=int(r[3]),
                env_seed=int(r[4]),
                variation=r[5],
                success=bool(r[6]),
                outcome=r[7],
                reason=r[8],
                steps=int(r[9]),
                wall_s=float(r[10]),
                trace=json.loads(r[11]) if r[11] else {},
            )

    def metrics(self) -> list[dict[str, Any]]:
        """Every row's key and the small ``metrics`` dict of its trace (plan quality, demos in
        the prompt, action digest), read without loading whole traces."""
        out = []
        sql = (
            "SELECT method, task, episode, seed, json_extract(trace_json, '$.metrics') FROM episodes "
            "WHERE run = ? ORDER BY method, task, episode, seed"
        )
        for m, t, e, sd, js in self._conn.execute(sql, (self.run_id,)):
            out.append({"method": m, "task": t, "episode": int(e), "seed": int(sd), **json.loads(js or "{}")})
        return out

    def trace(self, method: str, task: str, episode: int, seed: int) -> dict[str, Any]:
        """One episode's full trace (EpisodeResult.to_dict()); the error names what is stored."""
        r = self._conn.execute(
            "SELECT trace_json FROM episodes WHERE run = ? AND method = ? AND task = ? AND episode = ? "
            "AND seed = ?",
            (self.run_id, method, task, episode, seed),
        ).fetchone()
        if r is None:
            methods = sorted({m for (m, *_) in self.finished()})
            raise EvalError(
                f"no episode {method}/{task}/{episode}/seed {seed} in {self.run_dir}; methods: "
                f"{', '.join(methods) or 'none yet'}"
            )
        return json.loads(r[0])


def record_path(run_dir: str | Path, method: str, task: str, episode: int, seed: int) -> Path:
    """Where an episode's LLM replies are recorded: one file per episode, so parallel workers
    never append to the same file."""
    safe = method.replace("/", "_").replace(":", "_").replace("=", "-")
    safe = re.sub(r"[^A-Za-z0-9_.+-]+", "_", safe).strip("_")  # "x (oracle plan)" -> x_oracle_plan
    return Path(run_dir) / "llm" / safe / task / f"{episode:03d}-s{seed}.jsonl"
