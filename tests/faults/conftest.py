"""Fixtures of the fault-injection suite (defined in :mod:`faultlib`, shared with the benchmark)."""

from faultlib import easy_query, faults_system, system  # noqa: F401
