"""Local grammar engines on the embedded SmolLM2: the hand-written token masks
(``dr_core.llm.constraints``) against xgrammar on the same grammar's GBNF, and llama.cpp's own
GBNF sampler for reference.

    python benchmarks/bench_constraints.py                      # llama.cpp, ~1 minute on 2 cores
    python benchmarks/bench_constraints.py --runs 1 --actions 2 # a few seconds
    python benchmarks/bench_constraints.py --backends llama-cpp,transformers

For each backend, engine and grammar (an action list, a skill plan): greedy decoding of --runs
prompts, a fresh processor per request as the backends make one (the compiled grammar, the
token index and the automaton are cached across requests, as in the backends). The engines take
turns on each prompt, after the prompt was put in the KV cache, so prompt evaluation and load
from other processes fall on them alike. First, the processors alone (no model) in CPU time. Printed: decoded
tokens per second (completion tokens over wall time, prompt evaluation included), the CPU time the
processor itself takes per token (all requests, and the first one alone: the masks build their
tables lazily), and the first request's set-up (processor construction, xgrammar's compile).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dr_core.actions import ActionCodec  # noqa: E402
from dr_core.llm import ActionListConstraint, SkillPlanConstraint  # noqa: E402
from dr_core.llm.constraints import grammar_processor  # noqa: E402

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid, whose bins the prompts' actions use

SYSTEM = (
    "You are a Franka Panda robot with a parallel gripper. Demonstrations are given as "
    "[instruction, observation] > [7-dim action_1, ..., action_N]. Output only the action list.\n"
    "[pick up the red cube, {red_cube: [52, 40, 3]}] > "
    "[[52, 40, 12, 36, 18, 36, 1], [52, 40, 3, 36, 18, 36, 0], [30, 60, 12, 36, 18, 36, 0]]"
)
QUERIES = [
    "[pick up the blue cube, {blue_cube: [30, 60, 3]}] >",
    "[push the green button, {green_button: [70, 20, 1]}] >",
    "[open the drawer, {drawer_handle: [44, 71, 20]}] >",
    "[stack the red block on the plate, {red_block: [25, 35, 2], plate: [60, 40, 1]}] >",
]
PLAN_SYSTEM = "Plan robot skills as Verb[object] labels, e.g. Reach[cup], Grasp[cup], Place[cup, plate]."
PLAN_QUERIES = [
    "Put the red block on the plate.\nPlan:",
    "Pick up the plate.\nPlan:",
    "Push the red block next to the plate.\nPlan:",
    "Stack the plate on the red block.\nPlan:",
]


class Timed:
    """Wraps a processor and adds up the CPU time of this thread spent in it (CPU time, not wall:
    on a shared machine the wall clock also counts other processes)."""

    def __init__(self, proc):
        self.proc, self.seconds, self.calls = proc, 0.0, 0

    def __call__(self, input_ids, scores):
        t = time.thread_time()
        out = self.proc(input_ids, scores)
        self.seconds += time.thread_time() - t
        self.calls += 1
        return out


def llama_cpp_runner(threads: int):
    import llama_cpp

    from dr_core.llm.embedded import embedded_q8_path
    from dr_core.llm.llama_cpp_local import GGUFVocab

    llm = llama_cpp.Llama(str(embedded_q8_path()), n_ctx=1024, n_threads=threads, verbose=False)
    vocab = GGUFVocab(llm)
    tmpl = "<|im_start|>system\n{s}<|im_end|>\n<|im_start|>user\n{u}<|im_end|>\n<|im_start|>assistant\n"

    def run(engine, con, system, user, max_tokens):
        tokens = llm.tokenize(tmpl.format(s=system, u=user).encode(), add_bos=False, special=True)
        t0 = time.perf_counter()
        kw, proc = {}, None
        if engine == "llama.cpp gbnf":
            kw["grammar"] = llama_cpp.LlamaGrammar.from_string(con.gbnf, verbose=False)
        else:
            proc = Timed(grammar_processor(con, vocab, [llm.token_eos()], len(tokens), max_tokens,
                                           scores="numpy", engine=engine))  # fmt: skip
            kw["logits_processor"] = llama_cpp.LogitsProcessorList([proc])
        setup = time.perf_counter() - t0
        out = llm.create_completion(tokens, max_tokens=max_tokens, temperature=0.0, top_k=0, min_p=0.0,
                                    repeat_penalty=1.0, seed=0, **kw)  # fmt: skip
        wall = time.perf_counter() - t0
        return out["choices"][0]["text"], out["usage"]["completion_tokens"], wall, setup, proc

    return run, ["masks", "xgrammar", "llama.cpp gbnf"]


def transformers_runner(threads: int):
    import torch

    from dr_core.llm.embedded import EmbeddedLLM
    from dr_core.llm.transformers_local import eos_ids, render_chat

    torch.set_num_threads(threads)
    client = EmbeddedLLM(device="cpu", prefix_cache=False)
    lm, tok = client.load()
    eos = eos_ids(lm, tok)

    def run(engine, con, system, user, max_tokens):
        from dr_core.llm.base import system_user

        prompt = render_chat(tok, system_user(system, user))
        ids = tok(prompt, add_special_tokens=False, return_tensors="pt")["input_ids"]
        t0 = time.perf_counter()
        proc = Timed(
            grammar_processor(con, tok, eos, ids.shape[1], max_tokens, scores="torch", engine=engine)
        )
        setup = time.perf_counter() - t0
        with torch.inference_mode():
            out = lm.generate(input_ids=ids, attention_mask=torch.ones_like(ids), logits_processor=[proc],
                              eos_token_id=eos, pad_token_id=eos[0], max_new_tokens=max_tokens,
                              do_sample=False)  # fmt: skip
        wall = time.perf_counter() - t0
        new = out[0, ids.shape[1] :].tolist()
        n = len([t for t in new if t not in eos]) or len(new)
        return tok.decode(new, skip_special_tokens=True), n, wall, setup, proc

    return run, ["masks", "xgrammar"]


RUNNERS = {"llama-cpp": llama_cpp_runner, "transformers": transformers_runner}


def processor_only(engines, repeat: int = 20) -> None:
    """The processors alone, without the model: a fixed reply's tokens fed through a fresh
    processor per request over the GGUF vocabulary (CPU time, so other load barely matters)."""
    import llama_cpp
    import numpy as np

    from dr_core.llm.embedded import embedded_q8_path
    from dr_core.llm.llama_cpp_local import GGUFVocab

    llm = llama_cpp.Llama(str(embedded_q8_path()), vocab_only=True, verbose=False)
    vocab, eos = GGUFVocab(llm), [llm.token_eos()]
    scores = np.random.default_rng(0).standard_normal(llm.n_vocab()).astype(np.float32)
    actions = "[[52, 40, 3, 36, 18, 36, 1], [52, 40, 3, 7, 18, 18, 0]]"
    plan = "Reach[red_block], Grasp[red_block], Place[red_block, plate]"
    cases = [
        ("actions", ActionListConstraint(max_actions=2, upper=UPPER), actions),
        ("plan", SkillPlanConstraint(objects=["red_block", "plate"], max_steps=4), plan),
    ]
    print("processor alone (no model), CPU time per token, a fresh processor per request:")
    for gname, con, text in cases:
        reply = llm.tokenize(text.encode(), add_bos=False)
        prompt = list(range(64))
        for engine in engines:
            grammar_processor(con, vocab, eos, 64, 64, scores="numpy", engine=engine)  # compile / index once
            t = time.thread_time()
            for _ in range(repeat):
                proc = grammar_processor(con, vocab, eos, 64, 64, scores="numpy", engine=engine)
                for k in range(len(reply) + 1):
                    proc(np.array(prompt + reply[:k]), scores)
            us = 1e6 * (time.thread_time() - t) / (repeat * (len(reply) + 1))
            print(f"  {engine:9s} {gname:8s} {us:7.0f} us/token")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backends", default="llama-cpp", help=f"comma-separated: {', '.join(RUNNERS)}")
    ap.add_argument("--runs", type=int, default=4, help="prompts per engine and grammar (at most 4)")
    ap.add_argument("--actions", type=int, default=4, help="max actions in the action grammar")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    runs = max(1, min(args.runs, len(QUERIES)))
    try:
        from dr_core.llm import xgrammar_masks

        have_xgrammar = xgrammar_masks.available()
    except ImportError:
        have_xgrammar = False
    grammars = [
        (
            "actions",
            ActionListConstraint(max_actions=args.actions, upper=UPPER),
            SYSTEM,
            QUERIES,
            24 * args.actions + 8,
        ),
        (
            "plan",
            SkillPlanConstraint(objects=["red_block", "plate"], max_steps=4),
            PLAN_SYSTEM,
            PLAN_QUERIES,
            48,
        ),
    ]
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {runs} prompt(s) per row")
    if "llama-cpp" in args.backends:
        processor_only(["masks", "xgrammar"] if have_xgrammar else ["masks"])
    head = ["backend".ljust(12), "engine".ljust(14), "grammar".ljust(7), "tok/s".rjust(6)]
    head += [
        "proc us/tok".rjust(11),
        "(1st req)".rjust(9),
        "setup ms".rjust(8),
        "valid".rjust(5),
        " first reply",
    ]
    print(" ".join(head))
    for backend in args.backends.split(","):
        run, engines = RUNNERS[backend.strip()](args.threads)
        for gname, con, system, queries, max_tokens in grammars:
            warm = "llama.cpp gbnf" if backend == "llama-cpp" else "masks"
            run(warm, con, system, queries[0], 4)  # the model and the prompt path, once
            live = [e for e in engines if e != "xgrammar" or have_xgrammar]
            stats = {e: {"toks": 0, "wall": 0.0, "proc": 0.0, "valid": 0} for e in live}
            firsts: dict[str, tuple[str, float, float]] = {}
            # Engines take turns on each prompt, so load from other processes hits them alike.
            for i, q in enumerate(queries[:runs]):
                run(warm, con, system, q, 1)  # the prompt into the KV cache: every engine reuses it alike
                for engine in live:
                    text, n, w, setup, proc = run(engine, con, system, q, max_tokens)
                    st = stats[engine]
                    st["toks"] += n
                    st["wall"] += w
                    st["proc"] += proc.seconds if proc is not None else 0.0
                    st["valid"] += con.complies(text)
                    if i == 0:
                        first_us = 1e6 * proc.seconds / max(1, n) if proc is not None else 0.0
                        firsts[engine] = (text, setup, first_us)
            for engine in engines:
                if engine not in stats:
                    print(f"{backend:12s} {engine:14s} {gname:7s}  (not installed: {xgrammar_hint()})")
                    continue
                st, (first, setup0, first_us) = stats[engine], firsts[engine]
                if engine == "llama.cpp gbnf":
                    proc_cols = f"{'-':>11s} {'-':>9s}"
                else:
                    proc_cols = f"{1e6 * st['proc'] / st['toks']:11.0f} {first_us:9.0f}"
                row = f"{backend:12s} {engine:14s} {gname:7s} {st['toks'] / st['wall']:6.1f} {proc_cols}"
                print(f"{row} {1e3 * setup0:8.1f} {st['valid']:>2d}/{runs:<2d}  {first[:40]!r}")


def xgrammar_hint() -> str:
    from dr_core.llm.xgrammar_masks import INSTALL_HINT

    return INSTALL_HINT


if __name__ == "__main__":
    main()
