"""What every tab needs: the shared workspace, the rollout runner and the 3D view's address."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dr_core.workspace import Workspace


@dataclass
class UIContext:
    ws: Workspace
    runner: Any = None  # dr_core.workbench.rollout.RolloutRunner
    viser_url: str = ""  # what the browser loads in the 3D view's iframe
    auth_enabled: bool = False
    access: Any = None  # ui.access.AccessPolicy; None: login per auth_enabled, the library folder only
    review: Any = None  # ui.review_servers.ReviewServers: dashboards for imported libraries
    vlm: Any = None  # the labelling VLM (app.py --vlm), an LLM client; None: no VLM labels
    export_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="dr-export-")))
