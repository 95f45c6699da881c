"""`studio` command line: a thin entry point over the library.

Each verb is one module of this package with a ``register(parser)`` function; modules are imported only when their command runs, so `studio --help` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from studio.commands.exceptions import CommandError

# command -> (module with register(subparsers), one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("studio.commands.serve", "run the studio: web page, live 3D view, teleoperation, recording"),
    "demo": ("studio.commands.demo", "record scripted demonstrations through the teleoperation path"),
    "episodes": ("studio.commands.episodes", "list, show, label, delete, restore, reindex, export episodes"),
    "train": ("studio.commands.train", "train the deep predictive learning policy (sknet or baseline)"),
    "eval": ("studio.commands.evaluate", "closed-loop success table over bed heights (paper Table I)"),
    "dagger": ("studio.commands.dagger", "record policy rollouts relabelled by the scripted demonstrator (DAgger)"),
    "average": ("studio.commands.average", "average the weights of policies fine-tuned from one start (model soup)"),
    "improve": ("studio.commands.improve", "rounds of demonstrator-relabelled rollouts and an anchored fine-tune (resumable)"),
    "headline": ("studio.commands.headline", "the shipped policy's whole recipe, from nine demonstrations (resumable)"),
    "probe": ("studio.commands.probe", "which inputs a trained policy's next step follows (images or joints)"),
    "bench": ("studio.commands.bench", "benchmarks printing one JSON object (sim, teleop, policy, library, autonomy, ik)"),
    "stream-bvh": ("studio.commands.stream_bvh", "replay a BVH motion file as an IMU-style pose stream"),
}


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
    try:
        # building the parser imports the command's module: a Ctrl-C then is an interrupt too
        parser = build_parser(only=command) if command else _help_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0 if not argv else 2
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"studio {command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"studio {command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader left early (`studio train --list-settings | head`): not an error of ours;
        # point stdout at /dev/null so the interpreter's final flush does not raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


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
    from studio.commands.main import main as _main

    sys.exit(_main())
