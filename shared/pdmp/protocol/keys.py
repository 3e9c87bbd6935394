"""Zenoh key expressions of a pdmp deployment, all under ``pdmp/<ns>/`` (default ``ns`` = ``default``).

===========================================  ==========================  ====================================
key                                          kind                        payload
===========================================  ==========================  ====================================
``pdmp/<ns>/samples/<robot>/<map_id>``       pub/sub (drop oldest)       :class:`SampleBatch`
``pdmp/<ns>/plan/<instance>``                queryable, one per planner  :class:`PlanRequest` -> :class:`PlanReply`
``pdmp/<ns>/points/<map_id>``                pub/sub                     :class:`PointBatch`
``pdmp/<ns>/maps/<map_id>``                  pub/sub (BLOCK) + queryable :class:`MapWeights` (latest for late joiners)
``pdmp/<ns>/stats/<service>/<instance>``     pub/sub, periodic           :class:`Stats`
``pdmp/<ns>/alive/<service>/<instance>``     liveliness token            (none)
===========================================  ==========================  ====================================

Exactly-once planning: each planner declares its own queryable ``plan/<instance>`` and a liveliness
token ``alive/planner/<instance>``; a client picks ONE live instance per request and queries its key
(never a wildcard), so two planners never both answer. Ids are validated (:func:`validate_id`) so a
name can never inject ``*``, ``$``, ``/`` or ``#`` into a key expression.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .messages import ProtocolError

DEFAULT_NAMESPACE = "default"
ROOT = "pdmp"
SERVICES = ("sampler", "planner", "map-trainer", "sensor", "router", "client")
# An id is one key chunk: letters, digits, '_', '-', '.', starting with a letter/digit, <= 64 chars.
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")


def validate_id(value: object, what: str = "id") -> str:
    """Return ``value`` if it is a safe single key chunk, else raise :class:`ProtocolError` naming ``what``."""
    if not isinstance(value, str) or not _ID_RE.match(value) or ".." in value:
        raise ProtocolError(
            f"{what} {value!r} is not a valid id (1-64 chars of [A-Za-z0-9_.-], starting alphanumeric)",
            reason="bad_id",
        )
    return value


def sanitize_id(value: str) -> str:
    """Map an arbitrary string (e.g. a hostname) to a valid id by replacing bad characters with ``-``."""
    s = re.sub(r"[^A-Za-z0-9_.\-]", "-", value).strip("-.") or "x"
    s = re.sub(r"\.{2,}", ".", s)
    if not s[0].isalnum():
        s = "x" + s
    return s[:64]


@dataclass(frozen=True)
class Keys:
    """Key expressions for one namespace. ``Keys("lab1").samples("panda", "divider")``."""

    namespace: str = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        validate_id(self.namespace, "namespace")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.namespace}"

    # -- sample batches
    def samples(self, robot: str, map_id: str) -> str:
        return f"{self.prefix}/samples/{validate_id(robot, 'robot')}/{validate_id(map_id, 'map_id')}"

    def samples_for_robot(self, robot: str) -> str:
        return f"{self.prefix}/samples/{validate_id(robot, 'robot')}/*"

    @property
    def samples_all(self) -> str:
        return f"{self.prefix}/samples/*/*"

    # -- planning queryables
    def plan(self, instance: str) -> str:
        return f"{self.prefix}/plan/{validate_id(instance, 'instance')}"

    # -- point data
    def points(self, map_id: str) -> str:
        return f"{self.prefix}/points/{validate_id(map_id, 'map_id')}"

    @property
    def points_all(self) -> str:
        return f"{self.prefix}/points/*"

    # -- map weights (publication + latest-weights queryable on the same keys)
    def maps(self, map_id: str) -> str:
        return f"{self.prefix}/maps/{validate_id(map_id, 'map_id')}"

    @property
    def maps_all(self) -> str:
        return f"{self.prefix}/maps/*"

    # -- stats and liveliness
    def stats(self, service: str, instance: str) -> str:
        return f"{self.prefix}/stats/{validate_id(service, 'service')}/{validate_id(instance, 'instance')}"

    def stats_all(self, service: str = "*") -> str:
        svc = service if service == "*" else validate_id(service, "service")
        return f"{self.prefix}/stats/{svc}/*"

    def alive(self, service: str, instance: str) -> str:
        return f"{self.prefix}/alive/{validate_id(service, 'service')}/{validate_id(instance, 'instance')}"

    def alive_all(self, service: str = "*") -> str:
        svc = service if service == "*" else validate_id(service, "service")
        return f"{self.prefix}/alive/{svc}/*"

    # -- parsing received keys
    def _tail(self, key: str, kind: str, n: int) -> tuple[str, ...]:
        parts = str(key).split("/")
        if len(parts) != 3 + n or parts[0] != ROOT or parts[1] != self.namespace or parts[2] != kind:
            raise ProtocolError(f"key {key!r} is not a {kind} key of namespace {self.namespace!r}", reason="bad_key")
        return tuple(validate_id(p, f"{kind} key chunk") for p in parts[3:])

    def parse_samples(self, key: str) -> tuple[str, str]:
        """``pdmp/<ns>/samples/<robot>/<map_id>`` -> ``(robot, map_id)``."""
        robot, map_id = self._tail(key, "samples", 2)
        return robot, map_id

    def parse_points(self, key: str) -> str:
        return self._tail(key, "points", 1)[0]

    def parse_maps(self, key: str) -> str:
        return self._tail(key, "maps", 1)[0]

    def parse_alive(self, key: str) -> tuple[str, str]:
        """``pdmp/<ns>/alive/<service>/<instance>`` -> ``(service, instance)``."""
        service, instance = self._tail(key, "alive", 2)
        return service, instance

    def parse_stats(self, key: str) -> tuple[str, str]:
        service, instance = self._tail(key, "stats", 2)
        return service, instance
