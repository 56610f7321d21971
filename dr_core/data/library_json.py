"""A library as one JSON file: the portable exchange format (the SQLite store is the working one).

{"format": "dr-library", "version": 1,
 "codec": {"bounds_min": [...], "bounds_max": [...], "voxels": 100, "rot_step_deg": 5},
 "movable_objects": {"<demo id>": ["red_block", ...]},
 "demos": [<Demo.to_dict()>, ...]}
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dr_core.config import CodecConfig
from dr_core.data.records import Demo
from dr_core.exceptions import DRError, LibraryError

FORMAT = "dr-library"
VERSION = 1


@dataclass(frozen=True, kw_only=True)
class LibraryFile:
    demos: tuple[Demo, ...]
    codec: CodecConfig = field(default_factory=CodecConfig)
    movable_objects: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


def save_library_json(
    path: str | Path,
    demos: Sequence[Demo],
    codec: CodecConfig | None = None,
    movable_objects: Mapping[str, Sequence[str]] | None = None,
) -> None:
    codec = codec or CodecConfig()
    data = {
        "format": FORMAT,
        "version": VERSION,
        "codec": {
            "bounds_min": list(codec.bounds_min),
            "bounds_max": list(codec.bounds_max),
            "voxels": codec.voxels,
            "rot_step_deg": codec.rot_step_deg,
        },
        "movable_objects": {k: list(v) for k, v in (movable_objects or {}).items()},
        "demos": [d.to_dict() for d in demos],
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")
    tmp.replace(path)  # atomic: a crash never leaves half a library


def load_library_json(path: str | Path) -> LibraryFile:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LibraryError(f"library file not found: {path}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LibraryError(f"{path} is not a JSON library file: {e}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise LibraryError(f'{path} is not a D&R library (expected "format": "{FORMAT}")')
    if data.get("version") != VERSION:
        raise LibraryError(
            f"{path}: library version {data.get('version')!r} is not supported; expected {VERSION}"
        )
    demos = []
    for i, d in enumerate(data.get("demos", [])):
        try:
            demos.append(Demo.from_dict(d, image_root=path.parent))
        except (DRError, KeyError, TypeError, ValueError) as e:
            raise LibraryError(f"{path}: demo #{i} is malformed: {e}") from None
    try:
        codec = CodecConfig(**data.get("codec", {}))
    except (DRError, TypeError) as e:
        raise LibraryError(f"{path}: bad codec settings: {e}") from None
    movable = {k: tuple(v) for k, v in data.get("movable_objects", {}).items()}
    return LibraryFile(demos=tuple(demos), codec=codec, movable_objects=movable)
