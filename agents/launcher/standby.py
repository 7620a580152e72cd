"""`swarm standby`: a launcher in waiting, on another host. It mirrors the run folder's journal live over zenoh
into a folder of its own (no shared disk: agents/launcher/mirror.py is the launcher's side), watches the
launcher's token, and when the launcher has been gone MOVE_GRACE_S + STANDBY_GRACE_S it takes the run over
exactly as `swarm run --resume` does, from its mirror, with no person.

Several standbys: each declares `standby/syncing/<name>` while it catches up and `standby/ready/<name>` once its
mirror holds the whole journal; the oldest ready one (names begin with the start time) takes over, the others
see the new launcher's token and mirror its journal from the start (its file is its own mirror and what it
appends). The election is on liveliness, as the routers see it: the same set of tokens for every standby joined
to them, no extra round of messages; a standby cut off from the others' routers would lead a second launcher,
which the `--resume` check refuses once it sees the first one's token.
"""

from __future__ import annotations

import os
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from agents.defaults import MOVE_GRACE_S, QUERY_TIMEOUT_S, STANDBY_GRACE_S, STANDBY_RETRY_S, STANDBY_RUN_WAIT_S
from agents.launcher.journal import JOURNAL_NAME, JournalError, read
from agents.runtime.presence import Presence
from agents.runtime.receipt import Drops, decoded
from swarm.wire import messages as msg
from swarm.wire.keys import Keys


class StandbyError(Exception):
    """Why this standby cannot stand by (one line)."""


@dataclass(frozen=True)
class Takeover:
    """What a standby hands the resume: who takes over, when it saw the launcher's token go (wall s), and the run's
    liveliness tokens it held then (who goes on: its subscriber saw every change, where a fresh liveliness query
    just after the launcher's host was cut off came back empty now and then)."""

    by: str
    gone_wall_s: float
    alive: frozenset[str] = frozenset()


class Turns:
    """Whose turn it is to take a run over, as one standby (`me`) sees the others' ready tokens: the oldest ready
    name. A standby whose ready token went after the launcher did is taking the run over (it undeclares its token
    as it hands over), so it still counts for `hold_s` after the launcher went; without that, a standby that looked
    a moment after the oldest had handed over found itself the oldest and led a second launcher (seen in CI)."""

    def __init__(self, me: str, hold_s: float):
        self.me, self.hold_s = me, hold_s
        self.ready: set[str] = set()
        self.left: dict[str, float] = {}  # a ready token gone: when (monotonic s)

    def seen(self, name: str, ready: bool, at: float) -> None:
        """A ready token came (ready) or went, at `at` (monotonic s)."""
        if ready:
            self.ready.add(name)
            self.left.pop(name, None)
        elif name in self.ready:
            self.ready.discard(name)
            self.left[name] = at

    def mine(self, gone_at: float, now: float) -> bool:
        """Whether it is this standby's turn, the launcher gone since `gone_at` (monotonic s); its own name counts
        whether or not it hears its token."""
        names = self.ready | {self.me}
        if now - gone_at <= self.hold_s:
            names |= {name for name, at in self.left.items() if at >= gone_at}
        return min(names) == self.me


def standby_name() -> str:
    """Oldest first when sorted: the start time (µs), then host and process id."""
    return f"{time.time_ns() // 1000:017d}-{socket.gethostname()[:24]}-{os.getpid()}"


def check_folder(out: Path, namespace: str) -> None:
    """A folder a standby may mirror into: new, empty, or a mirror of this same run (namespace) not finished."""
    if out.exists() and not out.is_dir():
        raise StandbyError(f"--out: {out} is a file, not a folder")
    journal = out / JOURNAL_NAME
    if not journal.exists():
        if out.exists() and any(out.iterdir()):
            raise StandbyError(f"--out: {out} holds files but no run journal: give a new or empty folder")
        return
    try:
        header = read(journal).header
    except JournalError as exc:
        raise StandbyError(f"--out: {exc}") from None
    if header.get("namespace") != namespace:
        raise StandbyError(f"--out: {out} holds another run (namespace {header.get('namespace')!r}, not "
                           f"{namespace!r}): give a new or empty folder")


class Mirror:
    """The standby's copy of the journal file: chunks appended at its end in order, what it missed fetched from
    the launcher (`fetch(offset)` -> a JournalChunk or None), and started again from nothing when another launcher
    leads (its file is another). Driven from one thread."""

    def __init__(self, path: Path, fetch: Callable[[int], msg.JournalChunk | None]):
        self.path, self.fetch = path, fetch
        self.leader: str | None = None
        self.size = 0
        self.known = 0  # the launcher's file size as last heard
        self._f = open(path, "wb")

    @property
    def complete(self) -> bool:
        return self.leader is not None and self.size >= self.known

    def take(self, chunk: msg.JournalChunk) -> None:
        if chunk.leader != self.leader:
            self._restart(chunk.leader)
        self.known = max(self.known, chunk.size)
        if chunk.offset > self.size:
            self.catch_up(chunk.offset)
        if chunk.offset <= self.size < chunk.offset + len(chunk.data):
            self._write(chunk.data[self.size - chunk.offset:])

    def catch_up(self, until: int | None = None) -> bool:
        """Fetch from the end of the mirror until `until` (default: the launcher's file as it is); whether done."""
        while until is None or self.size < until:
            chunk = self.fetch(self.size)
            if chunk is None:
                return False
            if chunk.leader != self.leader:
                self._restart(chunk.leader)
                continue
            self.known = max(self.known, chunk.size)
            if not chunk.data:
                return until is None or self.size >= until
            self._write(chunk.data)
        return True

    def _restart(self, leader: str) -> None:
        self._f.seek(0)
        self._f.truncate()
        self.size, self.known, self.leader = 0, 0, leader

    def _write(self, data: bytes) -> None:
        self._f.write(data)
        self.size += len(data)

    def close(self) -> None:
        """Durable before a takeover reads it."""
        if not self._f.closed:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()


class Standby:
    """One standby on `session` for the run of namespace `keys.ns`, mirroring into `out`; `run()` returns a
    Takeover when it is its turn to lead, or None when the run finished without needing it."""

    def __init__(self, session: zenoh.Session, keys: Keys, out: Path, *, grace_s: float = STANDBY_GRACE_S,
                 wait_s: float = STANDBY_RUN_WAIT_S, say: Callable[[str], None] = print):
        self.session, self.keys, self.out, self.grace_s, self.say = session, keys, out, grace_s, say
        self.wait_s = wait_s  # how long it waits for the run's launcher (a standby may start first)
        self.name = standby_name()
        self.drops = Drops()
        self.chunks: queue.Queue[msg.JournalChunk] = queue.Queue()
        # its turn, or another's, lasts until STANDBY_RETRY_S past the takeover's grace: then it stands again
        self.turns = Turns(self.name, MOVE_GRACE_S + grace_s + STANDBY_RETRY_S)
        self._lock = threading.Lock()
        out.mkdir(parents=True, exist_ok=True)
        self.mirror = Mirror(out / JOURNAL_NAME, self._fetch)
        self.presence = Presence(session, keys)
        self._decls = [
            session.declare_subscriber(keys.journal_live, self._on_chunk),
            session.liveliness().declare_subscriber(keys.standby("ready/*"), self._on_ready, history=True),
        ]
        self._token = session.liveliness().declare_token(keys.standby(f"syncing/{self.name}"))

    def _on_chunk(self, sample: zenoh.Sample) -> None:
        chunk = decoded(msg.JournalChunk.decode, sample.payload.to_bytes(), self.drops)
        if chunk is not None:
            self.chunks.put(chunk)

    def _on_ready(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).rsplit("/", 1)
        with self._lock:
            self.turns.seen(parts[-1], sample.kind == zenoh.SampleKind.PUT, time.monotonic())

    def _fetch(self, offset: int) -> msg.JournalChunk | None:
        for reply in self.session.get(f"{self.keys.journal_bytes}?from={offset}", timeout=QUERY_TIMEOUT_S):
            if reply.ok is not None:
                chunk = decoded(msg.JournalChunk.decode, reply.ok.payload.to_bytes(), self.drops)
                if chunk is not None and chunk.offset == offset:
                    return chunk
        return None

    def _wait_for_run(self) -> None:
        if not self.presence.wait_until(lambda alive: any(self.keys.parse_launcher(k) is not None for k in alive),
                                        self.wait_s):
            raise StandbyError(f"--namespace: no run in namespace {self.keys.ns!r} (no launcher's token on the "
                               f"routers within {self.wait_s:g} s, --wait)")

    def _drain(self, timeout_s: float) -> None:
        try:
            chunk = self.chunks.get(timeout=timeout_s)
        except queue.Empty:
            return
        while True:
            self.mirror.take(chunk)
            try:
                chunk = self.chunks.get_nowait()
            except queue.Empty:
                return

    def _set_ready(self, ready: bool) -> None:
        self._token.undeclare()
        self._token = self.session.liveliness().declare_token(
            self.keys.standby(f"{'ready' if ready else 'syncing'}/{self.name}"))

    def run(self) -> Takeover | None:
        self._wait_for_run()
        if not self.mirror.catch_up():
            raise StandbyError(f"the launcher of namespace {self.keys.ns!r} did not answer for its journal")
        self._set_ready(True)
        self.say(f"standing by: {self.mirror.size:,} bytes of the journal mirrored into {self.out}")
        ready = True
        while True:
            self._drain(0.05)
            if self.presence.done_seen():
                return None
            # how long no launcher has led the run, as this standby's session sees it: 0 while one leads, and 0
            # while this standby has no router itself (cut off, it must not take over a run it cannot reach)
            absent = self.presence.absent_s()
            if absent == 0.0:
                if not ready and self.presence.launchers and self.mirror.complete:  # the new launcher's, caught up
                    self._set_ready(True)
                    ready = True
                continue
            if absent < MOVE_GRACE_S + self.grace_s:
                continue
            if ready and self._first(absent):
                self.mirror.catch_up()  # whatever it can still get (nothing, if the launcher's host is gone)
                return self._hand_over(time.time() - absent)
            if ready:  # not this one's turn: it mirrors the next launcher's journal from its start
                self._set_ready(False)
                ready = False
            elif absent > self.turns.hold_s:
                self._set_ready(True)  # no launcher came: the one whose turn it was failed, so stand again
                ready = True

    def _first(self, absent: float) -> bool:
        """It is this standby's turn (Turns), the launcher gone `absent` s."""
        now = time.monotonic()
        with self._lock:
            return self.turns.mine(now - absent, now)

    def _hand_over(self, gone_at: float) -> Takeover:
        self.mirror.close()
        with self.presence.cond:
            alive = frozenset(self.presence.alive)
        self.close()
        return Takeover(self.name, gone_at, alive)

    def close(self) -> None:
        """Its token and subscribers gone (once: a hand-over closes it before the session ends)."""
        if self._decls:
            self._token.undeclare()
            for d in self._decls:
                d.undeclare()
            self._decls = []
