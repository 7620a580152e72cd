"""What makes a run outlive its launcher: the run's configuration as the journal's header (and back), the checks
a folder passes before it is resumed, and the restore of a launcher's state from the journal's records
(agents.launcher.journal holds the file format)."""

from __future__ import annotations

import dataclasses
import json
import time
from functools import partial
from pathlib import Path

import zenoh

from agents.defaults import QUERY_TIMEOUT_S, ROUTER_PROBE_S
from agents.launcher.config import RunConfig
from agents.launcher.journal import JOURNAL_NAME, JournalError, Kind, Replay, read
from agents.robot.plant import PlantSpec
from swarm.scenarios import ScenarioError, parse_scenario_text, scenario_to_toml
from swarm.wire import messages as msg
from swarm.wire.keys import Keys, range_selector

# RunConfig's fields a resumed launcher takes from the header as they were (the others: see config_of)
_PLAIN = ("mode", "connect", "external_agents", "namespace", "step_timeout_s", "join_timeout_s", "receive_window",
          "on_failure", "max_restarts", "when_exhausted", "repair", "zenoh_config", "launcher_grace_s", "journal_sync")


def header_of(cfg: RunConfig, *, namespace: str, endpoint: str, own_router: bool) -> dict:
    """The journal's header: the run's configuration, its scenario, where its processes join."""
    plain = {k: getattr(cfg, k) for k in _PLAIN}
    plain = {k: (v.value if hasattr(v, "value") else v) for k, v in plain.items()}
    return {**plain, "namespace": namespace, "endpoint": endpoint, "own_router": own_router,
            "secure": None if cfg.secure is None else str(cfg.secure),
            "plants": {str(r): dataclasses.asdict(p) for r, p in cfg.plants.items()},
            "viewer": None if cfg.viewer is None else [cfg.viewer[0].value, cfg.viewer[1]],
            "scenario": scenario_to_toml(cfg.scn)}


def config_of(header: dict, run_dir: Path) -> RunConfig:
    """The RunConfig a resumed launcher runs (no faults: those were the first launcher's to inject; the viewer, an
    observer, is not started again)."""
    try:
        scn = parse_scenario_text(header["scenario"], source=str(run_dir / JOURNAL_NAME))
        plain = {k: header[k] for k in _PLAIN}
        plants = {int(r): PlantSpec(**p) for r, p in header["plants"].items()}
        secure = None if header["secure"] is None else Path(header["secure"])
    except (KeyError, TypeError, ScenarioError) as exc:
        raise JournalError(f"{run_dir}: the journal's header cannot be read ({exc}): written by an incompatible "
                           f"version of swarm?") from None
    return RunConfig(scn, run_dir, secure=secure, plants=plants, **plain)


def resumable(run_dir: Path) -> Replay:
    """The journal of `run_dir`, if the run there can be resumed; JournalError naming why not."""
    if not run_dir.is_dir():
        raise JournalError(f"{run_dir}: no such folder")
    replay = read(run_dir / JOURNAL_NAME)
    if replay.finished or (run_dir / "metrics.json").exists():
        raise JournalError(f"{run_dir}: this run has finished (its metrics.json is written): nothing to resume")
    if not replay.of(Kind.START):
        raise JournalError(f"{run_dir}: this run never started (its launcher died before the start signal): "
                           f"start it again with swarm run")
    return replay


def resumed_run(run_dir: Path, endpoints: str | None = None, *, own_router: bool | None = None):
    """(the RunConfig, the Restored state) of the run in `run_dir`, its processes joining `endpoints` if given
    (`own_router` False: the resumed launcher joins them rather than keep the run's own router; None: as the run
    had it); JournalError naming why it cannot be resumed."""
    replay = resumable(run_dir)
    config = config_of(replay.header, run_dir)
    restored = restore(replay, run_dir / JOURNAL_NAME)
    if endpoints is not None:
        replay.header["endpoint"] = endpoints
        keeps = bool(config.connect) if own_router is None else not own_router
        config = dataclasses.replace(config, connect=endpoints if keeps else None)
    return config, restored


@dataclasses.dataclass
class Restored:
    """A launcher's state as the journal left it: the planner state, the start (mode, wall s), the restarts,
    the events (topic, payload) to feed again, and when the journal was last written (wall s)."""

    planner_state: msg.PlannerState | None
    start: tuple[str, float]
    restarts: list[msg.Restart]
    events: list[tuple[str, bytes]]
    outages: list[dict]
    last_written_s: float
    replay: Replay
    takeover: object | None = None  # a standby's (agents.launcher.standby.Takeover): who took over, from when
    leaving: dict[int, int] = dataclasses.field(default_factory=dict)  # lost robots not out yet -> out from step


def restore(replay: Replay, journal_path: Path) -> Restored:
    planner = None
    restarts: dict[int, msg.Restart] = {}
    events, outages = [], []
    leaving: dict[int, int] = {}
    for kind, payload in replay.records:
        if kind is Kind.PLANNER:
            planner = msg.PlannerState.decode(payload)
        elif kind is Kind.RESTART:
            i, fields = json.loads(payload)
            restarts[i] = msg.Restart.from_map(fields, "the journal's restart")
        elif kind is Kind.EVENT:
            topic, hex_payload = json.loads(payload)
            events.append((topic, bytes.fromhex(hex_payload)))
        elif kind is Kind.OUTAGE:
            outages.append(json.loads(payload))
        elif kind is Kind.LEAVING:
            rid, out_from = json.loads(payload)
            leaving[rid] = out_from
        elif kind is Kind.EXCUSED:  # it got out (or was out at once)
            leaving.pop(json.loads(payload), None)
    mode, wall_s = json.loads(replay.of(Kind.START)[-1])
    return Restored(planner, (mode, wall_s), [restarts[i] for i in sorted(restarts)], events, outages,
                    journal_path.stat().st_mtime, replay, leaving=leaving)


def outage(restored: Restored, start_wall_s: float, team_step: int) -> dict:
    """The launcher outage a resume ends: from the journal's last write to now, seconds since the run's start; a
    standby's takeover says who took over and how long after it saw the launcher's token go (`takeover_s`)."""
    now = time.time()
    out = {"from_s": restored.last_written_s - start_wall_s, "to_s": now - start_wall_s,
           "at_step": max(0, team_step)}
    t = restored.takeover
    if t is not None:  # from when the standby saw the launcher's token go (its mirror's last write is its own)
        out.update(from_s=t.gone_wall_s - start_wall_s, taken_over_by=f"standby {t.by}",
                   takeover_s=now - t.gone_wall_s)
    return out


def journaled(journal, topic: str, handler):
    """`handler` of a subscriber's samples, each appended to `journal` first (as an event of `topic`)."""
    def on(sample: zenoh.Sample) -> None:
        journal.append_json(Kind.EVENT, [topic, sample.payload.to_bytes().hex()])
        handler(sample)
    return on


# ---- the zenoh side of a resume -----------------------------------------------------------------------------
class Received:
    """A payload as a subscriber's sample has it (what a journal's event is fed back as)."""

    def __init__(self, payload: bytes):
        self.payload = zenoh.ZBytes(payload)


def live_tokens(session: zenoh.Session, keys: Keys, tries: int = 2) -> set[str]:
    """The run's liveliness tokens on the routers now: a liveliness query, asked before the session declares
    anything (zenoh 1.10 here: one asked just after a liveliness subscriber's declaration came back empty), and
    asked again if it finds nothing (the whole machine was lost, or the answer was lost)."""
    for _ in range(tries):
        found = {str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_all, timeout=QUERY_TIMEOUT_S)
                 if r.ok is not None}
        if found:
            return found
    return set()


def router_answers(endpoint: str, cfg: RunConfig) -> bool:
    """Whether the run's own router still answers at `endpoint` (a resumed run on the same host: it went on)."""
    from swarm.wire.transport import JoinError, open_client

    own = str(cfg.secure / "launcher.json5") if cfg.secure else cfg.zenoh_config
    try:
        with open_client(endpoint, connect_timeout_ms=int(ROUTER_PROBE_S * 1000), config_file=own):
            return True
    except JoinError:
        return False


def fetch_missed(session: zenoh.Session, keys, collected, *, margin_steps: int) -> None:
    """Samples and reports lost on the way (the router was away for a moment), asked again of their robot, their
    replies taken as the subscribers take them: samples below its newest (all of them once it has reported), and
    the report of a robot that may have finished."""
    def on_reply(handle, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            handle(reply.ok)

    for rid, lo, hi in collected.holes(margin_steps=margin_steps):
        session.get(range_selector(keys.robot_sample(rid), lo, hi), partial(on_reply, collected.on_sample),
                    timeout=QUERY_TIMEOUT_S, consolidation=zenoh.ConsolidationMode.NONE)
    for rid in collected.unreported_finished():
        session.get(keys.robot_report(rid), partial(on_reply, collected.on_report), timeout=QUERY_TIMEOUT_S,
                    consolidation=zenoh.ConsolidationMode.NONE)
