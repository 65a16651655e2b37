"""The ``hypliloc`` command: a thin dispatcher over functions that the tests call directly.

Each subcommand lives in the module that does the work; that module exposes
``add_arguments(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``.
The module is imported only when its subcommand is used, so ``hypliloc simulate`` does not import the model.
The command modules import nothing from this one: ``python -m hypliloc.train`` (torchrun's entry point) and
``python -m hypliloc.bench`` come here from their ``__main__`` blocks.

Errors: a mistake of the user's (a missing or unreadable path, a bad value, a checkpoint or cache that does not fit)
raises ``ValueError`` or an ``OSError`` (``FileNotFoundError``, ``FileExistsError``, ...) whose message names the
thing; :func:`guarded` prints it as one ``hypliloc COMMAND: error: ...`` line and exits 2 (argparse's own exit
status for bad flags), with no traceback; ``--debug`` lets the exception through with its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hypliloc.configfile import CONFIG_COMMANDS as CONFIG_FILE_MODULES

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("hypliloc.sim.simulator", "simulate a city and LiDAR runs, written in the Oxford layout"),
    "preprocess": ("hypliloc.data.preprocess", "sample points, project images and cache a dataset"),
    "train": ("hypliloc.train", "train a model"),
    "evaluate": ("hypliloc.evaluate", "evaluate a checkpoint on the test runs"),
    "bench": ("hypliloc.bench", "measure inference latency, FPS and memory"),
    "show": ("hypliloc.show", "draw a cache's trajectories and one scan's range image and BEV"),
}


#: subcommands that take ``--config FILE`` (their list lives in hypliloc.configfile, which reads the files)
CONFIG_COMMANDS = tuple(CONFIG_FILE_MODULES)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; with ``only`` set, import and add just that subcommand's arguments (its parser is
    ``parser.subcommands[only]``)."""
    parser = argparse.ArgumentParser(
        prog="hypliloc",
        description="HypLiLoc LiDAR pose regression: simulate, preprocess, show, train, evaluate, benchmark.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    parser.subcommands = {}
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_debug_argument(p)
        if name in CONFIG_COMMANDS:
            add_config_file_argument(p)
        if name == only:
            importlib.import_module(module).add_arguments(p)
        parser.subcommands[name] = p
    return parser


#: exceptions that are the user's to fix, reported as one line
USER_ERRORS = (ValueError, OSError)


def add_debug_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--debug", action="store_true", help="on an error, show the full traceback")


def add_config_file_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE.toml",
                        help="defaults for these flags from the file's table for this command (flags override it)")


def apply_config_file(parser: argparse.ArgumentParser, argv: list[str], command: str) -> None:
    """When ``argv`` has ``--config FILE``, make the file's ``[command]`` table ``parser``'s defaults."""
    from hypliloc import configfile

    peek = argparse.ArgumentParser(add_help=False)
    peek.add_argument("--config")
    known, _ = peek.parse_known_args(argv)
    if known.config:
        data = configfile.load(known.config)
        configfile.apply_defaults(parser, data.get(command, {}), known.config, command)


def guarded(prog: str, run, args: argparse.Namespace | None, debug: bool = False) -> int:
    """``run(args)``, with a user error (``USER_ERRORS``) printed as ``PROG: error: MESSAGE`` on stderr and exit
    status 2, and a Ctrl-C as ``PROG: interrupted``, status 130, unless ``args.debug`` (or ``debug``)."""
    try:
        return int(run(args) or 0)
    except USER_ERRORS as err:
        if debug or getattr(args, "debug", False):
            raise
        message = " ".join(str(err).split()) or type(err).__name__
        print(f"{prog}: error: {message} (--debug for the traceback)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # outside the training loop, which handles Ctrl-C itself
        if debug or getattr(args, "debug", False):
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None, command_line: list[str] | None = None) -> int:
    """``hypliloc COMMAND ...`` with ``argv`` (default ``sys.argv[1:]``) as its arguments, the command first. Returns
    the exit status. ``command_line``: the command as typed, for run.json and the resume hints (default
    ``["hypliloc", *argv]``; ``python -m hypliloc.train`` gives its own)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser(only=command)
    if command in CONFIG_COMMANDS:
        rc = guarded(f"hypliloc {command}", lambda _: apply_config_file(parser.subcommands[command], argv[1:],
                                                                         command), None, "--debug" in argv)
        if rc:
            return rc
    args = parser.parse_args(argv)
    args.argv = ["hypliloc", *argv] if command_line is None else list(command_line)
    module = importlib.import_module(COMMANDS[args.command][0])
    return guarded(f"hypliloc {args.command}", module.run, args)


if __name__ == "__main__":
    sys.exit(main())
