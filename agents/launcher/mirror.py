"""The launcher's side of a standby's mirror (`swarm standby`, agents/launcher/standby.py): while a standby's token
is on the routers, each record of the run folder's journal is put on `journal/live` as it is appended, and the
queryable `journal/bytes?from=OFFSET` answers any stretch of the file (a standby that starts late, or missed a
record, catches up from it). Without a standby nothing is put: a run without one is as it was."""

from __future__ import annotations

import secrets

import zenoh

from agents.launcher.journal import Journal
from agents.runtime.receipt import Drops
from swarm.wire import messages as msg
from swarm.wire.keys import Keys


class JournalMirror:
    def __init__(self, session: zenoh.Session, keys: Keys, journal: Journal, drops: Drops):
        self.keys, self.journal, self.drops = keys, journal, drops
        self.leader = secrets.token_hex(6)  # this launcher incarnation
        self.standbys: set[str] = set()
        self._pub = session.declare_publisher(keys.journal_live)
        self._decls = [
            self._pub,
            session.declare_queryable(keys.journal_bytes, self._on_query),
            session.liveliness().declare_subscriber(keys.standby("**"), self._on_standby, history=True),
        ]
        journal.tap = self._on_record

    def _on_standby(self, sample: zenoh.Sample) -> None:
        name = self.keys.standby_name(str(sample.key_expr))
        if name is None:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self.standbys.add(name)
        else:
            self.standbys.discard(name)

    def _on_record(self, offset: int, record: bytes) -> None:
        """A record appended (under the journal's lock: puts leave in the file's order)."""
        if self.standbys:
            self._pub.put(msg.JournalChunk(offset, record, offset + len(record), self.leader).encode())

    def _on_query(self, query: zenoh.Query) -> None:
        with query:
            try:
                offset = int(query.parameters.get("from"))
                if offset < 0:
                    raise ValueError
            except (TypeError, ValueError):
                self.drops()
                query.reply_err(f"journal/bytes: ?from=OFFSET (a byte offset >= 0) expected, got "
                                f"{str(query.parameters)!r}")
                return
            data, size = self.journal.read_from(offset, msg.JOURNAL_CHUNK_BYTES)
            query.reply(str(query.key_expr), msg.JournalChunk(offset, data, size, self.leader).encode())

    def close(self) -> None:
        self.journal.untap()  # no put in flight on the publisher it undeclares (tests/test_launcher_parts.py)
        for d in self._decls:
            d.undeclare()
