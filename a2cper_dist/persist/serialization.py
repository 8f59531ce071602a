"""Safe, versioned (de)serialization for checkpoints: msgpack with explicit limits, never pickle.

A file is one msgpack map::

    {"magic": "a2cper", "kind": <str>, "schema": FILE_FORMAT_VERSION, "crc32": <int>, "payload": <map>}

``crc32`` is ``zlib.crc32`` of the payload's msgpack bytes. The envelope is read first with the
payload skipped (``msgpack.Unpacker`` with ``max_buffer_size=max_bytes`` and every ``max_*_len``
set), and the payload is decoded only once magic, kind, schema and checksum are right.

The payload may hold ``None``, bools, ints, floats, str, bytes, lists (tuples are
written as lists), maps with str or bytes keys, and two msgpack ExtTypes:

* ``EXT_NDARRAY`` (code 1): a numpy array. The ext data is itself a msgpack array
  ``[dtype, shape, raw]``: ``dtype`` is the little-endian ``numpy.dtype.str`` of one of
  ``ALLOWED_DTYPES`` (``"<f4" "<f8" "<i8" "<i4" "|b1" "|u1"``), ``shape`` a list of
  non-negative ints and ``raw`` the C-order bytes, exactly ``prod(shape) * itemsize`` of them.
* ``EXT_BIGINT`` (code 2): a Python int outside msgpack's native range
  ``[-2**63, 2**64)`` (numpy's PCG64 state holds 128-bit ints), as signed big-endian
  two's-complement bytes (at most ``MAX_BIGINT_BYTES``).

Numpy scalars of an allowed dtype are written as the equivalent Python scalar.

Reading refuses, with a ``SerializationError`` naming the source and the problem:
data larger than ``max_bytes`` (checked before any parsing), anything that looks like
a pickle stream, truncated or corrupted msgpack, trailing bytes, a wrong magic, kind or
schema, a checksum mismatch, an unknown ext code (msgpack timestamps included), a dtype off the whitelist, an
array whose shape disagrees with its byte count and bool arrays with bytes other than 0/1.
No code path here (or anywhere in the package) calls pickle. Memory stays bounded by a small
multiple of ``max_bytes``: arrays are built only from bytes actually present.
"""

from __future__ import annotations

import math
import os
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

MAGIC = "a2cper"
FILE_FORMAT_VERSION = 1
"""Bump when the envelope or the ext encodings change; files of another version are refused."""

EXT_NDARRAY = 1
EXT_BIGINT = 2

ALLOWED_DTYPES = frozenset({"<f4", "<f8", "<i8", "<i4", "|b1", "|u1"})
"""Little-endian ``dtype.str`` of the array dtypes that may be stored: ``<f4 <f8 <i8 <i4 |b1 |u1``."""

MAX_NDIM = 32
MAX_BIGINT_BYTES = 64
MAX_DEPTH = 64
"""Nesting of maps/lists a payload may have (the msgpack C unpacker has its own, larger, limit)."""

ENVELOPE_KEYS = ("magic", "kind", "schema", "crc32", "payload")

_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1
_PICKLE_PROTOCOLS = range(2, 6)


class SerializationError(ValueError):
    """A file or byte string was refused (or a payload cannot be written)."""


# --- writing --------------------------------------------------------------------------------


def _encode_array(a: np.ndarray) -> msgpack.ExtType:
    dtype = a.dtype.newbyteorder("<")  # always little-endian on disk; a no-op for one-byte types
    if dtype.str not in ALLOWED_DTYPES:
        raise SerializationError(f"cannot pack an array of dtype {a.dtype!r}: allowed are {sorted(ALLOWED_DTYPES)}")
    if a.ndim > MAX_NDIM:
        raise SerializationError(f"cannot pack an array with {a.ndim} dimensions (max {MAX_NDIM})")
    a = np.asarray(a, dtype=dtype, order="C")  # (ascontiguousarray would turn 0-d into 1-d)
    body = msgpack.packb([dtype.str, list(a.shape), a.tobytes(order="C")], use_bin_type=True)
    return msgpack.ExtType(EXT_NDARRAY, body)


def _encode_bigint(v: int) -> msgpack.ExtType:
    n = (v.bit_length() + 8) // 8  # room for the sign bit
    if n > MAX_BIGINT_BYTES:
        raise SerializationError(f"cannot pack an int of {v.bit_length()} bits (max {8 * MAX_BIGINT_BYTES - 1})")
    return msgpack.ExtType(EXT_BIGINT, v.to_bytes(n, "big", signed=True))


def _to_wire(obj: Any, depth: int = 0) -> Any:
    if depth > MAX_DEPTH:
        raise SerializationError(f"payload nested deeper than {MAX_DEPTH} levels")
    if obj is None or isinstance(obj, (bool, float, str, bytes)):
        return obj
    if isinstance(obj, int):
        return obj if _INT_MIN <= obj <= _INT_MAX else _encode_bigint(obj)
    if isinstance(obj, np.ndarray):
        return _encode_array(obj)
    if isinstance(obj, np.generic):
        if obj.dtype.newbyteorder("<").str not in ALLOWED_DTYPES:
            raise SerializationError(f"cannot pack a numpy scalar of dtype {obj.dtype!r}")
        return _to_wire(obj.item(), depth)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, bytes)):
                raise SerializationError(f"map keys must be str or bytes, got {type(k).__name__} {k!r}")
            out[k] = _to_wire(v, depth + 1)
        return out
    if isinstance(obj, (list, tuple)):
        return [_to_wire(v, depth + 1) for v in obj]
    raise SerializationError(f"cannot pack an object of type {type(obj).__name__}")


def pack(kind: str, payload: dict) -> bytes:
    """The msgpack envelope ``{"magic", "kind", "schema", "crc32", "payload"}`` around ``payload``.

    ``crc32`` is ``zlib.crc32`` of the payload's msgpack bytes (msgpack has no checksum of its own:
    without it a flipped byte inside an array's data would load silently).
    """
    if not isinstance(kind, str) or not kind:
        raise SerializationError(f"kind must be a non-empty str, got {kind!r}")
    if not isinstance(payload, dict):
        raise SerializationError(f"payload must be a dict, got {type(payload).__name__}")
    body = msgpack.packb(_to_wire(payload), use_bin_type=True)
    packer = msgpack.Packer(use_bin_type=True)
    head = [packer.pack_map_header(len(ENVELOPE_KEYS))]
    envelope = (("magic", MAGIC), ("kind", kind), ("schema", FILE_FORMAT_VERSION), ("crc32", zlib.crc32(body)))
    for key, value in envelope:
        head += [packer.pack(key), packer.pack(value)]
    head.append(packer.pack("payload"))
    return b"".join(head) + body


# --- reading --------------------------------------------------------------------------------


def _limits(n: int) -> dict[str, int]:
    """msgpack limits for a buffer of ``n`` bytes: no item can be longer than the buffer."""
    n = max(int(n), 1)
    return dict(max_str_len=n, max_bin_len=n, max_array_len=n, max_map_len=max(n // 2, 1), max_ext_len=n)


def _decode_array(body: bytes, source: str) -> np.ndarray:
    def bad(problem: str) -> SerializationError:
        return SerializationError(f"{source}: invalid array ext: {problem}")

    def no_ext(code: int, _: bytes) -> None:
        raise bad(f"nested ext code {code}")

    try:
        header = msgpack.unpackb(body, raw=False, strict_map_key=True, use_list=True, ext_hook=no_ext,
                                 **_limits(len(body)))
    except SerializationError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException) as e:
        raise bad(f"corrupt header ({type(e).__name__}: {e})") from None
    if not (isinstance(header, list) and len(header) == 3):
        raise bad("expected [dtype, shape, data]")
    dtype, shape, raw = header
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise bad(f"dtype {dtype!r} is not allowed (allowed: {sorted(ALLOWED_DTYPES)})")
    if not (isinstance(shape, list) and len(shape) <= MAX_NDIM
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)):
        raise bad(f"shape {shape!r} is not a list of at most {MAX_NDIM} non-negative ints")
    if not isinstance(raw, bytes):
        raise bad(f"data is {type(raw).__name__}, not bytes")
    dt = np.dtype(dtype)
    need = math.prod(shape) * dt.itemsize  # Python ints: no overflow, nothing allocated yet
    if need != len(raw):
        raise bad(f"shape {shape} of {dtype} needs {need} bytes but {len(raw)} are present")
    if dt == np.bool_ and raw and np.frombuffer(raw, np.uint8).max() > 1:
        raise bad("bool array holds bytes other than 0 and 1")
    return np.frombuffer(raw, dtype=dt).reshape(tuple(shape)).copy()


def _decode_bigint(body: bytes, source: str) -> int:
    if not 1 <= len(body) <= MAX_BIGINT_BYTES:
        raise SerializationError(f"{source}: invalid bigint ext of {len(body)} bytes (1..{MAX_BIGINT_BYTES})")
    return int.from_bytes(body, "big", signed=True)


def _check_tree(obj: Any, source: str, depth: int = 0) -> None:
    """Only the types this module writes may come back (msgpack would also yield Timestamps)."""
    if depth > MAX_DEPTH:
        raise SerializationError(f"{source}: payload nested deeper than {MAX_DEPTH} levels")
    if isinstance(obj, dict):
        for v in obj.values():
            _check_tree(v, source, depth + 1)
    elif isinstance(obj, list):
        for v in obj:
            _check_tree(v, source, depth + 1)
    elif not (obj is None or isinstance(obj, (bool, int, float, str, bytes, np.ndarray))):
        raise SerializationError(f"{source}: unsupported value of type {type(obj).__name__} (unknown ext code?)")


def _read_envelope(data: bytes, max_bytes: int, source: str) -> tuple[dict, slice | None]:
    """The envelope's fields other than the payload, and the payload's byte range (not decoded)."""

    def no_ext(code: int, _: bytes) -> None:
        raise SerializationError(f"{source}: unexpected msgpack ext code {code} in the envelope")

    up = msgpack.Unpacker(None, max_buffer_size=max_bytes, raw=False, strict_map_key=True, use_list=True,
                          ext_hook=no_ext, **_limits(max_bytes))
    up.feed(data)
    try:
        n = up.read_map_header()
    except ValueError:
        raise SerializationError(f"{source}: not an a2cper file (no magic: the top level is not a msgpack map)") \
            from None
    if n > 2 * len(ENVELOPE_KEYS):
        raise SerializationError(f"{source}: not an a2cper file (no magic: a map of {n} entries)")
    fields: dict = {}
    span = None
    for _ in range(n):
        key = up.unpack()
        if not isinstance(key, str) or key in fields or (key == "payload" and span is not None):
            raise SerializationError(f"{source}: bad or repeated envelope key {key!r}")
        if key == "payload":
            start = up.tell()
            up.skip()  # checked (magic, kind, schema, crc32) before anything in it is decoded
            span = slice(start, up.tell())
        elif key in ENVELOPE_KEYS:
            fields[key] = up.unpack()
        else:
            up.skip()
            fields[key] = None
    if up.tell() != len(data):
        raise SerializationError(f"{source}: corrupted data: {len(data) - up.tell()} trailing bytes after the envelope")
    return fields, span


def kind_of(data: bytes, max_bytes: int) -> str | None:
    """The ``kind`` an envelope says it holds (nothing checked past the envelope: ``unpack`` does that); None if
    ``data`` is no envelope this module could read."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or not 0 < memoryview(data).nbytes <= max_bytes:
        return None
    try:
        fields, _ = _read_envelope(bytes(data), max_bytes, "<bytes>")
    except (SerializationError, msgpack.OutOfData, ValueError, TypeError, msgpack.UnpackException, RecursionError):
        return None
    kind = fields.get("kind")
    return kind if isinstance(kind, str) and fields.get("magic") == MAGIC else None


def unpack(data: bytes, kind: str, *, max_bytes: int, source: str = "<bytes>") -> dict:
    """The payload of a ``pack(kind, ...)`` result; refuses anything else with ``SerializationError``."""
    if not isinstance(max_bytes, int) or isinstance(max_bytes, bool) or max_bytes < 1:
        raise ValueError(f"max_bytes must be a positive int, got {max_bytes!r}")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise SerializationError(f"{source}: expected bytes, got {type(data).__name__}")
    size = memoryview(data).nbytes
    if size > max_bytes:  # before anything is parsed or copied
        raise SerializationError(f"{source}: {size} bytes exceed the limit of max_bytes={max_bytes}")
    data = bytes(data)
    if not data:
        raise SerializationError(f"{source}: empty data (truncated or corrupted)")
    if data[0] == 0x80 and len(data) > 1 and data[1] in _PICKLE_PROTOCOLS:
        raise SerializationError(f"{source}: looks like a pickle stream (protocol {data[1]}); "
                                 "pickle is never loaded, refusing it")

    try:
        fields, span = _read_envelope(data, max_bytes, source)
    except SerializationError:
        raise
    except msgpack.OutOfData:
        raise SerializationError(f"{source}: truncated msgpack data ({len(data)} bytes)") from None
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as e:
        raise SerializationError(f"{source}: corrupted msgpack data ({type(e).__name__}: {e})") from None

    if fields.get("magic") != MAGIC:
        raise SerializationError(f"{source}: wrong magic {fields.get('magic')!r}, expected {MAGIC!r}: "
                                 "not an a2cper file")
    if fields.get("kind") != kind:
        raise SerializationError(f"{source}: wrong kind {fields.get('kind')!r}, expected {kind!r}")
    schema = fields.get("schema")
    if type(schema) is not int or schema != FILE_FORMAT_VERSION:
        raise SerializationError(f"{source}: unsupported schema version {schema!r}, this build reads "
                                 f"{FILE_FORMAT_VERSION}")
    if set(fields) | {"payload"} != set(ENVELOPE_KEYS) or span is None:
        missing = sorted(set(ENVELOPE_KEYS) - set(fields) - ({"payload"} if span is not None else set()))
        raise SerializationError(f"{source}: bad envelope: missing {missing}, "
                                 f"unexpected {sorted(set(fields) - set(ENVELOPE_KEYS))}")
    view = memoryview(data)[span]
    crc = zlib.crc32(view)
    if fields["crc32"] != crc:
        stored = fields["crc32"]
        stored = f"{stored:#010x}" if type(stored) is int else repr(stored)
        raise SerializationError(f"{source}: corrupted data: payload checksum {crc:#010x} "
                                 f"does not match the stored crc32 {stored}")

    def ext_hook(code: int, body: bytes) -> Any:
        if code == EXT_NDARRAY:
            return _decode_array(body, source)
        if code == EXT_BIGINT:
            return _decode_bigint(body, source)
        raise SerializationError(f"{source}: unknown msgpack ext code {code}")

    try:
        payload = msgpack.unpackb(view, raw=False, strict_map_key=True, use_list=True, ext_hook=ext_hook,
                                  **_limits(len(view)))
    except SerializationError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as e:
        raise SerializationError(f"{source}: corrupted payload ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict):
        raise SerializationError(f"{source}: payload is {type(payload).__name__}, expected a map")
    _check_tree(payload, source)
    return payload


# --- files ----------------------------------------------------------------------------------


def fsync_dir(directory: Path) -> None:
    """Flushes ``directory``'s entries (a rename into it) to disk; a no-op where directories cannot be opened."""
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
    try:
        fd = os.open(directory, flags)
    except OSError:  # platforms that cannot open directories (Windows): nothing to sync
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Replaces ``path`` with ``data`` all at once: a reader sees the old file or the new one.

    Writes a temporary file in the same directory, fsyncs it, ``os.replace``s it over ``path``
    and fsyncs the directory. On failure the temporary file is removed and ``path`` is untouched.
    The new file has mode 0o600 (``tempfile.mkstemp``'s).
    """
    import tempfile

    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(path.parent)


def read_file(path: str | os.PathLike, kind: str, *, max_bytes: int) -> dict:
    """``unpack`` of a file, refused by its size (``os.stat``) before anything is read.

    A missing or unreadable file raises the usual ``OSError``.
    """
    import stat as _stat

    path = Path(path)
    st = os.stat(path)
    if not _stat.S_ISREG(st.st_mode):
        raise SerializationError(f"{path}: not a regular file")
    if st.st_size > max_bytes:
        raise SerializationError(f"{path}: {st.st_size} bytes exceed the limit of max_bytes={max_bytes}")
    with open(path, "rb") as f:
        data = f.read(max_bytes + 1)  # the file may have grown since the stat
    return unpack(data, kind, max_bytes=max_bytes, source=str(path))
