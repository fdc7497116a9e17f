"""msgpack with numpy arrays, byte-compatible with openpi-client's `msgpack_numpy`.

openpi's websocket protocol sends msgpack maps. A numpy array travels as a map whose keys are msgpack
*bin* (bytes), not str:

    {b"__ndarray__": True, b"data": <C-order raw bytes>, b"dtype": dtype.str, b"shape": [..]}

and a numpy scalar (``np.generic``) as

    {b"__npgeneric__": True, b"data": obj.item(), b"dtype": dtype.str}

Ordinary dict keys stay str. Python floats (and ``np.float64``, which subclasses ``float``) are packed by
msgpack itself as float64, exactly as openpi-client does, so the bytes we write equal the client's.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

_NDARRAY_KEY = b"__ndarray__"
_NPGENERIC_KEY = b"__npgeneric__"

# dtype kinds that have no faithful byte encoding: void/structured, object, complex (openpi refuses them).
_UNSUPPORTED_KINDS = ("V", "O", "c")


class WireFormatError(ValueError):
    """A value cannot be encoded, or a frame does not decode to what the protocol allows."""


def _encode_numpy(obj: Any) -> Any:
    """msgpack `default` hook: called only for objects msgpack cannot pack natively."""
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in _UNSUPPORTED_KINDS:
        raise WireFormatError(
            f"cannot send numpy dtype {obj.dtype} over the wire: expected a bool, integer, unsigned, "
            "float or bytes/str dtype"
        )
    if isinstance(obj, np.ndarray):
        return {
            _NDARRAY_KEY: True,
            # tobytes() is C order whatever the array's memory layout, which is what the reader assumes.
            b"data": obj.tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {_NPGENERIC_KEY: True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot msgpack-encode object of type {type(obj).__name__}")


def _decode_numpy(obj: dict) -> Any:
    """msgpack `object_hook`: turns tagged maps back into numpy arrays and scalars."""
    if _NDARRAY_KEY in obj:
        try:
            dtype = np.dtype(obj[b"dtype"])
            shape = tuple(int(s) for s in obj[b"shape"])
            data = obj[b"data"]
        except (KeyError, TypeError) as err:
            raise WireFormatError(
                f"array map must have bin keys b'data', b'dtype', b'shape'; got keys {sorted(map(repr, obj))}"
            ) from err
        expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if len(data) != expected:
            raise WireFormatError(
                f"array payload has {len(data)} bytes, expected {expected} for dtype {dtype.str} shape {shape}"
            )
        # Copy so that receivers get an ordinary writeable array instead of a view on the frame buffer.
        return np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    if _NPGENERIC_KEY in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj: Any) -> bytes:
    """Serialise `obj` (nested dicts/lists of numbers, str, bytes, numpy arrays and scalars) to bytes."""
    return msgpack.packb(obj, default=_encode_numpy, use_bin_type=True)


def unpackb(data: bytes) -> Any:
    """Inverse of `packb`; also reads every frame that openpi-client's `packb` writes."""
    return msgpack.unpackb(data, object_hook=_decode_numpy, raw=False)


class Packer:
    """Reusable packer (avoids re-creating msgpack's internal buffer per message)."""

    def __init__(self) -> None:
        self._packer = msgpack.Packer(default=_encode_numpy, use_bin_type=True)

    def pack(self, obj: Any) -> bytes:
        return self._packer.pack(obj)
