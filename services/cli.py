"""The ``pdmp`` console script: ``pdmp scene|plan|bench|serve|request|demo ...``."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .commands import COMMAND_MODULES

log = logging.getLogger("pdmp")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pdmp",
        description="Parallelised Diffeomorphic Sampling-based Motion Planning: library tools and Zenoh services.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"pdmp_services.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pdmp_services.commands.{name}":
                continue  # command not built yet
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from pdmp.errors import PdmpError

    try:
        return int(args.func(args) or 0)
    except PdmpError as exc:
        print(f"pdmp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
