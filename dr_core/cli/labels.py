"""``dr labels export|import``: a library's labels, flags, review marks and label history as one
JSON file, and that file imported into a copy of the library (the dashboard's "Export labels"
writes the same file). The layout is in :mod:`dr_core.data.store.export`."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "labels",
        help="export a library's labels (with flags, review marks and history) or import them",
        description="Export every label, flag and flag note, review mark and label history entry "
        "of a library as JSON (segments numbered from 1, as the dashboard numbers them), or import "
        "such a file into a library holding the same demos (a copy of the one exported from).",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    exp = actions.add_parser("export", help="write the labels to a JSON file")
    exp.add_argument("--library", type=Path, required=True, help="library directory")
    exp.add_argument("out", type=Path, help="the JSON file to write")
    imp = actions.add_parser("import", help="make a library's labels what a JSON export says")
    imp.add_argument("--library", type=Path, required=True, help="library directory to write into")
    imp.add_argument("file", type=Path, help="a JSON file written by dr labels export or the dashboard")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dr_core.data.store import LibraryStore

    with LibraryStore.open(args.library) as store:
        if args.action == "export":
            data = store.export_labels(args.out)
            print(f"wrote the labels of {len(data['demos'])} demo(s) to {args.out}")
        else:
            print(store.import_labels(args.file))
    return 0
