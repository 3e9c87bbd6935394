"""``pdmp serve router``: a zenoh session in router mode, standing in for ``zenohd`` where that binary
is not installed (compose uses the ``eclipse/zenoh`` image instead). Listens on ``--listen`` (default
``tcp/0.0.0.0:7447``) and routes between client-mode services until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging
import signal
import time

from ..common import SignalSwitch, add_zenoh_args, open_session

log = logging.getLogger("pdmp_services.router")
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def register_args(p: argparse.ArgumentParser) -> None:
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    args.mode = "router"
    if not args.listen:
        args.listen = [DEFAULT_LISTEN]
    stop = SignalSwitch(on=(signal.SIGINT, signal.SIGTERM))
    stop.install()
    session = open_session(args)
    try:
        log.warning("router listening on %s", ", ".join(args.listen))
        while not stop.value:
            time.sleep(0.2)
        return 0
    finally:
        session.close()
