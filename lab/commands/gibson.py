"""`lfg gibson import`: real Gibson houses for a fresh clone, from SemExp's released semantic maps."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_gibson(sub: argparse._SubParsersAction) -> None:
    gibson = sub.add_parser("gibson", help="import SemExp's Gibson semantic maps as the sim's maps")
    cmds = gibson.add_subparsers(dest="gibson_cmd", required=True)
    imp = cmds.add_parser("import", help="<split>_info.pbz2 (SemExp's objectnav_gibson data) -> DIR/<Scene>.npz",
                          description="Reads the pickle without running anything in it (only numpy arrays are "
                          "built), and writes one npz a floor. Point LFG_SIM_GIBSON_DIR (or lfg eval --houses) at "
                          "DIR; Habitat's content/<Scene>_episodes.json.gz beside the maps are read as they come.")
    imp.add_argument("info", type=Path, help="e.g. data/datasets/objectnav/gibson/v1.1/val/val_info.pbz2")
    imp.add_argument("--out", type=Path, required=True, help="folder for the maps")
    imp.add_argument("--scenes", default="", help="comma-separated scene names (default: all)")
    imp.set_defaults(fn=_cmd_import)


def _cmd_import(args: argparse.Namespace) -> int:
    from lab.gibson_import import import_semexp_info

    scenes = {s.strip() for s in args.scenes.split(",") if s.strip()} or None
    written = import_semexp_info(args.info, args.out, scenes)
    for path in written:
        print(path)
    print(f"{len(written)} maps in {args.out}")
    return 0
