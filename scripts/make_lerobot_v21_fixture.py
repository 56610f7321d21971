"""Write tests/fixtures/lerobot_v21: a LeRobot dataset of format v2.1, written by lerobot
0.3.3's own writer (the last release that writes v2.1), from two dense expert recordings of
the MuJoCo suite. The tests read it with the current importer (lerobot 0.4.4 converts it).

Two steps, since lerobot 0.3.3 needs its own env (torch < 2.8; LEROBOT03_PYTHON is its python):

    .venv/bin/python scripts/make_lerobot_v21_fixture.py record /tmp/v21.npz
    LEROBOT03_PYTHON scripts/make_lerobot_v21_fixture.py write /tmp/v21.npz tests/fixtures/lerobot_v21

``record`` also writes a JSON beside the arrays (``write`` copies it to
``tests/fixtures/lerobot_v21.expected.json``): the builder's keyframes and the
ground-truth labels of each episode, which the test compares the import against.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

RUNS = [("put_block_in_bin", 0), ("stack_blocks", 3)]


def record(out: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.lerobot_fixture import features
    from tests.lerobot_fixture import record as record_episode

    arrays, expected = {}, []
    for i, (task, seed) in enumerate(RUNS):
        a, ep = record_episode(task, seed)
        for k, v in a.items():
            arrays[f"{i}/{k}"] = v
        expected.append(
            {
                "task": ep.task,
                "seed": ep.seed,
                "instruction": ep.instruction,
                "keyframes": list(ep.keyframes),
                "labels": list(ep.labels),
            }
        )
    np.savez_compressed(out, **arrays)
    out.with_suffix(".json").write_text(json.dumps({"features": features(), "episodes": expected}, indent=1))


def write(arrays_path: Path, root: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    recorded = json.loads(arrays_path.with_suffix(".json").read_text())
    expected, feats = recorded["episodes"], recorded["features"]
    data = np.load(arrays_path)
    for spec in feats.values():
        spec["shape"] = tuple(spec["shape"])
    if root.exists():
        shutil.rmtree(root)
    ds = LeRobotDataset.create("local/lerobot_v21", fps=25, root=root, features=feats, robot_type="panda")
    for i, ep in enumerate(expected):
        n = len(data[f"{i}/observation.state"])
        for f in range(n):
            frame = {k: data[f"{i}/{k}"][f] for k in feats}
            ds.add_frame(frame, task=ep["instruction"])
        ds.save_episode()
    root.with_name(f"{root.name}.expected.json").write_text(json.dumps(expected, indent=1))


if __name__ == "__main__":
    step = sys.argv[1] if len(sys.argv) > 1 else ""
    if step == "record" and len(sys.argv) == 3:
        record(Path(sys.argv[2]))
    elif step == "write" and len(sys.argv) == 4:
        write(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        sys.exit(__doc__)
