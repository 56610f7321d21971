"""Who may use the dashboard's control surface: import, robot connect and backend settings.

With a login configured (``--auth``) Gradio asks for it on every page and API call, so these
actions are open to whoever logged in. Without one, any local client (any user of this machine,
any local process) can call every endpoint, so the actions accept only what the person who
started the dashboard named: paths under the library folder or a ``--data-root``, robot
addresses from ``--robot-ip``, and LLM endpoints given on the command line.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from dr_core.exceptions import DRError

LOGIN_HINT = "restart the dashboard with --auth user:password to allow any"


class AccessError(DRError, PermissionError):
    """An action of the control surface is not allowed without a login."""


@dataclass(frozen=True, kw_only=True)
class AccessPolicy:
    """What the control surface accepts (see the module docstring).

    Args:
        login: a login is configured (every request is authenticated by Gradio).
        data_roots: folders that imports may read from and write to without a login.
        robot_ips: robot addresses a connect may use without a login.
        llm_urls: LLM endpoint URLs the settings may select without a login.
    """

    login: bool = False
    data_roots: tuple[Path, ...] = ()
    robot_ips: tuple[str, ...] = ()
    llm_urls: tuple[str, ...] = field(default_factory=tuple)

    @classmethod
    def make(
        cls,
        *,
        login: bool,
        data_roots: Iterable[str | Path] = (),
        robot_ips: Iterable[str] = (),
        llm_urls: Iterable[str] = (),
    ) -> AccessPolicy:
        roots = tuple(dict.fromkeys(Path(r).expanduser().resolve() for r in data_roots if str(r).strip()))
        ips = tuple(dict.fromkeys(check_ip(ip) for ip in robot_ips if ip and ip.strip()))
        urls = tuple(dict.fromkeys(u.strip().rstrip("/") for u in llm_urls if u and u.strip()))
        return cls(login=login, data_roots=roots, robot_ips=ips, llm_urls=urls)

    def _roots_text(self) -> str:
        return ", ".join(str(r) for r in self.data_roots) or "none"

    def with_roots(self, *roots: str | Path) -> AccessPolicy:
        """This policy with more data roots (folders the operator named some other way, such as
        ``$DR_RUNS`` for evaluation runs); a folder inside a root already there adds nothing."""
        new = [Path(r).expanduser().resolve() for r in roots if str(r).strip()]
        new = [r for r in new if not any(r == o or r.is_relative_to(o) for o in self.data_roots)]
        return AccessPolicy.make(
            login=self.login,
            data_roots=[*self.data_roots, *new],
            robot_ips=self.robot_ips,
            llm_urls=self.llm_urls,
        )

    def folders_note(self) -> str:
        """Markdown: which folders a path may name, said before anything is tried."""
        if self.login:
            return "You are logged in: any folder this server's user may write can be used."
        roots = ", ".join(f"`{r}`" for r in self.data_roots) or "none"
        return (
            f"Without a login this dashboard reads and writes only under {roots}; start it with "
            f"`--data-root FOLDER` to add one, or with `--auth user:password` to allow any."
        )

    def check_path(self, path: str | Path, what: str) -> Path:
        """``path`` resolved; without a login it must lie under a data root."""
        p = Path(str(path).strip()).expanduser()
        real = p.resolve()
        if self.login:
            return real
        if not any(real == r or real.is_relative_to(r) for r in self.data_roots):
            raise AccessError(
                f"{what} {p} is outside the folders this dashboard may use without a login "
                f"({self._roots_text()}); start it with --data-root FOLDER, or {LOGIN_HINT}"
            )
        return real

    def check_robot_ip(self, ip: str) -> None:
        """Without a login, only an empty address (offline dry run) or a ``--robot-ip``."""
        ip = (ip or "").strip()
        if not ip or self.login:
            return
        if ip not in self.robot_ips:
            allowed = ", ".join(self.robot_ips) or "no robot (leave the IP empty for an offline dry run)"
            raise AccessError(
                f"robot address {ip[:80]!r} was not given at start-up; without a login the dashboard "
                f"connects only to {allowed}. Start it with --robot-ip {ip[:80]}, or {LOGIN_HINT}"
            )

    def check_backend(self, model: str, base_url: str) -> None:
        """Without a login: an endpoint from the command line, a model path under a data root."""
        if self.login:
            return
        url = (base_url or "").strip().rstrip("/")
        if url and url not in self.llm_urls:
            raise AccessError(
                f"LLM endpoint {url[:120]!r} was not given at start-up; without a login the settings "
                f"accept {', '.join(self.llm_urls) or 'no endpoint'} (--llm-base-url), or {LOGIN_HINT}"
            )
        m = (model or "").strip()
        # Only a file that exists can be loaded; a missing one is the backend's to report.
        if m and Path(m).expanduser().exists():
            self.check_path(m, "model file")


def check_ip(ip: str) -> str:
    """A robot address: an IP address (the xArm control box), checked for form."""
    ip = ip.strip()
    try:
        return str(ipaddress.ip_address(ip))
    except ValueError:
        raise DRError(f"--robot-ip must be an IP address such as 192.168.1.200, got {ip[:80]!r}") from None


def policy_of(ctx: object) -> AccessPolicy:
    """The context's policy; a context built without one (tests, old callers) gets the strict
    default: no login means only the library folder and no robot address."""
    policy = getattr(ctx, "access", None)
    if policy is not None:
        return policy
    ws = getattr(ctx, "ws", None)
    return AccessPolicy.make(
        login=bool(getattr(ctx, "auth_enabled", False)),
        data_roots=[ws.root] if ws is not None else [],
    )
