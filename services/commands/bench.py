"""``pdmp bench <name>``: the benchmarks of ``pdmp.bench``.

Each benchmark is a module ``pdmp.bench.<name>`` exposing ``HELP`` (one line), ``add_arguments(parser)``,
``run_from_args(args) -> dict`` (JSON-able result) and ``format_summary(result) -> str``. This command
adds the common ``--json FILE`` option, prints the summary and writes the JSON (``planners --transport
zenoh`` gets its sampler-process feed from :mod:`pdmp_services.bench_zenoh` here). A benchmark listed in
``BENCHMARKS`` whose module does not exist yet is left out of the CLI.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

BENCHMARKS = ("feasibility", "planners", "mbm")


def _run_planners(mod, args: argparse.Namespace) -> dict[str, Any]:
    """``bench planners``: with ``--transport zenoh`` the sampler-process feed of
    :mod:`pdmp_services.bench_zenoh` (the core library knows no zenoh), always closed here."""
    if getattr(args, "transport", "inproc") != "zenoh":
        return mod.run_from_args(args)
    import signal
    import sys

    from ..bench_zenoh import ZenohSamplerFeeds

    # SIGTERM would end the process without ``finally``: make it unwind, so the sampler is ended too
    old = signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        with ZenohSamplerFeeds() as feeds:
            return mod.run_from_args(args, bucket_feed=feeds)
    finally:
        signal.signal(signal.SIGTERM, old)


def _runner(mod):
    def run(args: argparse.Namespace) -> int:
        if mod.__name__ == "pdmp.bench.planners":
            result = _run_planners(mod, args)
        else:
            result = mod.run_from_args(args)
        print(mod.format_summary(result))
        if args.json:
            from pdmp.bench.planners import write_json

            print(f"wrote {write_json(args.json, result)}")
        return 0

    return run


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="benchmarks (print a summary and save JSON)")
    sub = p.add_subparsers(dest="bench", metavar="BENCHMARK")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    for name in BENCHMARKS:
        try:
            mod = importlib.import_module(f"pdmp.bench.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pdmp.bench.{name}":
                continue  # not built yet
            raise
        bp = sub.add_parser(name, help=getattr(mod, "HELP", name))
        mod.add_arguments(bp)
        bp.add_argument("--json", metavar="FILE", default=None, help="also write the result as JSON here")
        bp.set_defaults(func=_runner(mod))
