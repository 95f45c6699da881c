"""`studio` command line: a thin entry point over the library.

Each room registers its own subcommand with a ``register(subparsers)`` function in its
``cli.py``; modules are imported only when their command runs, so `studio --help` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module with register(subparsers), one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("studio.server.cli", "run the studio: web page, live 3D view, teleoperation, recording"),
    "demo": ("studio.recording.cli", "record scripted demonstrations through the teleoperation path"),
    "episodes": ("studio.episodes.cli", "list, show, label, delete, restore, reindex, export episodes"),
    "train": ("policy.cli", "train the deep predictive learning policy (sknet or baseline)"),
    "eval": ("studio.evaluation.cli", "closed-loop success table over bed heights (paper Table I)"),
    "dagger": ("policy.dagger_cli", "record policy rollouts relabelled by the scripted demonstrator (DAgger)"),
    "average": ("policy.average_cli", "average the weights of policies fine-tuned from one start (model soup)"),
    "probe": ("policy.probe_cli", "which inputs a trained policy's next step follows (images or joints)"),
    "bench": ("studio.bench.cli", "benchmarks printing one JSON object (sim, teleop, policy)"),
    "stream-bvh": ("studio.teleop.cli", "replay a BVH motion file as an IMU-style pose stream"),
}


class CommandError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def option_error(exc, options: dict[str, str], model_level: str) -> CommandError:
    """A settings model's first pydantic validation error as "OPTION: message": ``options`` maps
    field names to the command-line options they come from, ``model_level`` names the field a
    model-wide check (no field in its location) is about."""
    first = exc.errors()[0]
    field = str(first["loc"][0]) if first["loc"] else model_level
    return CommandError(f"{options.get(field, 'a setting')}: {first['msg'].removeprefix('Value error, ')}")


def comma_separated(convert, what: str):
    """An argparse ``type`` for ``A,B,C``: a tuple of ``convert(item)`` (blank items skipped);
    anything ``convert`` rejects is a usage error naming ``what`` was expected."""

    def parse(text: str) -> tuple:
        try:
            return tuple(convert(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}") from None

    return parse


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    from studio import __version__

    parser = argparse.ArgumentParser(prog="studio", description="Repositioning Studio")
    parser.add_argument("--version", action="version", version=f"studio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        importlib.import_module(module).register(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser(only=command) if command else _help_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if not argv else 2
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"studio {command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"studio {command}: interrupted", file=sys.stderr)
        return 130


def _help_parser() -> argparse.ArgumentParser:
    from studio import __version__

    parser = argparse.ArgumentParser(prog="studio", description="Repositioning Studio")
    parser.add_argument("--version", action="version", version=f"studio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text)
    return parser


if __name__ == "__main__":
    # run the imported module's main, so its CommandError is the one subcommands raise
    from studio.cli import main as _main

    sys.exit(_main())
