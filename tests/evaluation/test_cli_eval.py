"""`dr eval` end to end with the recomposer (no model), and its error messages."""

from __future__ import annotations

import json

import pytest

from dr_core.cli import main


def args(library, out, *extra):
    return [
        "eval", "--library", str(library), "--out", str(out), "--tasks", "close_drawer",
        "--seeds", "1", "--episodes", "1", "--max-steps", "4", "--predictor", "recompose",
        "--planner", "expert", "--encoder", "none", "--no-progress", *extra,
    ]  # fmt: skip


def test_run_report_resume_and_trace(shipped_copy, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(args(shipped_copy, out)) == 0
    text = capsys.readouterr().out
    assert "| Method | Plan | close_drawer | L-1 | L-2 | All |" in text
    assert "| recompose/cdl | **oracle plan** |" in text and "planner `expert` (oracle plan" in text
    assert "3 episode(s) run, 0 already stored, 0 left" in text
    assert (out / "report.md").read_text().startswith("# Evaluation: grid `components`")
    report = json.loads((out / "report.json").read_text())
    assert [m["name"] for m in report["methods"]] == ["recompose/bs", "recompose/ddl", "recompose/cdl"]
    assert (out / "figures" / "per_task.html").exists() and (out / "figures" / "ablation.html").exists()
    assert (out / "figures" / "plotly.min.js").exists()  # the HTML figures open offline

    assert main(args(shipped_copy, out)) == 2
    assert "already holds 3 finished episode(s) of this run; pass --resume" in capsys.readouterr().err
    assert main(args(shipped_copy, out, "--resume")) == 0
    assert "0 episode(s) run, 3 already stored" in capsys.readouterr().out
    assert main(args(shipped_copy, out, "--resume", "--seeds", "2")) == 2
    assert "other settings (differ: seeds)" in capsys.readouterr().err

    assert main(["eval", "report", str(out), "--no-figures"]) == 0
    assert "| recompose/bs |" in capsys.readouterr().out
    assert main(["eval", "trace", str(out), "recompose/ddl", "close_drawer", "0", "0"]) == 0
    trace = json.loads(capsys.readouterr().out)
    assert trace["task"] == "close_drawer" and trace["decisions"][0]["retrieval"]["selection"] == "dynamic"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--grid", "huge"], "unknown grid 'huge'; valid: components, demos, coverage, kcov, encoder, llm"),
        (["--predictor", "vla"], "unknown predictor 'vla'; valid: icl, recompose"),
        (["--tasks", "nope"], "unknown task or split 'nope'; splits: seen, unseen, unseen_l1"),
        (["--grid", "demos", "--values", "1,x"], "grid 'demos' takes integers 0..100, got 'x'"),
        (["--record", "r.jsonl"], "records LLM replies into RUN_DIR/llm itself; drop --record"),
        (["--workers", "0"], "workers must be an integer >= 1, got 0"),
    ],
)
def test_bad_input_names_what_is_valid(shipped_copy, tmp_path, capsys, extra, message):
    assert main(args(shipped_copy, tmp_path / "run", *extra)) == 2
    assert message in capsys.readouterr().err


def test_missing_out_and_bad_run_dir(tmp_path, capsys):
    assert main(["eval", "--tasks", "close_drawer"]) == 2
    assert "--out RUN_DIR is required" in capsys.readouterr().err
    assert main(["eval", "report", str(tmp_path)]) == 2
    assert "is not a run directory (no run.db)" in capsys.readouterr().err
