"""LoRA adapters of the embedded model (``dr train-embedded`` output), merged for serving.

An adapter is ``<dir>/lora.npz`` (per adapted projection ``model.layers.N.self_attn.P.lora_a``,
rank x in, and ``...lora_b``, out x rank, P in q_proj / v_proj) with ``<dir>/train.json``
(``"train": {"rank", "alpha"}``). The served weight is ``W + (alpha / rank) * B @ A``.

- llama.cpp: :func:`merge_into_gguf` writes a copy of the GGUF whose ``attn_q`` / ``attn_v``
  tensors are de-quantised, get the delta and are stored as F32; every other tensor and
  every metadata field is copied byte for byte. :func:`tuned_gguf_path` keeps that file in
  the user cache.
- transformers: :func:`merge_into_torch` adds the deltas to a loaded model's Linear weights.

The tuned adapter ships as package data in ``dr_core/llm/adapters/smollm2-dr/`` (that folder
holds data only; this module is what ``dr_core.llm.adapters`` imports).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.llm.exceptions import BackendUnavailableError, LLMConfigError

SHIPPED_NAME = "smollm2-dr"
PROJECTIONS = ("q_proj", "v_proj")
_KEY = re.compile(r"^model\.layers\.(\d+)\.self_attn\.(q_proj|v_proj)\.lora_(a|b)$")
_KEY_FORM = "model.layers.<N>.self_attn.<q_proj|v_proj>.lora_<a|b>"
# The GGUF tensor of each HF projection (llama.cpp's names).
_GGUF_TENSOR = {"q_proj": "attn_q", "v_proj": "attn_v"}


@dataclass(frozen=True)
class LoraAdapter:
    """A loaded adapter. ``digest``: sha256 (16 hex digits) of the npz bytes and the scale,
    so two adapters that serve differently never share a cache file or a model name."""

    path: Path  # the lora.npz
    rank: int
    alpha: float
    tensors: Mapping[str, np.ndarray] = field(repr=False, compare=False)
    digest: str

    @property
    def scale(self) -> float:
        return self.alpha / self.rank

    def targets(self) -> list[tuple[int, str]]:
        """(layer, projection) of every adapted weight, in layer order."""
        found = {(int(m[1]), m[2]) for k in self.tensors if (m := _KEY.match(k))}
        return sorted(found)

    def delta(self, layer: int, proj: str) -> np.ndarray:
        """``scale * B @ A`` in HF layout (out x in), float32."""
        prefix = f"model.layers.{layer}.self_attn.{proj}"
        a = self.tensors[f"{prefix}.lora_a"].astype(np.float32)
        b = self.tensors[f"{prefix}.lora_b"].astype(np.float32)
        return (np.float32(self.scale) * (b @ a)).astype(np.float32)


def load_adapter(path: str | Path) -> LoraAdapter:
    """The adapter in a ``dr train-embedded`` output folder, or in a ``lora.npz`` file (its
    ``train.json`` beside it)."""
    p = Path(path).expanduser()
    npz = p / "lora.npz" if p.is_dir() else p
    if not npz.is_file():
        what = f"{p} has no lora.npz" if p.is_dir() else f"{p} does not exist"
        raise LLMConfigError(
            f"LoRA adapter not found: {what}; give a `dr train-embedded` output folder "
            "(lora.npz and train.json) or its lora.npz"
        )
    meta_path = npz.parent / "train.json"
    try:
        meta = json.loads(meta_path.read_text())
        rank, alpha = int(meta["train"]["rank"]), float(meta["train"]["alpha"])
    except FileNotFoundError:
        raise LLMConfigError(
            f"LoRA adapter {npz}: no train.json beside it; it must hold "
            '{"train": {"rank": ..., "alpha": ...}} (dr train-embedded writes it)'
        ) from None
    except (ValueError, KeyError, TypeError) as e:
        raise LLMConfigError(
            f"LoRA adapter {meta_path}: needs numbers at train.rank and train.alpha ({type(e).__name__}: {e})"
        ) from None
    if rank < 1:
        raise LLMConfigError(f"LoRA adapter {meta_path}: train.rank must be >= 1, got {rank}")
    data = npz.read_bytes()
    try:
        with np.load(npz, allow_pickle=False) as z:
            tensors = {k: z[k] for k in z.files}
    except (ValueError, OSError) as e:
        raise LLMConfigError(f"LoRA adapter {npz} is not a readable .npz file: {e}") from None
    _check_tensors(npz, tensors, rank)
    h = hashlib.sha256(data)
    h.update(f"scale={alpha / rank!r}".encode())
    return LoraAdapter(path=npz, rank=rank, alpha=alpha, tensors=tensors, digest=h.hexdigest()[:16])


def _check_tensors(npz: Path, tensors: Mapping[str, np.ndarray], rank: int) -> None:
    if not tensors:
        raise LLMConfigError(f"LoRA adapter {npz} holds no arrays; expected keys {_KEY_FORM}")
    bad = sorted(k for k in tensors if not _KEY.match(k))
    if bad:
        raise LLMConfigError(
            f"LoRA adapter {npz}: unexpected keys {bad[:3]}{' ...' if len(bad) > 3 else ''}; "
            f"valid keys are {_KEY_FORM} (adapters on {', '.join(PROJECTIONS)} only)"
        )
    for k in tensors:
        pair = k[:-1] + ("b" if k.endswith("a") else "a")
        if pair not in tensors:
            raise LLMConfigError(f"LoRA adapter {npz}: {k} has no {pair}; lora_a and lora_b come in pairs")
        if not k.endswith("lora_a"):
            continue
        a, b = tensors[k], tensors[pair]
        if a.ndim != 2 or b.ndim != 2 or a.shape[0] != rank or b.shape[1] != rank:
            raise LLMConfigError(
                f"LoRA adapter {npz}: {k} is {a.shape} and {pair} is {b.shape}; with rank {rank} "
                f"(train.json) lora_a must be ({rank}, in) and lora_b (out, {rank})"
            )
        if not (np.issubdtype(a.dtype, np.floating) and np.issubdtype(b.dtype, np.floating)):
            raise LLMConfigError(f"LoRA adapter {npz}: {k} and {pair} must be float arrays")


def shipped_adapter_dir() -> Path | None:
    """The tuned adapter shipped in the package (``dr_core/llm/adapters/smollm2-dr``), or None."""
    d = Path(__file__).resolve().parent / "adapters" / SHIPPED_NAME
    return d if (d / "lora.npz").is_file() and (d / "train.json").is_file() else None


def permute_q_rows(w: np.ndarray, n_head: int) -> np.ndarray:
    """HF -> GGUF row order of a Llama q_proj (llama.cpp's convert_hf_to_gguf ``permute``: it
    interleaves the two rotary halves of each head; transformers' GGUF loader undoes it)."""
    return w.reshape(n_head, 2, w.shape[0] // n_head // 2, *w.shape[1:]).swapaxes(1, 2).reshape(w.shape)


def _field(reader: Any, key: str) -> Any:
    f = reader.get_field(key)
    if f is None:
        raise LLMConfigError(f"the GGUF has no {key} field")
    return f.contents()


def merge_into_gguf(src_gguf: str | Path, adapter: LoraAdapter, dst: str | Path) -> Path:
    """Write ``src_gguf`` with ``adapter`` merged into its attn_q / attn_v tensors (as F32).

    The file appears whole or not at all (written beside ``dst``, then renamed)."""
    try:
        import gguf
    except ImportError:
        raise BackendUnavailableError(
            "merging a LoRA adapter into the GGUF needs the gguf package: pip install gguf"
        ) from None

    src, dst = Path(src_gguf), Path(dst)
    reader = gguf.GGUFReader(src)
    arch = _field(reader, gguf.Keys.General.ARCHITECTURE)
    if arch != "llama":
        # Only the llama converter permutes q rows as undone below; other layouts are unchecked.
        raise LLMConfigError(f"LoRA merging supports GGUF architecture 'llama' only, {src.name} is {arch!r}")
    n_head = int(_field(reader, f"{arch}.attention.head_count"))
    n_layers = int(_field(reader, f"{arch}.block_count"))
    targets = adapter.targets()
    beyond = [t for t in targets if t[0] >= n_layers]
    if beyond:
        raise LLMConfigError(
            f"LoRA adapter {adapter.path} adapts layer {beyond[0][0]}, but {src.name} has "
            f"layers 0..{n_layers - 1}"
        )
    by_tensor = {f"blk.{n}.{_GGUF_TENSOR[p]}.weight": (n, p) for n, p in targets}

    out: list[tuple[Any, np.ndarray, Any]] = []  # (reader tensor, data to write, GGML type)
    for t in reader.tensors:
        if t.name not in by_tensor:
            out.append((t, t.data, t.tensor_type))
            continue
        layer, proj = by_tensor.pop(t.name)
        w = gguf.quants.dequantize(t.data, t.tensor_type).astype(np.float32)  # numpy order: (out, in)
        d = adapter.delta(layer, proj)
        if d.shape != w.shape:
            raise LLMConfigError(
                f"LoRA adapter {adapter.path}: model.layers.{layer}.self_attn.{proj} gives a "
                f"{d.shape} delta, but {t.name} in {src.name} is {w.shape} (out, in); was it "
                "trained on another model?"
            )
        if proj == "q_proj":
            d = permute_q_rows(d, n_head)
        out.append((t, np.ascontiguousarray(w + d, dtype=np.float32), gguf.GGMLQuantizationType.F32))
    if by_tensor:
        raise LLMConfigError(f"{src.name} lacks the tensors {sorted(by_tensor)[:3]} the adapter adapts")

    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f"{dst.name}.{os.getpid()}.partial")
    try:
        writer = gguf.GGUFWriter(str(tmp), arch=arch, endianess=reader.endianess)
        alignment = reader.get_field(gguf.Keys.General.ALIGNMENT)
        if alignment is not None:
            writer.data_alignment = alignment.contents()
        for f in reader.fields.values():
            # The writer adds the architecture itself; GGUF.* are the reader's virtual fields.
            if f.name == gguf.Keys.General.ARCHITECTURE or f.name.startswith("GGUF."):
                continue
            vtype = f.types[0]
            sub = f.types[-1] if vtype == gguf.GGUFValueType.ARRAY else None
            writer.add_key_value(f.name, f.contents(), vtype, sub_type=sub)
        for t, data, qtype in out:
            writer.add_tensor_info(t.name, data.shape, data.dtype, data.nbytes, qtype)
        writer.write_header_to_file()
        writer.write_kv_data_to_file()
        writer.write_ti_data_to_file()
        for t, data, _ in out:
            # Copied tensors keep the source's byte order; merged ones are native float32.
            writer.write_tensor_data(data, tensor_endianess=reader.endianess if data is t.data else None)
        writer.close()
        tmp.replace(dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dst


def cache_dir() -> Path:
    """Where derived model files live: ``$XDG_CACHE_HOME`` (or ~/.cache)/decompose-recompose/models."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "decompose-recompose" / "models"


def tuned_gguf_path(adapter: LoraAdapter, src: str | Path) -> Path:
    """``src`` (the embedded GGUF) with ``adapter`` merged, in the user cache (made on first use,
    a few seconds), keyed by the source's size and the adapter's digest."""
    src = Path(src)
    if not src.is_file():
        raise BackendUnavailableError(f"GGUF file not found: {src}")
    dst = cache_dir() / f"{src.stat().st_size}-{src.stem}+lora-{adapter.digest}.F32.gguf"
    return dst if dst.is_file() else merge_into_gguf(src, adapter, dst)


def merge_into_torch(model: Any, adapter: LoraAdapter) -> None:
    """``W += scale * B @ A`` on a loaded transformers model's q_proj / v_proj (HF layout)."""
    import torch

    modules = dict(model.named_modules())
    with torch.no_grad():
        for layer, proj in adapter.targets():
            name = f"model.layers.{layer}.self_attn.{proj}"
            lin = modules.get(name)
            if lin is None:
                raise LLMConfigError(f"LoRA adapter {adapter.path}: the model has no {name}")
            d = adapter.delta(layer, proj)
            if tuple(lin.weight.shape) != d.shape:
                raise LLMConfigError(
                    f"LoRA adapter {adapter.path}: {name} is {tuple(lin.weight.shape)} (out, in) "
                    f"but the adapter gives {d.shape}; was it trained on another model?"
                )
            lin.weight += torch.from_numpy(d).to(lin.weight.device, lin.weight.dtype)
