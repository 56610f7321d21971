"""Runtimes of the embedded SmolLM2: transformers (GGUF de-quantised to float32), llama.cpp on the
shipped Q4_1 file, and llama.cpp on its Q8_0 re-encode (what ``make_llm("embedded")`` uses).

    python benchmarks/bench_llm_runtimes.py             # ~2 minutes on 2 CPU cores
    python benchmarks/bench_llm_runtimes.py --tokens 3000 --threads 1

Per runtime: load time, prompt evaluation speed on a fresh ICL-sized prompt (no reuse), and
constrained decoding speed (the action grammar, 4 actions). Each figure is the best of --repeat.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dr_core.actions import ActionCodec  # noqa: E402
from dr_core.llm import ActionListConstraint, GenerationSettings, system_user  # noqa: E402

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid, whose bins the prompts' actions use

SYSTEM = (
    "You control a Franka Panda robot arm. Each action is [ix, iy, iz, iroll, ipitch, iyaw, gripper]. "
    "Demonstrations follow; reply with the actions for the new task only.\n"
)
DEMO = (
    "instruction: stack the red block on the green block\n"
    'observation: {"green_block": [37, 26, 1], "red_block": [52, 38, 1]}\n'
    "(Reach[red_block], [52, 38, 15, 0, 36, 35, 1])\n(Grasp[red_block], [52, 38, 5, 71, 35, 35, 0])\n"
    "(Lift[red_block], [52, 38, 28, 71, 35, 35, 0])\n(Release[red_block], [37, 26, 10, 71, 36, 35, 1])\n\n"
)


def clients(threads: int):
    from dr_core.llm.embedded import EmbeddedLlamaCpp, EmbeddedLLM, smollm2_gguf_path
    from dr_core.llm.llama_cpp_local import LlamaCppClient

    yield "transformers (float32)", EmbeddedLLM(device="cpu", prefix_cache=False)
    yield "llama.cpp Q4_1", LlamaCppClient(str(smollm2_gguf_path()), threads=threads, prefix_cache=False)
    yield "llama.cpp Q8_0", EmbeddedLlamaCpp(threads=threads, prefix_cache=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tokens", type=int, default=1500, help="approximate prompt length")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    con = ActionListConstraint(max_actions=4, min_actions=4, upper=UPPER)
    rows = []
    for name, client in clients(args.threads):
        if name.startswith("transformers"):
            import torch

            torch.set_num_threads(args.threads)
        t = time.perf_counter()
        client.load()
        load_s = time.perf_counter() - t
        n_demos = max(1, args.tokens // max(1, client.count_tokens(DEMO)))
        best_prompt = best_gen = 0.0
        for r in range(args.repeat):
            # A new query each round, so nothing of the prompt is reused (prefix caches are off too).
            msgs = system_user(SYSTEM + DEMO * n_demos, f"Task {r}: put the red block on the plate.")
            one = client.complete(msgs, GenerationSettings(max_new_tokens=1, temperature=0.0))
            full = client.complete(msgs, GenerationSettings(max_new_tokens=160, temperature=0.0), con)
            gen_s = max(1e-6, full.latency_s - one.latency_s)
            best_prompt = max(best_prompt, (one.prompt_tokens or 0) / one.latency_s)
            best_gen = max(best_gen, (full.completion_tokens or 0) / gen_s)
        rows.append((name, load_s, one.prompt_tokens, best_prompt, best_gen))
        print(
            f"{name:24s} load {load_s:5.1f} s   prompt {one.prompt_tokens} tokens at "
            f"{best_prompt:6.0f} tok/s   constrained decoding {best_gen:5.1f} tok/s",
            flush=True,
        )
    base_p, base_g = rows[0][3], rows[0][4]
    for name, _, _, p, g in rows[1:]:
        print(
            f"{name}: prompt evaluation {p / base_p:.1f}x, "
            f"constrained decoding {g / base_g:.1f}x transformers"
        )


if __name__ == "__main__":
    main()
