"""`studio serve [--host 127.0.0.1] [--port 8000] [--viser-port 8080] [--data DIR]`."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="interface for the page and API (default 127.0.0.1; any other host requires the "
                             "access token, printed at start or taken from $STUDIO_TOKEN)")
    parser.add_argument("--port", type=int, default=8000, help="HTTP port of the page and API (default 8000)")
    parser.add_argument("--viser-port", type=int, default=8080, help="port of the 3D view (viser; default 8080)")
    parser.add_argument("--data", type=Path, default=Path("recordings"), help="episode folder (default recordings/)")
    parser.add_argument("--bed-height", type=float, default=None, help="bed height at start, cm (54-73)")
    parser.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    from studio.commands.exceptions import CommandError
    from studio.server.exceptions import WeakToken
    from studio.server.runner import StudioServer
    from studio.server.service import StudioConfig
    from studio.sim.exceptions import InvalidSetting
    from studio.sim.world import DEFAULT_BED_HEIGHT_CM, check_bed_height

    for name in ("port", "viser_port"):
        if not 0 <= getattr(args, name) <= 65535:
            raise CommandError(f"--{name.replace('_', '-')} must be 0-65535, got {getattr(args, name)}")
    try:
        bed = check_bed_height(args.bed_height) if args.bed_height is not None else DEFAULT_BED_HEIGHT_CM
    except InvalidSetting as exc:
        raise CommandError(str(exc)) from None
    config = StudioConfig(host=args.host, port=args.port, viser_port=args.viser_port, data_dir=args.data,
                          bed_height_cm=bed)
    try:
        # the service resolves the token first, so a weak one is refused before anything binds
        StudioServer(config).serve_forever()
    except WeakToken as exc:
        raise CommandError(str(exc)) from None
    except OSError as exc:
        raise CommandError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    return 0
