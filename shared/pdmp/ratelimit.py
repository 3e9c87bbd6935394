"""How often a repeated event is logged: the first few occurrences, then every ``every``-th, so a
flood (a hostile peer, a degenerate map) cannot fill the disk while the counts stay exact."""

from __future__ import annotations


def log_sparingly(n: int, first: int = 20, every: int = 1000) -> bool:
    """Whether the ``n``-th occurrence (1-based) of an event is logged: ``n <= first``, or every
    ``every``-th after that."""
    return n <= first or n % every == 0
