"""The subcommands of `lfg` (lab/cli.py), a module per group: each `add_*` function adds one subcommand to the
parser and names the function that runs it."""

from typing import Any

Subparsers = Any  # what ArgumentParser.add_subparsers returns (argparse keeps its class private)
