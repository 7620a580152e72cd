"""The types a message's field may have (swarm.wire.spec declares messages with them): each checks a received value
(`check`, raising MessageError that names the field and what it got), packs a value for the wire (`pack`), says in
words what it accepts (`doc`, for docs/protocol.md), gives values it refuses (`invalid`, for the tests that put
malformed messages on every key), and may give an expression the generated decoder tries first (`accepts`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

REQUIRED: Any = dataclasses.MISSING


class MessageError(ValueError):
    """A payload that is not a valid swarm message of the expected type."""


def shown(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def rejected(where: str, doc: str, v: Any) -> MessageError:
    """The error for a value that is not what `where` holds (`doc`: what it should be)."""
    return MessageError(f"{where}: expected {doc}, got {shown(v)}")


class Type:
    """What one value on the wire may be. `check(v, where)` returns the value as the program holds it (raising
    MessageError otherwise); `pack(v)` gives it back as the wire holds it; `doc` says it in words; `invalid()`
    lists wire values `check` refuses."""

    doc = "a value"

    def check(self, v: Any, where: str) -> Any:
        return v

    def pack(self, v: Any) -> Any:
        return v

    def invalid(self) -> list:
        return []

    def accepts(self, v: str) -> str | None:
        """An expression in `v` that holds only for a value `check` would return as it is (the generated decoder
        tries it first and calls `check` only when it fails, for an error or a conversion); None: always check."""
        return None


def _finite(v: str) -> str:
    return f"type({v}) is float and -INF < {v} < INF"  # NaN fails both comparisons


class Int(Type):
    def __init__(self, lo: int | None = None, hi: int | None = None):
        self.lo, self.hi = lo, hi
        bounds = [f">= {lo}" if lo is not None else "", f"<= {hi}" if hi is not None else ""]
        self.doc = " ".join(["int", *filter(None, bounds)])

    def check(self, v, where):
        if type(v) is not int or (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            raise rejected(where, f"an {self.doc}", v)
        return v

    def invalid(self):
        return ["1", 1.5, None, True] + ([self.lo - 1] if self.lo is not None else [])

    def accepts(self, v):
        bounds = (f" and {v} >= {self.lo}" if self.lo is not None else "") + (
            f" and {v} <= {self.hi}" if self.hi is not None else "")
        return f"type({v}) is int{bounds}"


class Float(Type):
    doc = "finite float"
    pack_inline = "float"

    def __init__(self, lo: float | None = None):
        self.lo = lo
        if lo is not None:
            self.doc = f"finite float >= {lo:g}"

    def check(self, v, where):
        if type(v) is not float or not math.isfinite(v) or (self.lo is not None and v < self.lo):
            raise rejected(where, f"a {self.doc}", v)
        return v

    def pack(self, v):
        return float(v)

    def invalid(self):
        return [1, "1.0", math.nan, math.inf, None] + ([self.lo - 1.0] if self.lo is not None else [])

    def accepts(self, v):
        return _finite(v) + (f" and {v} >= {self.lo!r}" if self.lo is not None else "")


class Bool(Type):
    doc = "bool"
    pack_inline = "bool"

    def check(self, v, where):
        if type(v) is not bool:
            raise rejected(where, "a bool", v)
        return v

    def pack(self, v):
        return bool(v)

    def invalid(self):
        return [0, 1, "true", None]


class Str(Type):
    def __init__(self, *choices: str, max_len: int = 4096):
        self.choices, self.max_len = choices, max_len
        self.doc = " | ".join(f'"{c}"' for c in choices) if choices else "string"

    def check(self, v, where):
        if type(v) is not str or len(v) > self.max_len or (self.choices and v not in self.choices):
            raise rejected(where, "one of " + self.doc if self.choices else "a string", v)
        return v

    def pack(self, v):
        return str(v)

    def invalid(self):
        return [1, None, b"bytes", "x" * (self.max_len + 1)] + (["not-" + self.choices[0]] if self.choices else [])


class Bytes(Type):
    """Raw bytes (msgpack bin), at most `max_len`."""

    def __init__(self, max_len: int):
        self.max_len = max_len
        self.doc = f"bytes (at most {max_len})"

    def check(self, v, where):
        if type(v) is not bytes or len(v) > self.max_len:
            raise rejected(where, f"{self.doc}", v if type(v) is not bytes else f"{len(v)} bytes")
        return v

    def invalid(self):
        return ["text", None, 1, b"x" * (self.max_len + 1)]

    def accepts(self, v):
        return f"type({v}) is bytes and len({v}) <= {self.max_len}"


class Floats(Type):
    """Exactly n finite floats (a list)."""

    pack_inline = "list"

    def __init__(self, n: int):
        self.n = n
        self.doc = f"[{n} finite floats]"

    def check(self, v, where):
        if type(v) is not list or len(v) != self.n:
            raise rejected(where, f"{self.n} numbers", v)
        for x in v:
            if type(x) is not float or not math.isfinite(x):
                raise rejected(where, "finite floats", v)
        return v

    def pack(self, v):
        return list(v)  # floats already (a caller passing ints would make a message the decoder refuses)

    def invalid(self):
        return [[0.0] * (self.n - 1), [0.0] * (self.n + 1), [math.nan] * self.n, ["x"] * self.n, None, 1.0]

    def accepts(self, v):
        if self.n > 10:
            return None
        return " and ".join([f"type({v}) is list and len({v}) == {self.n}",
                             *(f"({_finite(f'{v}[{j}]')})" for j in range(self.n))])


class ListOf(Type):
    def __init__(self, item: Type, *, max_len: int | None = None):
        self.item, self.max_len = item, max_len
        self.doc = f"[{item.doc}, ...]"

    def check(self, v, where):
        if type(v) is not list or (self.max_len is not None and len(v) > self.max_len):
            raise rejected(where, "a list" + (f" of at most {self.max_len}" if self.max_len else ""), v)
        check = self.item.check
        return [check(x, f"{where}[{i}]") for i, x in enumerate(v)]

    def pack(self, v):
        pack = self.item.pack
        return [pack(x) for x in v]

    def invalid(self):
        return ["x", None, {"a": 1}] + [[bad] for bad in self.item.invalid()[:2]] + (
            [[self.item.invalid()[0]] * (self.max_len + 1)] if self.max_len and self.item.invalid() else [])


class Struct(Type):
    """A fixed-length list of values of the given types, made into `make(*values)` on receipt and packed from
    `parts(value)` (by default a tuple both ways)."""

    def __init__(self, *items: Type, make: Callable = lambda *v: tuple(v), parts: Callable = tuple,
                 doc: str | None = None):
        self.items, self.make, self.parts = items, make, parts
        self.doc = doc or f"[{', '.join(t.doc for t in items)}]"

    def check(self, v, where):
        if type(v) is not list or len(v) != len(self.items):
            raise rejected(where, f"a list of {len(self.items)}: {self.doc}", v)
        return self.make(*(t.check(x, f"{where}[{i}]") for i, (t, x) in enumerate(zip(self.items, v))))

    def pack(self, v):
        return [t.pack(x) for t, x in zip(self.items, self.parts(v))]

    def invalid(self):
        good = [(t.invalid() or [None]) for t in self.items]
        return ["x", None, [None] * (len(self.items) + 1)] + [
            [good[j][0] if j == i else None for j in range(len(self.items))] for i in range(min(2, len(self.items)))]


class Nullable(Type):
    def __init__(self, inner: Type):
        self.inner = inner
        self.doc = f"null or {inner.doc}"

    def check(self, v, where):
        return None if v is None else self.inner.check(v, where)

    def pack(self, v):
        return None if v is None else self.inner.pack(v)

    def invalid(self):
        return [x for x in self.inner.invalid() if x is not None]


class DictOf(Type):
    def __init__(self, key: Type, value: Type, *, max_len: int | None = None):
        self.key, self.value, self.max_len = key, value, max_len
        self.doc = f"{{{key.doc}: {value.doc}, ...}}"

    def check(self, v, where):
        if type(v) is not dict or (self.max_len is not None and len(v) > self.max_len):
            raise rejected(where, "a map", v)
        return {self.key.check(k, f"{where} key"): self.value.check(x, f"{where}[{k!r}]") for k, x in v.items()}

    def pack(self, v):
        return {self.key.pack(k): self.value.pack(x) for k, x in v.items()}

    def invalid(self):
        bad_key = next((k for k in self.key.invalid() if isinstance(k, str)), None)
        bad_value = self.value.invalid()[:1]
        return ["x", [1], None] + ([{bad_key: None}] if bad_key is not None else []) + [{"k": b} for b in bad_value]


class Record(Type):
    """A map with named keys, each of its own type (absent keys take their default; a required one must be
    there): a dict on both sides."""

    def __init__(self, **fields: Type | tuple[Type, Any]):
        self.fields = {k: (f if isinstance(f, tuple) else (f, REQUIRED)) for k, f in fields.items()}
        self.doc = "{" + ", ".join(f'"{k}": {t.doc}' for k, (t, _) in self.fields.items()) + "}"

    def check(self, v, where):
        if type(v) is not dict:
            raise rejected(where, "a map", v)
        out = {}
        for k, (t, default) in self.fields.items():
            if k in v:
                out[k] = t.check(v[k], f"{where}.{k}")
            elif default is REQUIRED:
                raise MessageError(f"{where}: missing {k!r}")
            else:
                out[k] = default
        return out

    def pack(self, v):
        return {k: t.pack(v[k]) for k, (t, _) in self.fields.items() if k in v}

    def invalid(self):
        k, (t, _) = next(iter(self.fields.items()))
        return ["x", None, [1]] + [{k: bad} for bad in t.invalid()[:2]] + (
            [{}] if any(d is REQUIRED for _, d in self.fields.values()) else [])


class Nested(Type):
    """A message's fields as a map inside another message (no "v" or "t" of its own)."""

    def __init__(self, cls: type):
        self.cls = cls
        self.doc = f"{{the fields of {cls.TAG!r}}}"

    def check(self, v, where):
        if type(v) is not dict:
            raise rejected(where, "a map", v)
        return self.cls.from_map(v, where)

    def pack(self, v):
        return v.to_map()

    def invalid(self):
        return ["x", [1], {}]
