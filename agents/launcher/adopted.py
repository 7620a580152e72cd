"""The reference and the topology manager of a resumed run (or a standby's takeover) that went on through the
resume: this launcher did not start them, so it watches their liveliness tokens, and starts one here once the
token has been gone for longer than the process itself would go on without a router.

Never two incarnations at once: a served process cut off from every router of the run ends by itself once it has
had none for --step-timeout (agents.runtime.presence: `launcher_gone`), and a replacement starts only after its
token has been gone --step-timeout + ADOPTED_MARGIN_S, judged while this launcher's own router link is up; the
resume service refuses a second process of the role while the first one's token is alive
(agents.launcher.resume). A plain part with no session: the launcher feeds it the tokens it sees.
"""

from __future__ import annotations

from agents.defaults import ADOPTED_MARGIN_S, LINK_GRACE_S
from agents.kinds import ProcessId
from swarm.wire.keys import Keys


class AdoptedServices:
    """The services `idents` that went on through a resume, until each is gone (then `due` hands it over, once)."""

    def __init__(self, keys: Keys, idents, *, step_timeout_s: float):
        self.keys = keys
        self.watched: set[ProcessId] = set(idents)
        self.grace_s = step_timeout_s + ADOPTED_MARGIN_S
        self._gone_since: dict[ProcessId, float] = {}

    def due(self, alive: set[str], now: float, link_ok_since: float | None) -> list[tuple[ProcessId, float]]:
        """(service, seconds its token has been gone) for each one to start again here now; it is watched no more
        (a process this launcher starts is its supervisor's child)."""
        if link_ok_since is None or now - link_ok_since < LINK_GRACE_S:
            self._gone_since.clear()  # its own link down or new: every token may be away for a moment
            return []
        out = []
        for ident in sorted(self.watched, key=str):
            if self.keys.token(ident) in alive:
                self._gone_since.pop(ident, None)
                continue
            since = self._gone_since.setdefault(ident, now)
            if now - since > self.grace_s:
                out.append((ident, now - since))
                self.watched.discard(ident)
                del self._gone_since[ident]
        return out
