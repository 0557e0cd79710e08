"""`python -m logs <command>`: one sub-command per pipeline stage.

One convention for every command: `COMMANDS` maps it to the module of its stage, which carries the command's
CLI itself: `add_arguments(parser)` and `run(args) -> int`, and a docstring that is the command's ``--help``
description (``map``: `logs.mapping`, ``localize``: `logs.localize`, ``eval``: `logs.evaluation`, ``render``:
`logs.rendering`, ``demo``: `logs.demo`, ``benchmark``: `logs.benchmark`, ``view``: the `logs.view` package,
``bench``: `logs.bench`). There are no separate ``*_cli`` modules; what a command's CLI builds on lives in
library modules (e.g. ``eval``: `logs.eval_inputs`, `logs.eval_results`, `logs.protocol`).
Errors a user can cause (a bad option, `LogsError`, a missing file or any other `OSError`, running out of
memory) print one line, ``logs <command>: error: ...``, and exit with status 2; Ctrl-C (SIGINT) exits with 130
and SIGTERM with 143, each after one line. Nothing is left half-written because every stage writes its outputs
atomically (`logs.fileio`); an interrupted `logs map` or `logs localize` keeps what it finished for --resume.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from types import FrameType
from typing import NoReturn

from logs.errors import LogsError, Terminated


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (and exit status 2), like every other error of logs."""

    def error(self, message: str) -> NoReturn:
        name = self.prog.removeprefix("python -m ")  # "logs map": the same prefix as every other error
        self.exit(2, f"{name}: error: {message} (see --help)\n")


# command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "map": ("logs.mapping", "posed images of a dataset -> a Gaussian-splatting map directory"),
    "localize": ("logs.localize", "map + query images -> pose file and diagnostics"),
    "eval": ("logs.evaluation", "pose file + ground truth -> metrics table, CSV, JSON, report"),
    "render": ("logs.rendering", "map + pose -> PNG (colour, depth or occupancy)"),
    "demo": ("logs.demo", "the whole pipeline on a built-in synthetic scene"),
    "benchmark": ("logs.benchmark", "a spec of scenes and splits -> maps, poses and one table of results"),
    "view": ("logs.view", "map + poses -> 3D view in the browser (viser): splats, cameras, errors"),
    "bench": ("logs.bench", "time rendering, backward passes and refiner iterations (table, JSON)"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``python -m logs``. Only the module of ``command`` (every module when it is None) is
    imported and gives its sub-parser options: a process loads what its command uses (``localize`` does not
    load mapping's scipy, about 40 MB resident); the others keep their one-line help."""
    parser = Parser(prog="python -m logs", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        if command is not None and name != command:
            sub.add_parser(name, help=help_text, description=help_text)
            continue
        module = importlib.import_module(module_name)
        sub_parser = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip())
        module.add_arguments(sub_parser)
        sub_parser.set_defaults(run=module.run)
    return parser


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise Terminated(signum)


def main(argv: list[str] | None = None) -> int:
    try:
        words = sys.argv[1:] if argv is None else argv
        command = words[0] if words and words[0] in COMMANDS else ""  # "": no command module is needed
        args, unknown = build_parser(command).parse_known_args(argv)
    except SystemExit as done:  # --help, or a bad option (already reported in one line)
        return done.code if isinstance(done.code, int) else 2
    if unknown:
        print(
            f"logs {args.command}: error: unrecognized arguments: {' '.join(unknown)} (see --help)",
            file=sys.stderr,
        )
        return 2
    # After the imports: pycolmap's logging installs a handler that prints a C++ stack trace on SIGTERM.
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.run(args) or 0)
    except (LogsError, OSError) as err:
        print(f"logs {args.command}: error: {err}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"logs {args.command}: error: out of memory", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"logs {args.command}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"logs {args.command}: terminated", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
