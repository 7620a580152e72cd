"""The report each robot sends once at the end of a run: its timing, memory, drops, who it heard when, and with
`[safety]`, `[network]` or `[communication]` what those did (the launcher gathers them into reports.json and
metrics.json). A message like those of swarm.wire.messages, declared the same way (docs/protocol.md)."""

from __future__ import annotations

from swarm.wire.fields import DictOf, Float, Int, ListOf, Nullable, Record, Str, Struct
from swarm.wire.messages import COUNT, ROBOT_ID, STEP
from swarm.wire.spec import Message, message, wire

SAFETY = Record(
    min_distance=Nullable(Float()), min_step=Int(lo=-1), min_with=Int(lo=-1), acting=COUNT, infeasible=COUNT,
    misses=COUNT, stale=COUNT, max_age_steps=COUNT, dropped=COUNT)
NETWORK = Record(sent=COUNT, suppressed=COUNT, received=COUNT, missed=(Nullable(COUNT), None))
LINKS = Record(added=COUNT, removed=COUNT, one_sided=COUNT)
STEP_RUN = Struct(STEP, STEP, make=lambda a, b: [a, b], parts=list, doc="[first, last]")


@message("report")
class Report(Message):
    """A robot's figures at the end of a run."""

    robot_id: int = wire("robot_id", ROBOT_ID, "the robot")
    steps: int = wire("steps", COUNT, "steps this incarnation ran")
    first_step: int = wire("first_step", STEP, "the step it started (or resumed) from")
    incarnation: int = wire("incarnation", COUNT, "0 for a robot that was never restarted")
    late_steps: int = wire("late_steps", COUNT, "realtime: steps whose work ended after their deadline")
    age_bin_s: float = wire("age_bin_s", Float(lo=0.0), "width of the age histogram's bins [s]")
    age_hist: list[int] = wire("age_hist", ListOf(COUNT), "realtime: how old the neighbour data used was, per bin")
    dropped: int = wire("dropped", COUNT, "malformed or foreign messages and replies counted and dropped")
    pulls: int = wire("pulls", COUNT, "lockstep: neighbour messages fetched again after a miss")
    peak_rss_mb: float = wire("peak_rss_mb", Float(lo=0.0), "peak resident memory [MB]")
    wall_seconds: float = wire("wall_seconds", Float(), "its loop's wall time [s]")
    pid: int | None = wire("pid", Nullable(COUNT), "its process id (null: one this launcher did not start, of a "
                                                   "resumed run)")
    received: dict = wire("received", DictOf(Str(max_len=16), ListOf(STEP_RUN)),
                          "neighbour id -> runs of steps of the state messages heard from it")
    held: int = wire("held", COUNT, "messages still held at the end (a leak shows here)")
    plant: str = wire("plant", Str("sim", "ros2"), "what it drove", default="sim")
    stale_steps: int = wire("stale_steps", COUNT, "ros2: steps stopped on a stale pose", default=0)
    rejoins: list = wire("rejoins", ListOf(STEP_RUN), "realtime: [from step, to step] of each jump to the wall clock",
                         default=[])
    safety: dict | None = wire("safety", Nullable(SAFETY), "with [safety]: the filter's figures (docs/safety.md)",
                               default=None)
    network: dict | None = wire("network", Nullable(NETWORK), "with [network]: its messages (docs/network.md)",
                                default=None, omit_none=True)
    links: dict | None = wire("links", Nullable(LINKS), "with [communication]: its edges added and removed over "
                              "the run, and (realtime) the steps an edge it decided was not listed by the other end",
                              default=None, omit_none=True)
