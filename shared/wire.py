"""The wire encoding of bus messages, defined once (docs/architecture.md, "Payload conventions").

Every payload is a msgpack map: an envelope (``kind``, ``schema_version``, ``robot_id``, ``seq``,
``stamp_s``) plus the message's fields. Numpy arrays travel as ``{"dtype", "shape", "data"}`` and are
checked against a per-field spec (dtype, rank, trailing dimensions, size limit). Decoding never
raises anything but :class:`DecodeError`, whose ``reason`` is a short label used for counters.

The message types built on this machinery are in ``shared/messages.py``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer, ValidationError, field_validator

from shared.keys import validate_chunk

SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = frozenset({SCHEMA_VERSION})
MAX_MESSAGE_BYTES = 16 * 1024 * 1024
MAX_LABEL_CHARS = 48
_LABEL = re.compile(r"^[a-z0-9][a-z0-9 _\-]*$")


class DecodeError(ValueError):
    """A payload that does not fit its contract; ``reason`` labels the counter it is counted under."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# ----------------------------------------------------------------------------------------------
# Field types


@dataclass(frozen=True)
class ArraySpec:
    dtype: str
    ndim: int
    max_bytes: int
    trailing: tuple[int, ...] = ()

    def check(self, value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):
            array = value
        elif isinstance(value, dict):
            array = self._from_wire(value)
        else:
            raise ValueError(f"expected an array map, got {type(value).__name__}")
        if array.dtype != np.dtype(self.dtype):
            raise ValueError(f"dtype {array.dtype} where {self.dtype} is required")
        if array.ndim != self.ndim:
            raise ValueError(f"rank {array.ndim} where {self.ndim} is required")
        if self.trailing and tuple(array.shape[-len(self.trailing):]) != self.trailing:
            raise ValueError(f"shape {array.shape} must end in {self.trailing}")
        if array.nbytes > self.max_bytes:
            raise ValueError(f"{array.nbytes} bytes exceeds the limit of {self.max_bytes}")
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            raise ValueError("array holds NaN or infinite values")
        return array

    def _from_wire(self, value: dict) -> np.ndarray:
        if set(value) != {"dtype", "shape", "data"}:
            raise ValueError("array map needs exactly dtype, shape and data")
        dtype, shape, data = value["dtype"], value["shape"], value["data"]
        if dtype != self.dtype:
            raise ValueError(f"dtype {dtype!r} where {self.dtype} is required")
        if not isinstance(shape, (list, tuple)) or not all(isinstance(n, int) and n >= 0 for n in shape):
            raise ValueError(f"bad shape {shape!r}")
        if not isinstance(data, bytes):
            raise ValueError("array data must be bytes")
        expected = math.prod(shape) * np.dtype(dtype).itemsize
        if expected > self.max_bytes:
            raise ValueError(f"{expected} bytes exceeds the limit of {self.max_bytes}")
        if len(data) != expected:
            raise ValueError(f"shape {tuple(shape)} needs {expected} bytes, got {len(data)}")
        return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape)


def _array_to_wire(array: np.ndarray) -> dict:
    array = np.ascontiguousarray(array)
    return {"dtype": array.dtype.name, "shape": list(array.shape), "data": array.tobytes()}


def WireArray(dtype: str, ndim: int, max_bytes: int, trailing: tuple[int, ...] = ()) -> Any:
    """A numpy field validated against an :class:`ArraySpec` and sent as (dtype, shape, bytes)."""
    spec = ArraySpec(dtype, ndim, max_bytes, trailing)
    return Annotated[np.ndarray, BeforeValidator(spec.check), PlainSerializer(_array_to_wire)]


def _check_label(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError("label must be a string")
    if not 0 < len(value) <= MAX_LABEL_CHARS or not _LABEL.match(value):
        raise ValueError(f"label {value[:60]!r} is not a lower-case name of at most {MAX_LABEL_CHARS} chars")
    return value


def _check_robot(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError("robot id must be a string")
    validate_chunk(value, "robot id")
    return value


Label = Annotated[str, BeforeValidator(_check_label)]
RobotId = Annotated[str, BeforeValidator(_check_robot)]
EpisodeId = Annotated[str, Field(min_length=1, max_length=128)]
NonNegInt = Annotated[int, Field(ge=0)]
Metres = Annotated[float, Field(ge=-1e5, le=1e5)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]

MB = 1024 * 1024


class WireModel(BaseModel):
    """Base of every contract (messages and their parts)."""

    # strict: an untrusted payload is not coerced ("3" is not an int); NaN and inf are refused.
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False,
                              arbitrary_types_allowed=True)


# ----------------------------------------------------------------------------------------------
# The envelope, encoding and decoding


class Message(WireModel):
    """The envelope every message carries; ``kind`` names the message type on the wire."""

    kind: ClassVar[str]
    schema_version: int = SCHEMA_VERSION
    robot_id: RobotId
    seq: NonNegInt
    stamp_s: Annotated[float, Field(ge=0.0)]

    @field_validator("schema_version")
    @classmethod
    def _known_schema(cls, value: int) -> int:
        if value not in SUPPORTED_SCHEMA_VERSIONS:
            raise ValueError(f"unknown schema version {value}")
        return value


M = TypeVar("M", bound=Message)


def encode(message: Message) -> bytes:
    body = message.model_dump(mode="python")
    body["kind"] = message.kind
    if "action" in body:  # an Action enum member: msgpack packs the plain int
        body["action"] = int(body["action"])
    return msgpack.packb(body, use_bin_type=True)


def decode(payload: bytes, expected: type[M], max_bytes: int = MAX_MESSAGE_BYTES) -> M:
    """Parse and validate a payload as ``expected``; raises DecodeError, never anything else."""
    if len(payload) > max_bytes:
        raise DecodeError("too_large", f"{len(payload)} bytes > {max_bytes}")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=False, max_bin_len=max_bytes,
                               max_str_len=1 * MB, max_array_len=100_000, max_map_len=100_000)
    except Exception as exc:  # msgpack raises several unrelated types for corrupt input
        raise DecodeError("not_msgpack", str(exc)[:200]) from None
    if not isinstance(body, dict):
        raise DecodeError("not_a_map", f"payload is a {type(body).__name__}")
    kind = body.pop("kind", None)
    if kind != expected.kind:
        raise DecodeError("wrong_kind", f"kind {kind!r} where {expected.kind!r} is expected")
    version = body.get("schema_version")
    # type first: a list or a map is not hashable, and `in` a frozenset would raise TypeError
    if type(version) is not int or version not in SUPPORTED_SCHEMA_VERSIONS:
        raise DecodeError("unknown_schema", f"schema version {str(version)[:60]}")
    try:
        return expected.model_validate(body)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ()))
        raise DecodeError("invalid", f"{where}: {first.get('msg')}") from None
    except Exception as exc:  # a validator's own error, or a structure nested too deep: still the sender's fault
        raise DecodeError("invalid", f"{type(exc).__name__}: {str(exc)[:200]}") from None
