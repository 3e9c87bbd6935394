"""``pdmp serve router``: a zenoh session in router mode, standing in for ``zenohd`` where that binary
is not installed (compose uses the ``eclipse/zenoh`` image instead). Listens on ``--listen`` (default:
``PDMP_ZENOH_LISTEN``, else the ``--config`` file's endpoints, else ``tcp/0.0.0.0:7447``) and routes between client-mode services until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import time

from ..common import SignalSwitch, add_zenoh_args, open_session

log = logging.getLogger("pdmp_services.router")
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def register_args(p: argparse.ArgumentParser) -> None:
    add_zenoh_args(p)


def default_listen(args: argparse.Namespace) -> None:
    """Listen on :data:`DEFAULT_LISTEN` only when nothing else says where: no ``--listen``, no
    ``PDMP_ZENOH_LISTEN`` and no ``--config`` file (whose ``tls/...`` endpoints a flag would override)."""
    if not (args.listen or os.environ.get("PDMP_ZENOH_LISTEN") or args.config):
        args.listen = [DEFAULT_LISTEN]


def main(args: argparse.Namespace) -> int:
    args.mode = "router"
    default_listen(args)
    stop = SignalSwitch(on=(signal.SIGINT, signal.SIGTERM))
    stop.install()
    session = open_session(args)
    try:
        log.warning("router listening on %s", ", ".join(args.listen or []) or f"the endpoints of {args.config}")
        while not stop.value:
            time.sleep(0.2)
        return 0
    finally:
        session.close()
