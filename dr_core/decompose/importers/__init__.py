"""Importers that turn external demo datasets into library records (RLBench / AGNOSTOS)."""

from dr_core.decompose.importers.batch import EpisodeProblem, ImportReport, import_rlbench
from dr_core.decompose.importers.exceptions import RLBenchImportError, UnsafePickleError
from dr_core.decompose.importers.rlbench import (
    EpisodeRef,
    RLBenchImportConfig,
    find_episodes,
    import_episode,
    load_object_names,
    save_to_library,
)
from dr_core.decompose.importers.rlbench_pickle import PickleLimits, safe_load, safe_loads
from dr_core.decompose.importers.sandbox import ImportSandbox, SandboxLimits

__all__ = [
    "EpisodeProblem",
    "EpisodeRef",
    "ImportReport",
    "ImportSandbox",
    "PickleLimits",
    "RLBenchImportConfig",
    "RLBenchImportError",
    "SandboxLimits",
    "UnsafePickleError",
    "find_episodes",
    "import_episode",
    "import_rlbench",
    "load_object_names",
    "safe_load",
    "safe_loads",
    "save_to_library",
]
