"""The ``hypliloc`` command: a thin dispatcher over functions that the tests call directly.

Each subcommand lives in the module that does the work; that module exposes
``add_arguments(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``.
The module is imported only when its subcommand is used, so ``hypliloc simulate`` does not import the model.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("hypliloc.data.simulator", "simulate a city and LiDAR runs, written in the Oxford layout"),
    "preprocess": ("hypliloc.data.preprocess", "sample points, project images and cache a dataset"),
    "train": ("hypliloc.train", "train a model"),
    "evaluate": ("hypliloc.evaluate", "evaluate a checkpoint on the test runs"),
    "bench": ("hypliloc.bench", "measure inference latency, FPS and memory"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; with ``only`` set, import and add just that subcommand's arguments."""
    parser = argparse.ArgumentParser(
        prog="hypliloc",
        description="HypLiLoc LiDAR pose regression: simulate, preprocess, train, evaluate, benchmark.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == only:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    args = build_parser(only=command).parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
