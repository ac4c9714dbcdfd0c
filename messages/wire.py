"""The wire format: a ZeroMQ multipart message ``[topic, header, *buffers]``.

* ``topic``: UTF-8 topic name, e.g. ``b"cam0/frames"``.
* ``header``: a msgpack map (see ``messages/README.md`` for every key).
* ``buffers``: one raw, C-ordered, little-endian array per entry of
  ``header["buffers"]``, in that order.

Encoding never copies an array that is already C-contiguous and
little-endian; the buffers are handed to ``send_multipart(copy=False)``.
Decoding returns numpy *views* of the received frames (read-only).

Everything a decoder can trip over raises :class:`DecodeError` naming the
field, so a node counts the message and carries on.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import msgpack
import numpy as np

from .names import session_id_problem

#: Array dtypes allowed on the wire (numpy ``dtype.str`` spelling).
WIRE_DTYPES = frozenset(
    ["|u1", "|i1", "|b1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"]
)

#: Keys of the header map, all required.
HEADER_KEYS = (
    "schema", "version", "seq", "capture_ns", "publish_ns",
    "source", "pub_id", "session", "body", "buffers",
)

MAX_NDIM = 8


class DecodeError(ValueError):
    """A received message does not follow the wire format or its schema.

    ``field`` names the offending header key or body field (dotted for nested
    fields, e.g. ``"buffers[1].shape"``), ``reason`` says what was expected.
    """

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class EncodeError(ValueError):
    """A message object cannot be encoded (a publisher-side programming error)."""


@dataclass(frozen=True)
class ArraySpec:
    """Contract of an array field: allowed dtypes (``np.dtype(...).str``) and ndims."""

    dtypes: tuple[str, ...]
    ndim: tuple[int, ...]


def array_field(*, dtypes: Sequence[str], ndim: Sequence[int], optional: bool = False):
    """Declare an ``np.ndarray`` (or ``np.ndarray | None``) field of a message class."""
    spec = ArraySpec(tuple(np.dtype(d).str for d in dtypes), tuple(ndim))
    if optional:
        return dataclasses.field(default=None, metadata={"array": spec})
    return dataclasses.field(metadata={"array": spec})


def array_dict_field(*, dtypes: Sequence[str], ndim: Sequence[int]):
    """Declare a ``dict[str, np.ndarray]`` field (e.g. the named maps of ``Maps``)."""
    spec = ArraySpec(tuple(np.dtype(d).str for d in dtypes), tuple(ndim))
    return dataclasses.field(default_factory=dict, metadata={"array_dict": spec})


@dataclass
class Message:
    """Base of every typed message. Subclasses set ``SCHEMA`` and ``VERSION``.

    ``session`` and ``capture_ns`` live in the header (every message has them);
    all other scalar fields go to ``header["body"]``, arrays to buffers.
    """

    SCHEMA: typing.ClassVar[str] = ""
    VERSION: typing.ClassVar[int] = 0
    REGISTRY: typing.ClassVar[str] = "data"

    session: str = dataclasses.field(default="", kw_only=True)
    capture_ns: int = dataclasses.field(default=0, kw_only=True)


@dataclass(frozen=True)
class Meta:
    """What the header says about a message besides its content."""

    topic: str
    schema: str
    version: int
    seq: int
    publish_ns: int
    source: str
    pub_id: int
    nbytes: int  # total size of all frames, for bandwidth statistics


# ---------------------------------------------------------------- registry

#: Schema registries: ``"data"`` holds the graph's topics' messages (``types.py``), ``"control"`` the
#: launcher's channels' (``control.py``). A decoder looks in one only, so a data port never decodes a
#: control message and the other way round.
_REGISTRIES: dict[str, dict[str, dict[int, type[Message]]]] = {"data": {}, "control": {}}


def register(cls: type[Message] | None = None, *, registry: str = "data"):
    """Class decorator adding a message class to a schema registry (``@register`` or
    ``@register(registry="control")``)."""
    def add(cls: type[Message]) -> type[Message]:
        if not cls.SCHEMA or cls.VERSION < 1:
            raise TypeError(f"{cls.__name__} needs SCHEMA and VERSION >= 1")
        cls.REGISTRY = registry
        _REGISTRIES[registry].setdefault(cls.SCHEMA, {})[cls.VERSION] = cls
        _FIELDS.pop(cls, None)
        return cls
    return add if cls is None else add(cls)


def schema_class(schema: str, version: int, registry: str = "data") -> type[Message]:
    known = _REGISTRIES[registry]
    versions = known.get(schema)
    if versions is None:
        raise DecodeError("schema", f"unknown schema {schema!r} (known: {sorted(known)})")
    cls = versions.get(version)
    if cls is None:
        raise DecodeError("version", f"{schema} version {version} not supported (supported: {sorted(versions)})")
    return cls


def registered_schemas(registry: str = "data") -> dict[str, list[int]]:
    return {name: sorted(v) for name, v in sorted(_REGISTRIES[registry].items())}


@dataclass(frozen=True)
class _FieldInfo:
    name: str
    kind: str  # "scalar", "array", "array_dict"
    type: Any
    spec: ArraySpec | None
    optional: bool
    check: Callable[[Any, str], None] | None = None  # a scalar's type check (``_checker``)
    where: str = ""  # where a decode error points: body.<name>


_FIELDS: dict[type, tuple[_FieldInfo, ...]] = {}
_HEADER_FIELDS = ("session", "capture_ns")


def _fields(cls: type[Message]) -> tuple[_FieldInfo, ...]:
    cached = _FIELDS.get(cls)
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    infos = []
    for f in dataclasses.fields(cls):
        if f.name in _HEADER_FIELDS:
            continue
        tp = hints[f.name]
        if "array" in f.metadata:
            infos.append(_FieldInfo(f.name, "array", tp, f.metadata["array"], _is_optional(tp)))
        elif "array_dict" in f.metadata:
            infos.append(_FieldInfo(f.name, "array_dict", tp, f.metadata["array_dict"], False))
        else:
            infos.append(_FieldInfo(f.name, "scalar", tp, None, _is_optional(tp), _checker(tp), f"body.{f.name}"))
    _FIELDS[cls] = tuple(infos)
    return _FIELDS[cls]


def _is_optional(tp) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp)


# ---------------------------------------------------------------- type checks


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def check_value(value, tp, where: str) -> None:
    """Raise DecodeError unless ``value`` (as msgpack decoded it) matches ``tp``."""
    try:
        check = _checker(tp)
    except TypeError as exc:
        raise TypeError(f"{exc} at {where}") from None
    check(value, where)


@functools.lru_cache(maxsize=None)
def _checker(tp) -> Callable[[Any, str], None]:
    """The check of one field type, worked out once: every message of every node runs these, and a type's
    introspection (``typing.get_origin``, per value) cost more than the checks themselves."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        alternatives = [_checker(alt) for alt in typing.get_args(tp)]
        name = _type_name(tp)

        def check_union(value, where):
            for alt in alternatives:
                try:
                    alt(value, where)
                    return
                except DecodeError:
                    continue
            raise DecodeError(where, f"expected {name}, got {type(value).__name__}")
        return check_union
    if tp is type(None):
        def check_none(value, where):
            if value is not None:
                raise DecodeError(where, f"expected None, got {type(value).__name__}")
        return check_none
    if tp is Any:
        return lambda value, where: None
    if tp in (bool, str, bytes):
        def check_exact(value, where):
            if not isinstance(value, tp):
                raise DecodeError(where, f"expected {tp.__name__}, got {type(value).__name__}")
        return check_exact
    if tp is int:
        def check_int(value, where):
            if isinstance(value, bool) or not isinstance(value, int):
                raise DecodeError(where, f"expected int, got {type(value).__name__}")
        return check_int
    if tp is float:
        # msgpack keeps 1.0 a float, but a sender in another language may
        # write an integral float as an int; accept ints, never bools.
        def check_float(value, where):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise DecodeError(where, f"expected float, got {type(value).__name__}")
        return check_float
    if tp is list or origin is list:
        args = typing.get_args(tp)
        item = _checker(args[0]) if args else None

        def check_list(value, where):
            if not isinstance(value, list):
                raise DecodeError(where, f"expected list, got {type(value).__name__}")
            if item is not None:
                for i, v in enumerate(value):
                    try:
                        item(v, where)
                    except DecodeError:
                        item(v, f"{where}[{i}]")  # again, to say which item (built only on failure)
        return check_list
    if tp is dict or origin is dict:
        args = typing.get_args(tp)
        entry = _checker(args[1]) if args else None

        def check_dict(value, where):
            if not isinstance(value, dict):
                raise DecodeError(where, f"expected map, got {type(value).__name__}")
            for k, v in value.items():
                if not isinstance(k, str):
                    raise DecodeError(where, f"map keys must be str, got {type(k).__name__}")
                if entry is not None:
                    try:
                        entry(v, where)
                    except DecodeError:
                        entry(v, f"{where}.{k}")
        return check_dict
    raise TypeError(f"unsupported field type {tp!r}")


# ---------------------------------------------------------------- encode


def _wire_array(arr, where: str) -> np.ndarray:
    if not isinstance(arr, np.ndarray):
        raise EncodeError(f"{where}: expected numpy array, got {type(arr).__name__}")
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    if not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr)  # the only copy encode ever makes
    if arr.dtype.str not in WIRE_DTYPES:
        raise EncodeError(f"{where}: dtype {arr.dtype} cannot travel on the wire")
    return arr


def _array_problem(arr: np.ndarray, spec: ArraySpec) -> str | None:
    """Why ``arr`` breaks ``spec``, or None."""
    if arr.dtype.str not in spec.dtypes:
        return f"dtype {arr.dtype.str} not allowed (allowed: {list(spec.dtypes)})"
    if arr.ndim not in spec.ndim:
        return f"ndim {arr.ndim} not allowed (allowed: {list(spec.ndim)})"
    return None


def encode(topic: str, msg: Message, *, seq: int, source: str, pub_id: int,
           publish_ns: int | None = None) -> list:
    """Serialise ``msg`` completely into the frames of one multipart message.

    Only current versions are sent: a class kept for decoding old messages (it has ``upgrade``) is not.

    Returns ``[topic_bytes, header_bytes, *arrays]``; arrays are the caller's
    buffers (no copy) and must not be modified until sent.
    """
    cls = type(msg)
    if _REGISTRIES[getattr(cls, "REGISTRY", "data")].get(cls.SCHEMA, {}).get(cls.VERSION) is not cls:
        raise EncodeError(f"{cls.__name__} is not a registered message class")
    if hasattr(cls, "upgrade"):
        raise EncodeError(f"{cls.__name__} is {cls.SCHEMA} version {cls.VERSION}, kept for decoding only")
    body: dict[str, Any] = {}
    descs: list[dict[str, Any]] = []
    arrays: list[np.ndarray] = []
    for f in _fields(cls):
        value = getattr(msg, f.name)
        if f.kind == "scalar":
            try:
                f.check(value, f.name)
            except DecodeError as exc:
                raise EncodeError(str(exc)) from None
            body[f.name] = value
        elif f.kind == "array":
            if value is None:
                if not f.optional:
                    raise EncodeError(f"{f.name}: array required")
                continue
            arr = _wire_array(value, f.name)
            if problem := _array_problem(arr, f.spec):
                raise EncodeError(f"{f.name}: {problem}")
            descs.append({"field": f.name, "dtype": arr.dtype.str, "shape": list(arr.shape)})
            arrays.append(arr)
        else:
            if not isinstance(value, dict):
                raise EncodeError(f"{f.name}: expected dict of arrays")
            for key, item in value.items():
                where = f"{f.name}.{key}"
                arr = _wire_array(item, where)
                if problem := _array_problem(arr, f.spec):
                    raise EncodeError(f"{where}: {problem}")
                descs.append({"field": f.name, "key": str(key), "dtype": arr.dtype.str,
                              "shape": list(arr.shape)})
                arrays.append(arr)
    if msg.session and (problem := session_id_problem(msg.session)):
        raise EncodeError(f"session: {problem}")
    header = {
        "schema": cls.SCHEMA,
        "version": cls.VERSION,
        "seq": int(seq),
        "capture_ns": int(msg.capture_ns),
        "publish_ns": time.time_ns() if publish_ns is None else int(publish_ns),
        "source": source,
        "pub_id": int(pub_id),
        "session": msg.session,
        "body": body,
        "buffers": descs,
    }
    try:
        header_bytes = msgpack.packb(header, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise EncodeError(f"header not serialisable: {exc}") from None
    return [topic.encode("utf-8"), header_bytes, *arrays]


def new_pub_id() -> int:
    """A random 63-bit id for one publisher instance (changes when it restarts)."""
    return int.from_bytes(os.urandom(8), "little") >> 1


@dataclass
class RawMessage:
    """A message kept as received: its frames verbatim (topic, header, buffers) and the parsed header.

    For nodes that store or forward messages without interpreting them (recorder, player).
    """

    frames: list
    header: dict

    @property
    def session(self) -> str:
        return self.header["session"]

    @property
    def capture_ns(self) -> int:
        return self.header["capture_ns"]

    def payload(self) -> list[memoryview]:
        """Header and buffer frames as memoryviews (no copy)."""
        return [_frame_view(f) for f in self.frames[1:]]


def _topic_and_header(frames) -> tuple[str, dict]:
    """The framing every decoder checks first: a list of frames, a UTF-8 topic, a valid header."""
    if not isinstance(frames, (list, tuple)):
        raise DecodeError("frames", f"expected a list of frames, got {type(frames).__name__}")
    if len(frames) < 2:
        raise DecodeError("frames", f"expected at least 2 frames (topic, header), got {len(frames)}")
    try:
        topic = bytes(_frame_view(frames[0])).decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError("topic", "not valid UTF-8") from None
    return topic, decode_header(frames[1])


def decode_raw(frames: Sequence) -> tuple[RawMessage, Meta]:
    """Check a message's framing and header (not its body) and keep it verbatim."""
    topic, header = _topic_and_header(frames)
    if len(header["buffers"]) != len(frames) - 2:
        raise DecodeError("buffers", f"header describes {len(header['buffers'])} buffers, message has "
                                     f"{len(frames) - 2}")
    meta = Meta(topic=topic, schema=header["schema"], version=header["version"], seq=header["seq"],
                publish_ns=header["publish_ns"], source=header["source"], pub_id=header["pub_id"],
                nbytes=frames_nbytes(frames))
    return RawMessage(list(frames), header), meta


# ---------------------------------------------------------------- decode


def _frame_view(frame) -> memoryview:
    """A memoryview of a zmq.Frame (copy=False receive) or any bytes-like."""
    buf = getattr(frame, "buffer", None)
    if buf is None:
        buf = frame
    try:
        return memoryview(buf).cast("B")
    except TypeError:
        raise DecodeError("frame", f"not a bytes-like frame: {type(frame).__name__}") from None


_HEADER_CHECKS = tuple((key, _checker(tp)) for key, tp in (
    ("schema", str), ("version", int), ("seq", int), ("capture_ns", int), ("publish_ns", int), ("source", str),
    ("pub_id", int), ("session", str), ("body", dict), ("buffers", list)))


def decode_header(raw) -> dict:
    """Unpack and check the header map's own keys (not the body)."""
    try:
        header = msgpack.unpackb(_frame_view(raw), raw=False, strict_map_key=True)
    except DecodeError:
        raise
    except Exception as exc:  # msgpack raises a variety of types for bad input
        raise DecodeError("header", f"not valid msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(header, dict):
        raise DecodeError("header", f"expected a msgpack map, got {type(header).__name__}")
    for key in HEADER_KEYS:
        if key not in header:
            raise DecodeError(key, "missing header key")
    extra = sorted(set(header) - set(HEADER_KEYS), key=str)
    if extra:
        raise DecodeError(str(extra[0]), "unknown header key")
    for key, check in _HEADER_CHECKS:
        check(header[key], key)
    if not 0 <= header["seq"] < 1 << 63:
        raise DecodeError("seq", f"must be in [0, 2**63), got {header['seq']}")
    if header["session"] and (problem := session_id_problem(header["session"])):
        raise DecodeError("session", problem)
    return header


def decode(frames: Sequence, *, registry: str = "data") -> tuple[Message, Meta]:
    """Decode one received multipart message into ``(message, meta)``.

    ``frames`` are ``zmq.Frame`` objects (``recv_multipart(copy=False)``) or
    bytes. Arrays in the result are read-only views of those frames.
    ``registry`` names the schemas this channel carries (``"data"`` or ``"control"``).
    """
    topic, header = _topic_and_header(frames)
    cls = schema_class(header["schema"], header["version"], registry)
    body = header["body"]
    descs = header["buffers"]
    buffers = frames[2:]
    if len(descs) != len(buffers):
        raise DecodeError("buffers", f"header describes {len(descs)} buffers, message has {len(buffers)}")

    infos = _fields(cls)
    by_name = {f.name: f for f in infos}
    values: dict[str, Any] = {}
    for f in infos:
        if f.kind == "scalar":
            if f.name not in body:
                raise DecodeError(f.where, "missing field")
            f.check(body[f.name], f.where)
            values[f.name] = body[f.name]
        elif f.kind == "array":
            values[f.name] = None
        else:
            values[f.name] = {}
    extra = sorted(set(body) - {f.name for f in infos if f.kind == "scalar"}, key=str)
    if extra:
        raise DecodeError(f"body.{extra[0]}", f"unknown field for {cls.SCHEMA} v{cls.VERSION}")

    nbytes = sum(len(_frame_view(fr)) for fr in frames[:2])
    for i, (desc, frame) in enumerate(zip(descs, buffers)):
        where = f"buffers[{i}]"
        arr = _decode_array(desc, frame, where)
        nbytes += arr.nbytes
        info = by_name.get(desc["field"])
        if info is None or info.kind == "scalar":
            raise DecodeError(f"{where}.field", f"{desc['field']!r} is not an array field of {cls.SCHEMA}")
        name = desc["field"] if info.kind == "array" else f"{desc['field']}.{desc.get('key')}"
        if problem := _array_problem(arr, info.spec):
            raise DecodeError(name, problem)
        if info.kind == "array":
            if "key" in desc:
                raise DecodeError(f"{where}.key", f"{info.name} is a single array, not a map")
            if values[info.name] is not None:
                raise DecodeError(f"{where}.field", f"{info.name} given twice")
            values[info.name] = arr
        else:
            key = desc.get("key")
            if not isinstance(key, str):
                raise DecodeError(f"{where}.key", f"{info.name} entries need a str key")
            if key in values[info.name]:
                raise DecodeError(f"{where}.key", f"{info.name}.{key} given twice")
            values[info.name][key] = arr
    for f in infos:
        if f.kind == "array" and values[f.name] is None and not f.optional:
            raise DecodeError(f.name, "required array buffer missing")
    msg = cls(session=header["session"], capture_ns=header["capture_ns"], **values)
    while hasattr(msg, "upgrade"):  # an older version: decoders see the current class
        msg = msg.upgrade()
    meta = Meta(topic=topic, schema=cls.SCHEMA, version=cls.VERSION, seq=header["seq"],
                publish_ns=header["publish_ns"], source=header["source"], pub_id=header["pub_id"],
                nbytes=nbytes)
    return msg, meta


def _decode_array(desc, frame, where: str) -> np.ndarray:
    if not isinstance(desc, dict):
        raise DecodeError(where, f"buffer descriptor must be a map, got {type(desc).__name__}")
    allowed = {"field", "key", "dtype", "shape"}
    for key in ("field", "dtype", "shape"):
        if key not in desc:
            raise DecodeError(f"{where}.{key}", "missing")
    extra = sorted(set(desc) - allowed, key=str)
    if extra:
        raise DecodeError(f"{where}.{extra[0]}", "unknown buffer descriptor key")
    check_value(desc["field"], str, f"{where}.field")
    check_value(desc["dtype"], str, f"{where}.dtype")
    check_value(desc["shape"], list[int], f"{where}.shape")
    if desc["dtype"] not in WIRE_DTYPES:
        raise DecodeError(f"{where}.dtype", f"{desc['dtype']!r} is not a wire dtype ({sorted(WIRE_DTYPES)})")
    shape = desc["shape"]
    if len(shape) > MAX_NDIM or any(s < 0 for s in shape):
        raise DecodeError(f"{where}.shape", f"invalid shape {shape}")
    dtype = np.dtype(desc["dtype"])
    view = _frame_view(frame)
    expected = math.prod(shape) * dtype.itemsize
    if expected != len(view):
        raise DecodeError(f"{where}.shape",
                          f"shape {shape} of {dtype.str} needs {expected} bytes, buffer has {len(view)}")
    arr = np.frombuffer(view, dtype=dtype).reshape(shape)
    arr.flags.writeable = False  # a view of the received frame: never write through it
    return arr


def frames_nbytes(frames: Iterable) -> int:
    return sum(len(_frame_view(f)) for f in frames)
