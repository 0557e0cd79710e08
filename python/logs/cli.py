"""`python -m logs <command>`: one sub-command per pipeline stage.

Each command lives in its own module, which provides `add_arguments(parser)` and `run(args) -> int`.
Errors a user can cause (`LogsError`, `FileNotFoundError`) print one clear line and exit with status 2;
nothing is left half-written because every stage writes its outputs atomically.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from logs.errors import LogsError

# command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "map": ("logs.mapping", "posed images of a dataset -> a Gaussian-splatting map directory"),
    "localize": ("logs.localize", "map + query images -> pose file and diagnostics"),
    "eval": ("logs.evaluate_cli", "pose file + ground truth -> metrics table, CSV, JSON, report"),
    "render": ("logs.render_cli", "map + pose -> PNG (colour, depth or occupancy)"),
    "demo": ("logs.demo", "the whole pipeline on a built-in synthetic scene"),
    "bench": ("logs.bench", "time rendering, backward passes and refiner iterations (table, JSON)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m logs", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        command = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip())
        module.add_arguments(command)
        command.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (LogsError, FileNotFoundError) as err:
        print(f"logs {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"logs {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
