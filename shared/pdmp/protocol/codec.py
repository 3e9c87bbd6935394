"""msgpack codec of the wire messages: :func:`encode` / :func:`decode` with strict validation.

Decoding is bounded before any allocation: the payload size is checked first, then msgpack is
unpacked with per-object caps (``max_bin_len``, ``max_array_len``, ...) and extension types refused,
then the envelope (``v`` = :data:`SCHEMA_VERSION`, ``type``) and every field are checked by the
message's ``from_wire``. Any failure raises :class:`ProtocolError` with a ``reason`` slug.
"""

from __future__ import annotations

from typing import TypeVar

import msgpack

from .messages import DEFAULT_LIMITS, MESSAGE_TYPES, SCHEMA_VERSION, Limits, Message, ProtocolError

M = TypeVar("M", bound=Message)


def _no_ext(code: int, data: bytes) -> None:
    raise ProtocolError(f"msgpack extension type {code} is not allowed", reason="bad_type")


def encode(msg: Message, limits: Limits = DEFAULT_LIMITS) -> bytes:
    """Serialise ``msg`` to msgpack bytes (envelope + fields). Raises ProtocolError if over the size cap."""
    wire = {"v": SCHEMA_VERSION, "type": msg.TYPE}
    wire.update(msg.to_wire())
    data = msgpack.packb(wire, use_bin_type=True)
    if len(data) > limits.max_message_bytes:
        raise ProtocolError(f"{msg.TYPE} is {len(data)} bytes > cap {limits.max_message_bytes}", reason="oversize")
    return data


def decode(data: bytes | bytearray | memoryview, expected: type[M] | None = None, limits: Limits = DEFAULT_LIMITS) -> M:
    """Decode one message from ``data``; with ``expected`` the ``type`` field must match that class.

    Raises :class:`ProtocolError` (``reason`` in ``oversize``, ``not_msgpack``, ``bad_envelope``,
    ``bad_version``, ``bad_type``, ``missing_field``, ``bad_field``, ``bad_array``, ``bad_dtype``,
    ``bad_shape``, ``not_finite``, ``too_large``, ``bad_id``).
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"payload must be bytes, got {type(data).__name__}", reason="bad_type")
    n = len(data)
    if n > limits.max_message_bytes:
        raise ProtocolError(f"message of {n} bytes > cap {limits.max_message_bytes}", reason="oversize")
    max_bin = max(limits.max_weights_bytes, limits.max_array_elements * 8)
    try:
        obj = msgpack.unpackb(
            bytes(data), raw=False, strict_map_key=True, ext_hook=_no_ext, use_list=True,
            max_bin_len=min(max_bin, n), max_str_len=min(1 << 20, n), max_array_len=min(1 << 20, n),
            max_map_len=min(1 << 16, n), max_ext_len=0,
        )
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several types (ExtraData, FormatError, ValueError, ...)
        raise ProtocolError(f"payload is not a valid msgpack message: {type(exc).__name__}: {exc}"[:300],
                            reason="not_msgpack") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"message must be a msgpack map, got {type(obj).__name__}", reason="bad_envelope")
    v = obj.get("v")
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProtocolError("message has no integer schema version 'v'", reason="bad_envelope")
    if v != SCHEMA_VERSION:
        raise ProtocolError(f"schema version {v} is not supported (this side speaks {SCHEMA_VERSION})",
                            reason="bad_version")
    t = obj.get("type")
    cls = MESSAGE_TYPES.get(t) if isinstance(t, str) else None
    if cls is None:
        raise ProtocolError(f"unknown message type {str(t)[:64]!r}", reason="bad_type")
    if expected is not None and cls is not expected:
        raise ProtocolError(f"expected a {expected.TYPE}, got a {cls.TYPE}", reason="bad_type")
    try:
        return cls.from_wire(obj, limits)  # type: ignore[return-value]
    except ProtocolError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError, OverflowError) as exc:
        # belt and braces: a check missed in from_wire still ends as a ProtocolError
        raise ProtocolError(f"malformed {cls.TYPE}: {exc}"[:300], reason="bad_field") from None
