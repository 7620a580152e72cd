"""The language the wire's messages are declared in: one declaration per message, from which its dataclass, its
encoder, its decoder and its validation all come (swarm.wire.messages holds the declarations).

A message is a msgpack map `{"v": VERSION, "t": <tag>, <key>: <value>, ...}` with its keys in the order they are
declared. Each field names its key on the wire, its type (swarm.wire.fields) and, if it may be absent, its default:

    @message("state")
    class RobotState(Message):
        robot_id: int = wire("id", Int(lo=0), "the robot")
        exchanged: list[float] = wire("x", Floats(4), "zeta1, zhat1, zhat2, uhat1 of step k - 1")

`RobotState.decode(payload)` checks the version, the tag and every field (type, length, range, finiteness) and
raises only MessageError, naming the field and what it got; `m.encode()` packs it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import msgpack

from swarm.wire.fields import REQUIRED, MessageError, Type, shown

__all__ = ["REQUIRED", "VERSION", "Message", "MessageError", "Spec", "all_messages", "message", "unpack", "wire"]

VERSION = 1


# ---- messages ------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Field:
    name: str  # the dataclass attribute
    key: str  # the key on the wire
    type: Type
    default: Any
    omit_none: bool  # left out of the map when None (so an older reader sees it absent)
    doc: str


def wire(key: str, type_: Type, doc: str = "", *, default: Any = REQUIRED, omit_none: bool = False):
    """A message field: its key on the wire, its type and meaning, and its default if it may be absent."""
    meta = {"wire": (key, type_, omit_none, doc)}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class Spec:
    """One message's fields in wire order, and the two functions made from them (as `dataclasses` makes a class's
    __init__: written out per message, so that the per-step messages cost what hand-written code would):

    * `pack(*values) -> bytes`: the payload of a message with these field values, without making the dataclass;
    * `from_map(obj, where) -> message`: every field of a received map checked, then the message's own
      `validate()` (its checks across fields); `from_payload(obj)` the same for a message's top-level map.
    `source` holds the functions' text."""

    def __init__(self, tag: str, cls: type, *, validates: bool):
        self.tag, self.cls = tag, cls
        self.fields: list[Field] = []
        for f in dataclasses.fields(cls):
            key, type_, omit_none, doc = f.metadata["wire"]
            if key in ("v", "t"):  # the envelope's: a field there would be read as the version or the type
                raise TypeError(f"{cls.__name__}.{f.name}: wire key {key!r} is the envelope's (v: version, t: type)")
            default = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else REQUIRED)
            self.fields.append(Field(f.name, key, type_, default, omit_none, doc))
        env = {"packb": msgpack.packb, "REQUIRED": REQUIRED, "MessageError": MessageError, "cls": cls,
               "INF": math.inf}
        args, items, optional, checks = [], [f"'v': {VERSION}", f"'t': {tag!r}"], [], []
        for i, f in enumerate(self.fields):
            env[f"pack{i}"], env[f"check{i}"], env[f"default{i}"] = f.type.pack, f.type.check, f.default
            inline = getattr(f.type, "pack_inline", None)  # the builtin its pack is, written out (the hot path)
            value = (f"a{i}" if type(f.type).pack is Type.pack else f"{inline}(a{i})" if inline
                     else f"pack{i}(a{i})")
            args.append(f"a{i}")
            if f.omit_none:
                optional.append(f"    if a{i} is not None:\n        d[{f.key!r}] = {value}\n")
            else:
                items.append(f"{f.key!r}: {value}")
            absent = (f"raise MessageError(WHERE{tag + ': missing ' + repr(f.key)!r})" if f.default is REQUIRED
                      else f"a{i} = default{i}")
            slow = (f"    if a{i} is REQUIRED:\n        {absent}\n"
                    f"    else:\n        a{i} = check{i}(a{i}, WHERE{f.key!r})\n")
            fast = f.type.accepts(f"a{i}")
            if fast is not None:  # a valid value passes one expression; anything else is checked in full
                slow = f"    if not ({fast}):\n" + "".join("    " + line + "\n" for line in slow.splitlines())
            checks.append(f"    a{i} = get({f.key!r}, REQUIRED)\n{slow}")
        made = f"    m = cls({', '.join(args)})\n    m.validate()\n    return m\n" if validates else \
            f"    return cls({', '.join(args)})\n"
        body = f"    get = obj.get\n{''.join(checks)}{made}"
        # the trailing fields with a default may be left out of a positional pack (older callers keep their bytes)
        first_optional = len(self.fields)
        while first_optional > 0 and self.fields[first_optional - 1].default is not REQUIRED:
            first_optional -= 1
        signature = [a if i < first_optional else f"{a}=default{i}" for i, a in enumerate(args)]
        self.source = (f"def pack({', '.join(signature)}):\n    d = {{{', '.join(items)}}}\n{''.join(optional)}"
                       f"    return packb(d, use_bin_type=True)\n\n"
                       f"def from_map(obj, where):\n{body.replace('WHERE', 'where + ')}\n"
                       f"def from_payload(obj):\n{body.replace('WHERE', '')}")
        exec(self.source, env)  # noqa: S102 - the functions of our own declarations, as dataclasses does
        self.pack, self.from_map, self.from_payload = env["pack"], env["from_map"], env["from_payload"]
        self.names = tuple(f.name for f in self.fields)


def unpack(payload: bytes, tag: str) -> dict:
    """A swarm message's map of type `tag` (its version and type checked), or MessageError."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbage
        raise MessageError(f"not msgpack: {type(exc).__name__}") from None
    if type(obj) is not dict:
        raise MessageError(f"expected a map, got {type(obj).__name__}")
    if obj.get("v") != VERSION:
        raise MessageError(f"schema version {shown(obj.get('v'))}, expected {VERSION}")
    if obj.get("t") != tag:
        raise MessageError(f"message type {shown(obj.get('t'))}, expected {tag!r}")
    return obj


class Message:
    """The methods every declared message has (the `message` decorator adds them and the dataclass)."""

    __slots__ = ()
    TAG: ClassVar[str]
    spec: ClassVar[Spec]

    def encode(self) -> bytes:
        return self.spec.pack(*(getattr(self, name) for name in self.spec.names))

    @classmethod
    def pack(cls, *values) -> bytes:
        """The payload of a message with these field values (in declaration order), without making it."""
        return cls.spec.pack(*values)

    @classmethod
    def decode(cls, payload: bytes):
        """The message in `payload`; MessageError if it is not one, naming why."""
        return cls.spec.from_payload(unpack(payload, cls.TAG))

    @classmethod
    def from_map(cls, obj: dict, where: str = ""):
        """The message held as a map inside another (no "v" or "t"), `where` naming it in errors."""
        return cls.spec.from_map(obj, f"{where}." if where else "")

    def to_map(self) -> dict:
        """The message as a map inside another (no "v" or "t")."""
        return {k: v for k, v in unpack(self.encode(), self.TAG).items() if k not in ("v", "t")}

    def validate(self) -> None:
        """Checks across fields (MessageError); each field's own were made on receipt."""


def message(tag: str):
    """Make a subclass of Message a message of type `tag`: a frozen dataclass of its `wire` fields (in wire
    order), with its spec."""

    def make(cls):
        cls = dataclasses.dataclass(frozen=True, slots=True)(cls)
        cls.TAG, cls.spec = tag, Spec(tag, cls, validates=cls.validate is not Message.validate)
        cls.pack = staticmethod(cls.spec.pack)  # the generated function itself: the per-step messages call it
        return cls

    return make


def all_messages(module) -> list[type]:
    """The messages declared in `module`, in the order they are declared."""
    return [v for v in vars(module).values() if isinstance(v, type) and issubclass(v, Message) and v is not Message
            and v.__module__ == module.__name__]
