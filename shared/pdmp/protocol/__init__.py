"""The wire protocol of the pdmp services: key expressions (:mod:`.keys`), messages (:mod:`.messages`)
and their strict msgpack codec (:mod:`.codec`). Pure library: no zenoh here. See ``docs/protocol.md``."""

from .codec import decode, encode
from .keys import DEFAULT_NAMESPACE, Keys, sanitize_id, validate_id
from .messages import (
    DEFAULT_LIMITS,
    MAX_MARGIN_M,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    ErrorKind,
    Limits,
    MapWeights,
    Message,
    PlanReply,
    PlanRequest,
    PointBatch,
    ProtocolError,
    SampleBatch,
    SamplerMode,
    SampleTag,
    Stats,
    TimedTrajectory,
    compare_maps,
)

__all__ = [
    "DEFAULT_LIMITS", "DEFAULT_NAMESPACE", "MAX_MARGIN_M", "MESSAGE_TYPES", "SCHEMA_VERSION", "ErrorKind", "Keys", "Limits",
    "MapWeights", "Message", "PlanReply", "PlanRequest", "PointBatch", "ProtocolError", "SampleBatch",
    "SampleTag", "SamplerMode", "Stats", "TimedTrajectory", "compare_maps", "decode", "encode", "sanitize_id", "validate_id",
]
