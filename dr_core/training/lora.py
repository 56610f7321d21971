"""Low-rank adapters (LoRA) on a causal LM's attention projections, in plain torch.

W x + (alpha / r) * B A x, with W frozen, A (r x in) small random and B (out x r) zero, so
training starts from the untuned model exactly. Only A and B are trained and saved: a few MB
for SmolLM2-135M, where the full weights are 540 MB in float32.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def _torch():
    import torch

    return torch


class LoRALinear:
    """Factory for the adapter module (built lazily so importing this file needs no torch)."""

    @staticmethod
    def wrap(base: Any, rank: int, alpha: float, seed: int) -> Any:
        torch = _torch()
        nn = torch.nn

        class _LoRA(nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.base = base
                for p in self.base.parameters():
                    p.requires_grad_(False)
                g = torch.Generator().manual_seed(seed)
                self.lora_a = nn.Parameter(
                    torch.randn(rank, base.in_features, generator=g) / base.in_features**0.5
                )
                self.lora_b = nn.Parameter(torch.zeros(base.out_features, rank))
                self.scale = alpha / rank

            def forward(self, x):
                return self.base(x) + (x @ self.lora_a.T @ self.lora_b.T) * self.scale

        return _LoRA()


def add_lora(
    model: Any,
    *,
    rank: int = 8,
    alpha: float = 16.0,
    targets: Sequence[str] = ("q_proj", "v_proj"),
    seed: int = 0,
) -> list[str]:
    """Replace every Linear named in ``targets`` by its adapted version; returns their names."""
    torch = _torch()
    for p in model.parameters():
        p.requires_grad_(False)
    names = []
    for name, module in list(model.named_modules()):
        for child_name, child in list(module.named_children()):
            if child_name in targets and isinstance(child, torch.nn.Linear):
                setattr(module, child_name, LoRALinear.wrap(child, rank, alpha, seed + len(names)))
                names.append(f"{name}.{child_name}" if name else child_name)
    if not names:
        raise ValueError(f"no Linear layer named {list(targets)} in the model")
    return names


def lora_state(model: Any) -> dict[str, np.ndarray]:
    """The adapters' weights by parameter name (what a training run ships)."""
    return {n: p.detach().cpu().numpy() for n, p in model.named_parameters() if "lora_" in n}


def load_lora_state(model: Any, state: dict[str, np.ndarray]) -> None:
    torch = _torch()
    params = dict(model.named_parameters())
    missing = sorted(set(state) - set(params))
    if missing:
        raise ValueError(f"adapter weights for unknown parameters: {missing[:3]}")
    with torch.no_grad():
        for n, v in state.items():
            params[n].copy_(torch.from_numpy(v))
