"""``train_embedded``: meta-train the embedded SmolLM2 for in-context recomposition (LoRA, CPU).

The loss is the reply's tokens only (the expert's action list) given the chat-formatted prompt,
exactly the text the model sees at inference. Every ``eval_every`` steps the mean loss over the
validation episodes (held-out seen tasks: leave-one-task-out) is logged, so a run gives its
validation curve. Everything a rerun needs (recipe, seed, steps, time) is written beside the
adapter weights.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.training.lora import add_lora, lora_state
from dr_core.training.recipe import RecipeError, TrainingEpisode, TrainingRecipe, training_episodes


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    steps: int = 200
    lr: float = 2e-4
    rank: int = 8
    alpha: float = 16.0
    max_tokens: int = 1536  # longer episodes are skipped, not cut (a cut prompt is not one we serve)
    eval_every: int = 25
    validation_episodes: int = 16  # a fixed, small set: one pass is a few seconds per episode on CPU
    threads: int | None = None
    recipe: TrainingRecipe = field(default_factory=lambda: TrainingRecipe(validation_tasks=("turn_tap",)))

    def __post_init__(self) -> None:
        if self.steps < 1 or self.lr <= 0 or self.rank < 1 or self.eval_every < 1:
            raise RecipeError(
                f"need steps >= 1, lr > 0, rank >= 1, eval_every >= 1; got steps={self.steps} "
                f"lr={self.lr} rank={self.rank} eval_every={self.eval_every}"
            )


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    train_episodes: int
    validation_episodes: int
    skipped_long: int
    curve: tuple[tuple[int, float], ...]  # (step, mean validation loss)
    seconds: float


def _load_base() -> tuple[Any, Any]:
    """A private copy of the embedded model (the serving cache's copy must stay untouched)."""
    import torch

    from dr_core.llm.embedded import smollm2_gguf_path
    from dr_core.llm.transformers_local import from_pretrained

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    path = smollm2_gguf_path()
    return from_pretrained(str(path.parent), path.name, torch.float32)


def encode(tok: Any, ep: TrainingEpisode) -> tuple[list[int], int]:
    """Token ids of prompt + reply, and where the reply starts (the loss covers the reply)."""
    from dr_core.llm.base import system_user
    from dr_core.llm.transformers_local import render_chat

    prompt = render_chat(tok, system_user(ep.system, ep.user))
    p = tok(prompt, add_special_tokens=False)["input_ids"]
    r = tok(ep.target + (tok.eos_token or ""), add_special_tokens=False)["input_ids"]
    return p + r, len(p)


def _loss(model: Any, ids: list[int], start: int) -> Any:
    import torch

    x = torch.tensor([ids])
    labels = x.clone()
    labels[0, :start] = -100
    return model(input_ids=x, labels=labels).loss


def train_embedded(
    demos: Sequence[Any],
    config: TrainConfig,
    out_dir: str | Path,
    *,
    log: Callable[[str], None] = print,
    base: tuple[Any, Any] | None = None,
    command: str = "",
    codec: Any = None,
) -> TrainResult:
    """Train adapters on ``demos`` (seen tasks only); ``base``: (model, tokenizer) to adapt in
    place instead of a fresh copy of the embedded SmolLM2."""
    import torch

    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.recipe.seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if codec is None:
        raise RecipeError("train_embedded needs the library's codec (Library.codec): its actions' voxel grid")
    episodes = list(
        training_episodes(demos, config.recipe, codec)
    )  # a bad recipe fails before the model loads
    model, tok = base if base is not None else _load_base()
    encoded = [(e, *encode(tok, e)) for e in episodes]
    keep = [x for x in encoded if len(x[1]) <= config.max_tokens]
    train = [x for x in keep if x[0].split == "train"]
    val = [x for x in keep if x[0].split == "validation"][: config.validation_episodes]
    if not train:
        raise RecipeError(f"no training episode fits in {config.max_tokens} tokens; raise max_tokens")
    add_lora(model, rank=config.rank, alpha=config.alpha, seed=config.recipe.seed)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=config.lr)
    rng = np.random.default_rng(config.recipe.seed)

    def validation_loss() -> float:
        model.eval()
        with torch.no_grad():
            v = [float(_loss(model, ids, start)) for _, ids, start in val]
        model.train()
        return float(np.mean(v)) if v else float("nan")

    curve = [(0, validation_loss())]
    log(f"step 0: validation loss {curve[-1][1]:.3f} ({len(train)} train / {len(val)} validation episodes)")
    model.train()
    for step in range(1, config.steps + 1):
        _, ids, start = train[int(rng.integers(len(train)))]
        loss = _loss(model, ids, start)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % config.eval_every == 0 or step == config.steps:
            curve.append((step, validation_loss()))
            log(f"step {step}: train loss {loss.item():.3f}, validation loss {curve[-1][1]:.3f}")
    seconds = time.perf_counter() - t0
    np.savez(out / "lora.npz", **lora_state(model))
    record = {
        "command": command,  # how to redo the run (the CLI passes its own)
        "library": {"demos": len(demos), "tasks": sorted({d.task for d in demos}), "codec": repr(codec)},
        "recipe": config.recipe.to_dict(),
        "train": {k: v for k, v in asdict(config).items() if k != "recipe"},
        "episodes": {"train": len(train), "validation": len(val), "skipped_long": len(encoded) - len(keep)},
        "validation_tasks": list(config.recipe.validation_tasks),
        "curve": curve,
        "seconds": round(seconds, 1),
        "threads": torch.get_num_threads(),
    }
    (out / "train.json").write_text(json.dumps(record, indent=2))
    return TrainResult(out, len(train), len(val), len(encoded) - len(keep), tuple(curve), seconds)
