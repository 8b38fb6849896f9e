"""The parameter protocol's store: a few real parameters with their MAVLink encodings.

PX4 sends parameter values *bytewise* (an int32 parameter travels as the float whose bytes are
the int's bytes; ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``), ArduPilot *C-cast* (the
float is the value; ``PARAM_ENCODE_C_CAST``) [mavlink-reference.md §2.6, §7.2].
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from link.mavlink import dialect

__all__ = ["ParamEncoding", "ParamSpec", "ParamStore", "ParamType", "UnknownParamError"]


class UnknownParamError(KeyError):
    """A parameter name or index the autopilot does not have."""


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE values [common.xml]."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    REAL32 = 9


class ParamEncoding(enum.Enum):
    BYTEWISE = "bytewise"
    C_CAST = "c_cast"


_INT_FORMATS = {
    ParamType.UINT8: "<B", ParamType.INT8: "<b", ParamType.UINT16: "<H",
    ParamType.INT16: "<h", ParamType.UINT32: "<I", ParamType.INT32: "<i",
}
_INT_RANGES = {
    ParamType.UINT8: (0, 255), ParamType.INT8: (-128, 127), ParamType.UINT16: (0, 65535),
    ParamType.INT16: (-32768, 32767), ParamType.UINT32: (0, 2**32 - 1),
    ParamType.INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (≤ 16 characters), default, MAVLink type and a one-line meaning."""

    name: str
    default: float
    type: ParamType = ParamType.REAL32
    doc: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter names have 1..16 characters, got {self.name!r}")


class ParamStore:
    """Parameter values in a fixed order (the index of PARAM_VALUE), with one encoding."""

    def __init__(self, specs: list[ParamSpec], encoding: ParamEncoding) -> None:
        self._specs = list(specs)
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        if len(self._index) != len(self._specs):
            raise ValueError("duplicate parameter names")
        self._values = [float(s.default) for s in self._specs]
        self.encoding = encoding

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def names(self) -> list[str]:
        return [s.name for s in self._specs]

    def get(self, name: str) -> float:
        try:
            return self._values[self._index[name]]
        except KeyError:
            raise UnknownParamError(name) from None

    def index_of(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise UnknownParamError(name) from None

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._specs):
            raise UnknownParamError(f"index {index}")
        return self._specs[index].name

    def set(self, name: str, value: float) -> float:
        """Store ``value`` (rounded and clipped to the parameter's integer type); returns it."""
        i = self.index_of(name)
        spec = self._specs[i]
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
        if spec.type in _INT_RANGES:
            lo, hi = _INT_RANGES[spec.type]
            value = float(min(max(round(value), lo), hi))
        self._values[i] = value
        return value

    # ------------------------------------------------------------------ wire encoding

    def encode(self, name: str) -> float:
        """The float that carries ``name``'s value in PARAM_VALUE.param_value."""
        spec = self._specs[self.index_of(name)]
        value = self.get(name)
        if spec.type == ParamType.REAL32 or self.encoding is ParamEncoding.C_CAST:
            return value
        raw = struct.pack(_INT_FORMATS[spec.type], int(value)).ljust(4, b"\x00")
        return struct.unpack("<f", raw)[0]

    def decode(self, name: str, wire_value: float) -> float:
        """The value a PARAM_SET.param_value means for ``name``."""
        spec = self._specs[self.index_of(name)]
        if spec.type == ParamType.REAL32 or self.encoding is ParamEncoding.C_CAST:
            return float(wire_value)
        raw = struct.pack("<f", wire_value)
        size = struct.calcsize(_INT_FORMATS[spec.type])
        return float(struct.unpack(_INT_FORMATS[spec.type], raw[:size])[0])

    def value_message(self, name: str) -> dialect.MAVLink_param_value_message:
        i = self.index_of(name)
        return dialect.MAVLink_param_value_message(
            param_id=name.encode("ascii"), param_value=self.encode(name),
            param_type=int(self._specs[i].type), param_count=len(self._specs), param_index=i,
        )
