"""The backend flags (LLM, encoder, planner) that ``dr rollout``, ``dr eval`` and the dashboard
(``app.py``) share, declared once, and the :class:`~dr_core.run_config.RunConfig` that a
command's flags declare (:func:`run_from_args`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dr_core.config import DRConfig
from dr_core.llm.embedded import RUNTIMES
from dr_core.llm.recording import RECORD_MODES
from dr_core.methods import llm_settings
from dr_core.recompose.prompting import PROMPT_STYLES
from dr_core.run_config import PLANNERS, RunConfig


def add_backend_arguments(
    p: argparse.ArgumentParser, *, replies: bool = True, prompt_style: bool = True
) -> None:
    """The backend flags; ``replies`` adds ``--record``/``--record-mode`` (a file of recorded
    LLM replies), ``prompt_style`` adds ``--prompt-style``."""
    g = p.add_argument_group("backends")
    g.add_argument(
        "--llm", default="embedded", help="embedded (default, offline), llama-cpp, transformers, openai"
    )
    g.add_argument(
        "--llm-model",
        help="model id or local folder (transformers), .gguf file (llama-cpp), served name (openai); "
        "embedded: tuned (default, the shipped LoRA adapter), untuned, or a dr train-embedded --out folder",
    )
    g.add_argument(
        "--llm-runtime",
        default="auto",
        choices=RUNTIMES,
        help="runtime of the embedded model (auto: llama.cpp when installed, else transformers)",
    )
    g.add_argument("--llm-base-url", help="OpenAI-compatible endpoint, e.g. http://127.0.0.1:8000/v1")
    if replies:
        g.add_argument(
            "--record", type=Path, help="record LLM replies to (or replay them from) this .jsonl file"
        )
        g.add_argument(
            "--record-mode",
            default="auto",
            choices=RECORD_MODES,
            help="auto: replay what is recorded, ask the model otherwise; replay: never ask the model",
        )
    g.add_argument(
        "--encoder",
        default="efficientnet-lite0",
        help="visual encoder: efficientnet-lite0 (default), dinov3[:PATH], dinov2, clip, none",
    )
    g.add_argument(
        "--planner",
        default="llm",
        choices=PLANNERS,
        help="llm (default): the planning agent on the LLM, with the nearest library demos as "
        "examples; expert: the ORACLE PLAN, the scripted expert's own labels for this episode "
        "(an upper bound no real planner has; reports mark it 'oracle plan')",
    )
    if prompt_style:
        g.add_argument(
            "--prompt-style",
            default=None,
            choices=PROMPT_STYLES,
            help="ICL prompt: skill_augmented (the paper, sec. 3.4) or xicm (X-ICM's exact strings: "
            "its system prompt and ['instruction': l, {obj: [x, y, z]}]>[[...]] lines, no other "
            "field); default: by ablation (sa-icl skill_augmented, bs/ddl/cdl xicm)",
        )


def run_from_args(args: argparse.Namespace, *, isolation: str = "none") -> RunConfig:
    """The run that a command's parsed flags declare: the backend flags, and where the command
    has them ``--predictor``, ``--ablation``, ``--prompt-style`` and the hyperparameters
    (``--config`` and its flags). ``isolation="auto"`` (the dashboard's) runs native runtimes in
    a worker process, so a crash there cannot stop the server."""
    llm = llm_settings(
        args.llm,
        model=args.llm_model,
        base_url=args.llm_base_url,
        runtime=args.llm_runtime,
        isolation=isolation,
        record_path=getattr(args, "record", None),
        record_mode=getattr(args, "record_mode", "auto"),
    )
    predictor = {
        key: getattr(args, flag)
        for flag, key in (("predictor", "kind"), ("ablation", "ablation"), ("prompt_style", "prompt_style"))
        if getattr(args, flag, None) is not None
    }
    run = RunConfig(llm=llm, encoder=args.encoder, planner=args.planner, predictor=predictor)
    if hasattr(args, "config"):
        run = run.with_dr_config(DRConfig.from_cli(args))
    return run
