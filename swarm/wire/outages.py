"""The messages of what a run survived without a restart: a process that moved from one router of a mesh to
another (`RouterMove`), and a process that held while no launcher led the run (`Hold`). Versioned msgpack maps like
every other message (swarm.wire.messages), kept apart from the per-step messages."""

from __future__ import annotations

from dataclasses import dataclass

from swarm.wire.messages import VERSION, MessageError, _float, _int, _pack, _unpack


def _str(obj: dict, key: str) -> str:
    v = obj.get(key)
    if not isinstance(v, str):
        raise MessageError(f"{key}: expected a string, got {v!r}")
    return v


@dataclass(frozen=True)
class RouterMove:
    """A process lost its router link and joined another router (metrics.json's `router_moves`)."""

    process: str  # "robot 3", "reference", "topology", "viewer", "launcher"
    from_endpoint: str  # the router it had (as its link named it)
    to_endpoint: str  # the router it has now
    at_wall_s: float  # when it lost the first, seconds since the epoch
    away_s: float  # how long it had no router


def encode_router_move(m: RouterMove) -> bytes:
    return _pack({"v": VERSION, "t": "router_move", "p": m.process, "from": m.from_endpoint, "to": m.to_endpoint,
                  "at": m.at_wall_s, "away": m.away_s})


def decode_router_move(payload: bytes) -> RouterMove:
    o = _unpack(payload, "router_move")
    return RouterMove(_str(o, "p"), _str(o, "from"), _str(o, "to"), _float(o, "at"), _float(o, "away"))


@dataclass(frozen=True)
class Hold:
    """A process held (no new step) while no launcher led the run, from `from_wall_s` to `to_wall_s` (seconds
    since the epoch), at step `at_step`; `steps` the steps its wall clock went on meanwhile (realtime; 0 in
    lockstep, where the run's time does not go on while it holds)."""

    process: str
    from_wall_s: float
    to_wall_s: float
    at_step: int
    steps: int


def encode_hold(h: Hold) -> bytes:
    return _pack({"v": VERSION, "t": "hold", "p": h.process, "from": h.from_wall_s, "to": h.to_wall_s,
                  "k": h.at_step, "n": h.steps})


def decode_hold(payload: bytes) -> Hold:
    o = _unpack(payload, "hold")
    return Hold(_str(o, "p"), _float(o, "from"), _float(o, "to"), _int(o, "k"), _int(o, "n"))
