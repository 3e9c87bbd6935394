"""``pdmp demo``: router, sensor, map-trainer, sampler and two planners on loopback, then planning
requests for the built-in scenes through the client; prints a table and shuts everything down."""

from __future__ import annotations

import argparse


def _run(args: argparse.Namespace) -> int:
    from pdmp_services.demo import run_demo

    return run_demo(args)


def register(subparsers: argparse._SubParsersAction) -> None:
    from pdmp_services.demo import register_args

    p = subparsers.add_parser("demo", help="run the distributed system on loopback and plan the built-in scenes",
                              description=__doc__)
    register_args(p)
    p.set_defaults(func=_run)
