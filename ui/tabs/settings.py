"""Settings: backends, the paper's hyperparameters, and the 3D view's address."""

import gradio as gr

from dr_core.config import RetrievalConfig
from dr_core.llm import embedded as embedded_llm
from dr_core.llm import registry as llm_registry
from dr_core.methods import llm_settings
from dr_core.perception import registry as encoder_registry
from dr_core.run_config import PLANNERS
from ui.access import policy_of
from ui.context import UIContext
from ui.errors import ui_handler

# The dropdowns' choices, from the registries: the LLM backends that answer actions (the VLM
# backend proposes skill labels), the embedded model's runtimes, and the visual encoders that
# need no model id ("hf" is any Hugging Face model, named in the model field) or none.
LLM_BACKENDS = [b for b in llm_registry.BACKENDS if b != "transformers-vlm"]
RUNTIMES = list(embedded_llm.RUNTIMES)
ENCODERS = [e for e in encoder_registry.ENCODERS if e != "hf"] + ["none"]


def check_model(llm: str, model: str) -> None:
    """Refuse a model the chosen backend cannot load, naming what it takes: transformers a
    model folder or a cached hub id, llama-cpp a .gguf file."""
    from pathlib import Path

    from dr_core.llm.exceptions import LLMConfigError
    from dr_core.llm.registry import canonical_backend

    backend, text = canonical_backend(llm), (model or "").strip()
    path = Path(text).expanduser()
    if backend == "transformers" and text.lower().endswith(".gguf"):
        raise LLMConfigError(
            f"the transformers backend takes a model folder (with config.json) or a cached hub id, "
            f"not a .gguf file ({text}); choose LLM llama-cpp for a .gguf file"
        )
    if backend == "llama-cpp" and text and not text.lower().endswith(".gguf"):
        hint = "give the path of a .gguf file"
        if path.is_dir():
            ggufs = sorted(p.name for p in path.glob("*.gguf"))
            hint = (
                f"that folder holds {', '.join(ggufs)}: give one of them"
                if ggufs
                else "a Hugging Face model folder goes with LLM transformers"
            )
        raise LLMConfigError(f"the llama-cpp backend takes a .gguf file, not {text}; {hint}")


def apply_backends(
    ctx: UIContext, llm: str, model: str, base_url: str, encoder: str, planner: str, runtime: str = "auto"
) -> str:
    policy_of(ctx).check_backend(model, base_url)  # no login: start-up endpoints, data-root files
    check_model(llm, model)
    # Native runtimes (llama.cpp) answer from a worker process: a crash there ends one request.
    spec = llm_settings(llm, model=model, base_url=base_url, runtime=runtime, isolation="auto")
    run = ctx.ws.run.override(llm=spec, encoder=encoder, planner=planner)
    if llm != "embedded" or encoder not in ("efficientnet-lite0", "none"):
        # Build now so a bad path or endpoint is reported here, not in the middle of a rollout.
        trial = ctx.ws.derive(run)
        trial.llm()
        trial.encoder()
    ctx.ws = ctx.ws.derive(run)
    if ctx.runner is not None:
        ctx.runner.ws = ctx.ws
    shown = ", ".join(f"{k} {v}" for k, v in spec.items() if k != "isolation")
    return f"backends: LLM {shown}, encoder {encoder}, planner {planner}"


def apply_hyper(ctx: UIContext, alpha, lam, beta, gamma, k_sim, k_cov, gap_only) -> str:
    r = RetrievalConfig(
        alpha=float(alpha),
        lam=float(lam),
        beta=float(beta),
        gamma=float(gamma),
        k_sim=int(k_sim),
        k_cov=int(k_cov),
        gap_only=bool(gap_only),
    )
    ctx.ws = ctx.ws.derive(ctx.ws.run.override(predictor={"retrieval": r}))
    if ctx.runner is not None:
        ctx.runner.ws = ctx.ws
    return f"retrieval: {r}"


def build(ctx: UIContext) -> None:
    from ui.tabs.rollout import iframe

    gr.Markdown("Settings apply to every session of this server.")
    b = ctx.ws.run
    with gr.Group():
        gr.Markdown("### Backends")
        with gr.Row():
            llm = gr.Dropdown(
                LLM_BACKENDS,
                value=b.llm.get("backend", "embedded"),
                label="LLM",
                info="embedded: SmolLM2-135M offline; llama-cpp: a local .gguf; openai: any "
                "OpenAI-compatible server (vLLM)",
            )
            model = gr.Textbox(
                b.llm.get("model") or "",
                label="model id, local path, .gguf file or served name",
                info="embedded: empty or tuned (the shipped LoRA adapter), untuned, or a "
                "dr train-embedded folder",
            )
            url = gr.Textbox(
                b.llm.get("base_url") or "", label="endpoint base URL", placeholder="http://127.0.0.1:8000/v1"
            )
        with gr.Row():
            runtime = gr.Dropdown(
                RUNTIMES,
                value=b.llm.get("runtime", "auto"),
                label="embedded runtime",
                info="auto: llama.cpp when installed (in a worker process), else transformers",
            )
            encoder = gr.Dropdown(ENCODERS, value=b.encoder, label="visual encoder")
            planner = gr.Dropdown(
                list(PLANNERS),
                value=b.planner,
                label="planner",
                info="llm (default): the planning agent on the LLM; expert: the oracle plan "
                "(the expert's own labels for the episode, not a real planner)",
            )
        apply_b = gr.Button("Apply backends")
        b_out = gr.Markdown()
    d = RetrievalConfig()
    r = ctx.ws.config.retrieval
    with gr.Group():
        gr.Markdown("### Hyperparameters (paper defaults in the labels)")
        with gr.Row():
            alpha = gr.Number(r.alpha, label=f"alpha (visual weight, default {d.alpha})")
            lam = gr.Number(r.lam, label=f"lambda (verb vs bigram, default {d.lam})")
            beta = gr.Number(r.beta, label=f"beta (IDF power, default {d.beta})")
            gamma = gr.Number(r.gamma, label=f"gamma (length penalty, default {d.gamma})")
        with gr.Row():
            k_sim = gr.Number(
                r.k_sim,
                precision=0,
                label=f"k_sim (default {d.k_sim})",
                info="at the paper's 17 + 3, the embedded model reads its compact profile: 3 + 1 "
                "demos, relative actions",
            )
            k_cov = gr.Number(r.k_cov, precision=0, label=f"k_cov (default {d.k_cov})")
            gap_only = gr.Checkbox(r.gap_only, label="coverage Score counts gap tokens only (default on)")
        hyper_b = gr.Button("Apply hyperparameters")
        h_out = gr.Markdown()
    with gr.Group():
        gr.Markdown("### 3D view")
        gr.Markdown(
            f"viser serves on `{ctx.viser_url or '(off)'}`. Behind ssh port forwarding, set the URL your "
            "browser reaches it at (e.g. `http://localhost:8081` after `ssh -L 8081:127.0.0.1:8081 host`)."
        )
        public = gr.Textbox(ctx.viser_url, label="public URL of the 3D view")
        public_b = gr.Button("Use this URL")

    apply_b.click(
        ui_handler(lambda *a: apply_backends(ctx, *a)),
        [llm, model, url, encoder, planner, runtime],
        b_out,
        api_name="apply_backends",
    )
    hyper_b.click(
        ui_handler(lambda *a: apply_hyper(ctx, *a)),
        [alpha, lam, beta, gamma, k_sim, k_cov, gap_only],
        h_out,
        api_name="apply_hyperparameters",
    )

    def _public(u: str) -> str:
        ctx.viser_url = u.strip()
        return iframe(ctx.viser_url)

    view = getattr(ctx, "rollout_view", None)
    if view is not None:
        public_b.click(_public, public, view)
