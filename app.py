"""The D&R dashboard: ``python app.py`` serves the shipped library on http://127.0.0.1:7860.

Binding to another address, sharing a public link (``--share``), or enabling real-robot
control, requires authentication (``--auth user:password`` or the DR_AUTH environment variable).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--library", type=Path, default=None, help="library directory (default: the shipped one)")
    p.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument("--port", type=int, default=7860)
    p.add_argument("--viser-port", type=int, default=8081, help="port of the live 3D view (0: off)")
    p.add_argument("--viser-host", default=None, help="address the 3D view binds (default: --host)")
    p.add_argument("--public-url", default="", help="URL the browser uses for the 3D view (ssh tunnels)")
    p.add_argument(
        "--data-root",
        action="append",
        default=[],
        type=Path,
        help="a folder imports may read and write without a login (repeatable; the library folder "
        "always counts)",
    )
    p.add_argument(
        "--robot-ip",
        action="append",
        default=[],
        help="an xArm address the dashboard may connect to without a login (repeatable)",
    )
    p.add_argument("--auth", default=os.environ.get("DR_AUTH", ""), help="user:password for the login page")
    p.add_argument(
        "--share",
        action="store_true",
        help="also serve on a public gradio.live link (needs --auth; GRADIO_SHARE=true asks the same)",
    )
    p.add_argument(
        "--vlm",
        metavar="SPEC",
        help="a VLM that proposes the labels of imported demos: transformers-vlm:<local folder> or "
        "openai:<model> with --vlm-base-url",
    )
    p.add_argument("--vlm-base-url", metavar="URL", help="the endpoint of --vlm openai:<model>")
    from dr_core.cli.backends import add_backend_arguments

    add_backend_arguments(p, replies=False, prompt_style=False)
    return p.parse_args(argv)


def check_auth(host: str, auth: str) -> tuple[str, str] | None:
    """Refuse to serve beyond this machine without a login."""
    creds = None
    if auth:
        user, sep, password = auth.partition(":")
        if not sep or not user or not password:
            raise SystemExit("--auth must be user:password")
        creds = (user, password)
    if host not in ("127.0.0.1", "localhost", "::1") and creds is None:
        raise SystemExit(
            f"binding to {host} exposes the dashboard to the network: pass --auth user:password "
            "(or set DR_AUTH), or bind 127.0.0.1 and use ssh port forwarding"
        )
    return creds


def check_share(share: bool, creds: tuple[str, str] | None) -> bool:
    """Whether to share a public link: ``--share``, or Gradio's own GRADIO_SHARE=true in the
    environment, which Gradio would otherwise obey silently. Either needs a login."""
    from_env = os.environ.get("GRADIO_SHARE", "").strip().lower() == "true"
    if (share or from_env) and creds is None:
        asked = "--share" if share else "GRADIO_SHARE=true (set in the environment)"
        raise SystemExit(
            f"{asked} opens a public gradio.live link to this dashboard, which anyone could use "
            "without a login: pass --auth user:password (or set DR_AUTH) as well, or "
            f"{'drop --share' if share else 'unset GRADIO_SHARE'} and use ssh port forwarding"
        )
    return share or from_env


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    creds = check_auth(args.host, args.auth)
    share = check_share(args.share, creds)
    if args.viser_host and args.viser_host not in ("127.0.0.1", "localhost", "::1") and creds is None:
        raise SystemExit(
            f"--viser-host {args.viser_host} exposes the 3D view to the network: pass --auth "
            "user:password (or set DR_AUTH), as for --host, or bind 127.0.0.1 and use ssh port forwarding"
        )
    from dr_core.cli.backends import run_from_args
    from dr_core.data.paths import default_library_path
    from dr_core.decompose.annotation.vlm import make_vlm
    from dr_core.exceptions import DRError
    from dr_core.workspace import Workspace

    try:
        # Native runtimes (llama.cpp) answer from a worker process: a crash cannot stop the dashboard.
        ws = Workspace(args.library or default_library_path(), run_from_args(args, isolation="auto"))
        vlm = make_vlm(args.vlm, args.vlm_base_url) if args.vlm else None
    except DRError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    from dr_core.workbench.rollout import RolloutRunner
    from ui.app import build_app, launch_kwargs, wait_until_serving
    from ui.context import UIContext

    server = None
    url = ""
    if args.viser_port:
        import viser

        vhost = args.viser_host or args.host
        server = viser.ViserServer(host=vhost, port=args.viser_port, verbose=False)
        url = (
            args.public_url
            or f"http://{'127.0.0.1' if vhost in ('0.0.0.0', '::') else vhost}:{server.get_port()}"
        )
    from ui.access import AccessPolicy
    from ui.review_servers import ReviewServers, exit_with_parent

    exit_with_parent()  # where this is a review dashboard started by another

    try:
        access = AccessPolicy.make(
            login=creds is not None,
            data_roots=[ws.root, *args.data_root],
            robot_ips=args.robot_ip,
            llm_urls=[args.llm_base_url or ""],
        )
    except DRError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    ctx = UIContext(
        ws=ws,
        runner=RolloutRunner(ws, server),
        viser_url=url,
        auth_enabled=creds is not None,
        access=access,
        vlm=vlm,
        review=ReviewServers(
            argv,
            host=args.host,
            auth=args.auth,
            viser=bool(args.viser_port),
            log_dir=Path(tempfile.mkdtemp(prefix="dr-review-logs-")),
        ),
    )
    import atexit

    atexit.register(ctx.review.close)
    app = build_app(ctx)
    print(
        f"D&R dashboard on http://{args.host}:{args.port} · library {ws.root} · 3D view {url or 'off'}"
        f"{' · login required' if creds else ''}"
    )
    app.launch(
        server_name=args.host,
        server_port=args.port,
        auth=creds,
        show_error=False,
        prevent_thread_lock=True,
        **launch_kwargs(ctx, share=share),
    )
    wait_until_serving(app.local_url)  # instead of Gradio's 3 s self-check (see launch_kwargs)
    print(f"ready on {app.local_url}{f' · public link {app.share_url}' if app.share_url else ''}", flush=True)
    app.block_thread()
    return 0


if __name__ == "__main__":
    sys.exit(main())
