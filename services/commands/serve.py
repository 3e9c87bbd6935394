"""``pdmp serve sampler|planner|map-trainer|sensor|router``: run one service process.

Every service takes the common zenoh flags (``--mode``, ``--connect``, ``--listen``,
``--no-multicast-scouting``, ``--config``, ``--namespace``); environment variables (``PDMP_*``, see
docs/deploy.md) give the defaults so containers are configured by environment.
"""

from __future__ import annotations

import argparse
import importlib

# service name -> module under pdmp_services (each has register_args(parser) and main(args))
SERVICES = {
    "sampler": "sampler",
    "planner": "planner",
    "map-trainer": "map_trainer",
    "sensor": "sensor",
    "router": "router",
}
HELP = {
    "sampler": "morph configuration batches through the current maps and publish them",
    "planner": "answer planning requests from local sample buckets",
    "map-trainer": "learn occupancy maps from point data and publish versioned weights",
    "sensor": "publish simulated depth points of a scene, as a camera driver would",
    "router": "a zenoh router (session in router mode), e.g. where zenohd is not installed",
}


def _runner(module: str):
    def run(args: argparse.Namespace) -> int:
        return importlib.import_module(f"pdmp_services.{module}").main(args)

    return run


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("serve", help="run a pdmp service over zenoh", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    for name, module in SERVICES.items():
        sp = sub.add_parser(name, help=HELP[name], description=HELP[name])
        importlib.import_module(f"pdmp_services.{module}").register_args(sp)
        sp.set_defaults(func=_runner(module))
