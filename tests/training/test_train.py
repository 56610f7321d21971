"""LoRA meta-training end to end on a tiny Llama (the real torch/transformers path, seconds)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from dr_core.training import RecipeError, TrainingRecipe  # noqa: E402
from dr_core.training.lora import add_lora, load_lora_state, lora_state  # noqa: E402
from dr_core.training.train import TrainConfig, train_embedded  # noqa: E402

_spec = importlib.util.spec_from_file_location(
    "tiny_models", Path(__file__).parents[1] / "llm" / "tiny_models.py"
)
tiny_models = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tiny_models)


@pytest.fixture
def tiny(tmp_path):
    from transformers import AutoModelForCausalLM, AutoTokenizer

    folder = tiny_models.build_tiny_llama(tmp_path / "tiny")
    return AutoModelForCausalLM.from_pretrained(folder), AutoTokenizer.from_pretrained(folder)


def test_adapters_start_as_the_untuned_model_and_round_trip(tiny):
    model, _ = tiny
    x = torch.tensor([[1, 2, 3, 4]])
    before = model(input_ids=x).logits.detach()
    names = add_lora(model, rank=2, alpha=4)
    assert names and all(n.endswith(("q_proj", "v_proj")) for n in names)
    assert torch.allclose(model(input_ids=x).logits, before)  # B = 0: exactly the base model
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    assert trainable and all("lora_" in n for n in trainable)
    state = {k: v + 0.01 for k, v in lora_state(model).items()}
    load_lora_state(model, state)
    assert all(np.allclose(lora_state(model)[k], v) for k, v in state.items())


def test_training_lowers_the_loss_and_records_its_recipe(tiny, tmp_path):
    from dr_core.data.paths import shipped_library_path
    from dr_core.data.store import load_library

    library = load_library(shipped_library_path())
    demos = list(library.demos)
    recipe = TrainingRecipe(k_sim=1, k_cov=0, seed=3, validation_tasks=("turn_tap",))
    cfg = TrainConfig(
        steps=12, lr=5e-3, rank=4, max_tokens=2048, eval_every=6, validation_episodes=2, recipe=recipe
    )
    result = train_embedded(demos, cfg, tmp_path / "run", base=tiny, log=lambda _: None, codec=library.codec)
    assert result.train_episodes > 0 and result.validation_episodes == 2
    (step0, loss0), (step_n, loss_n) = result.curve[0], result.curve[-1]
    assert step0 == 0 and step_n == 12 and loss_n < loss0
    record = json.loads((tmp_path / "run" / "train.json").read_text())
    assert record["recipe"]["validation_tasks"] == ["turn_tap"] and record["train"]["steps"] == 12
    assert record["curve"][0][0] == 0 and record["seconds"] > 0
    assert record["library"]["demos"] == len(demos) and "turn_tap" in record["library"]["tasks"]
    assert record["recipe"]["style"] == "relative"  # the embedded model's prompt, by default
    assert set(np.load(tmp_path / "run" / "lora.npz").files) == set(lora_state(tiny[0]))


def test_bad_training_settings_say_what_is_valid():
    with pytest.raises(RecipeError, match="need steps >= 1"):
        TrainConfig(steps=0)
