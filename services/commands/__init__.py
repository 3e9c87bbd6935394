"""Subcommands of the ``pdmp`` console script. Each module exposes ``register(subparsers)``, which adds
its parser and sets ``func`` (called with the parsed args; returns an exit code)."""

# Module names under pdmp_services.commands, in --help order.
COMMAND_MODULES = ("scene", "plan", "bench", "serve", "request", "demo")
