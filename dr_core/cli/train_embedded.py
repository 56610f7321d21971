"""``dr train-embedded``: meta-train the embedded model for in-context recomposition.

    dr train-embedded --steps 200 --out runs/train-embedded

Trains LoRA adapters of SmolLM2-135M on leave-one-task-out episodes of the library's seen tasks
(see :mod:`dr_core.training`) on CPU, and writes ``lora.npz`` and ``train.json`` (recipe, seed,
steps, time, validation curve). The embedded backend serves the shipped adapters by default
(``dr_core/llm/adapters/smollm2-dr``); ``--llm-model <out>`` serves a run's own.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dr_core.recompose.prompting import PROMPT_STYLES
from dr_core.training.recipe import TrainingRecipe


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-embedded", help="meta-train the embedded LLM (LoRA) on seen-task episodes")
    p.add_argument(
        "--library", type=Path, default=None, help="library of seen tasks (default: the shipped one)"
    )
    p.add_argument("--out", type=Path, default=Path("runs/train-embedded"))
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--rank", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    recipe = TrainingRecipe()  # its defaults: the embedded preset's prompt and demo counts
    p.add_argument("--k-sim", type=int, default=recipe.k_sim)
    p.add_argument("--k-cov", type=int, default=recipe.k_cov)
    p.add_argument(
        "--style",
        default=recipe.style,
        choices=PROMPT_STYLES,
        help=f"prompt style of the episodes (default {recipe.style}: the embedded model's compact "
        "prompt; skill_augmented; xicm)",
    )
    p.add_argument("--max-tokens", type=int, default=1536)
    p.add_argument("--eval-every", type=int, default=25)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument(
        "--validation-tasks",
        default="turn_tap",
        help="comma-separated seen tasks held out (never in a training prompt) for the validation curve",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dr_core.data.paths import shipped_library_path
    from dr_core.data.store import load_library
    from dr_core.training.train import TrainConfig, train_embedded

    recipe = TrainingRecipe(
        k_sim=args.k_sim,
        k_cov=args.k_cov,
        style=args.style,
        seed=args.seed,
        validation_tasks=tuple(t.strip() for t in args.validation_tasks.split(",") if t.strip()),
    )
    config = TrainConfig(
        steps=args.steps,
        lr=args.lr,
        rank=args.rank,
        max_tokens=args.max_tokens,
        eval_every=args.eval_every,
        threads=args.threads,
        recipe=recipe,
    )
    library = load_library(args.library or shipped_library_path())
    demos = list(library.demos)
    # The command that redoes this run, every setting spelt out (the library as <library> when
    # it is the shipped one, so the record reads the same on every machine).
    command = (
        f"dr train-embedded --library {args.library or '<shipped>'} --steps {args.steps} --lr {args.lr} "
        f"--rank {args.rank} --seed {args.seed} --k-sim {args.k_sim} --k-cov {args.k_cov} "
        f"--style {args.style} --max-tokens {args.max_tokens} --eval-every {args.eval_every} "
        f"--validation-tasks {','.join(recipe.validation_tasks)}"
    )
    result = train_embedded(demos, config, args.out, command=command, codec=library.codec)
    print(
        f"{result.train_episodes} train / {result.validation_episodes} validation episodes "
        f"({result.skipped_long} longer than {args.max_tokens} tokens skipped), {config.steps} steps in "
        f"{result.seconds:.0f} s; validation loss {result.curve[0][1]:.3f} -> {result.curve[-1][1]:.3f}; "
        f"adapters in {result.out_dir / 'lora.npz'}"
    )
    return 0
