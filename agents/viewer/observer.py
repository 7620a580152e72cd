"""`swarm viewer`: an observer that streams a running swarm to the rerun viewer (the recording itself is
`agents.viewer.recording`).

The viewer subscribes like any other observer (robot samples, reference, topology events, liveliness) and logs on
a simulated-time timeline taken from the messages' step numbers, never the wall clock. Nothing waits for it: its
callbacks only store, a slow viewer skips samples (it logs the newest complete one and counts the rest), and a
dead or absent viewer changes nothing. Robot processes never import this module (rerun costs ~60 MB).
"""

from __future__ import annotations

import sys
import threading

import numpy as np
import zenoh

from agents.defaults import LAUNCHER_GRACE_S, VIEWER_POLL_S
from agents.runtime.process import Context, Role, run_role
from agents.runtime.receipt import Drops, decoded, robot_sample
from agents.runtime.waits import replies
from agents.viewer.recording import (
    BACKLOG_FRAMES,
    SwarmLogger,
    open_recording,
    serve_line,
    serve_until_interrupted,
)
from swarm.communication import edges_at
from swarm.scenarios import Scenario, reference_warnings
from swarm.wire import messages as msg
from swarm.wire.identity import VIEWER
from swarm.wire.keys import range_selector


class LiveViewer:
    """Collects samples from the swarm (callbacks only store) and logs complete frames from its own thread. What
    is malformed or foreign (a robot that is not the run's, or not its key's) is counted in `drops` and dropped."""

    def __init__(self, session: zenoh.Session, keys, scn: Scenario, logger: SwarmLogger, drops: Drops):
        self.session, self.keys, self.scn, self.logger, self.drops = session, keys, scn, logger, drops
        self.lock = threading.Condition()  # notified when a step's samples are complete
        self.ready = 0  # complete steps not yet taken by pump()
        self.samples: dict[int, dict[int, list[float]]] = {}
        self.refs: dict[int, list[float]] = {}
        self.events: list[tuple[int, str, str]] = []
        self.skipped = 0
        self.logged_until = -1
        self.graph_until = 0  # graph epochs known up to this step
        self.pending_epochs: list = []  # known epochs that have not ended yet
        self.shown_epoch = None
        self.replan_from: int | None = None  # a membership change: the graph epochs from here are asked again
        self.m = len(scn.robots)
        self.subs = [
            session.declare_subscriber(keys.all_samples, self._on_sample),
            session.declare_subscriber(keys.reference_state, self._on_reference),
            session.declare_subscriber(keys.topology_event, self._on_event),
            session.declare_subscriber(keys.supervisor_event, self._on_restart),
            session.declare_subscriber(keys.topology_membership, self._on_membership),
            session.declare_subscriber(keys.topology_partition, self._on_partition),
            session.declare_subscriber(keys.robot_event("*"), self._on_robot_event),
            session.liveliness().declare_subscriber(keys.alive_robots, self._on_alive, history=True),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        s = robot_sample(sample.payload.to_bytes(), str(sample.key_expr), self.scn.index_of, self.drops)
        if s is None:
            return
        if s.step % self.scn.record_every and s.step != self.scn.steps:
            return  # a checkpoint between record steps: not a frame
        with self.lock:
            if s.step > self.logged_until:
                by_robot = self.samples.setdefault(s.step, {})
                by_robot[s.robot_id] = (s.pose, s.active, s.filtering, s.rest[5:7], s.links)
                if len(by_robot) == self.m:
                    self.ready += 1
                    self.lock.notify()

    def wait_ready(self, timeout_s: float) -> None:
        """Until a step's samples are complete (or `timeout_s`)."""
        with self.lock:
            self.lock.wait_for(lambda: self.ready > 0, timeout_s)

    def _on_reference(self, sample: zenoh.Sample) -> None:
        batch = decoded(msg.ReferenceBatch.decode, sample.payload.to_bytes(), self.drops)
        if batch is None:
            return
        with self.lock:
            for r in batch.states():
                if r.step > self.logged_until:
                    self.refs[r.step] = r.q0

    def _on_event(self, sample: zenoh.Sample) -> None:
        body = decoded(msg.TopologyEvent.decode, sample.payload.to_bytes(), self.drops)
        if body is None:
            return
        with self.lock:
            self.events.append((body.from_step, "live change", body.graph))

    def _on_restart(self, sample: zenoh.Sample) -> None:
        r = decoded(msg.Restart.decode, sample.payload.to_bytes(), self.drops)
        if r is None:
            return
        text = f"restart: {r.process} {r.cause} at step {r.at_step} (pid {r.pid or '?'} -> {r.new_pid})"
        with self.lock:
            self.events.append((max(self.logged_until, 0), "restart", text))

    def _on_membership(self, sample: zenoh.Sample) -> None:
        c = decoded(msg.MembershipChange.decode, sample.payload.to_bytes(), self.drops)
        if c is None:
            return
        edges = f"; repaired with {', '.join(f'{e[0]}-{e[1]}' for e in c.edges_added)}" if c.edges_added else ""
        with self.lock:
            self.events.append((max(self.logged_until, 0), "team", f"team: robot {c.robot} {c.change} from step "
                                                                   f"{c.step} (t = {c.step * self.scn.dt:g} s){edges}"))
            self.replan_from = c.step if self.replan_from is None else min(self.replan_from, c.step)

    def _on_partition(self, sample: zenoh.Sample) -> None:
        partition = decoded(msg.Partition.decode, sample.payload.to_bytes(), self.drops)
        if partition is None:
            return
        unheard = partition.unheard
        text = (f"partition: the topology manager cannot hear robots {', '.join(map(str, unheard))}" if unheard
                else "partition healed: every robot is heard again")
        with self.lock:
            self.events.append((max(self.logged_until, 0), "restart" if unheard else "team", text))

    def _on_robot_event(self, sample: zenoh.Sample) -> None:
        """What a robot's plant says (a ROS 2 robot stopped on a stale pose, resumed), at its own step."""
        event = decoded(msg.RobotEvent.decode, sample.payload.to_bytes(), self.drops)
        if event is None:
            return
        with self.lock:
            self.events.append((event.step, "robot", f"robot {event.robot_id}: {event.text}"))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        process = self.keys.token_process(str(sample.key_expr))
        if process is None or not process.is_robot:
            return
        joined = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self.events.append((max(self.logged_until, 0), "robot", f"{process} {'joined' if joined else 'left'}"))

    def _graph_epochs(self, from_step: int) -> list:
        """The graph epochs from `from_step`: the first valid reply (the others are counted and dropped)."""
        for payload in replies(self.session, f"{self.keys.topology_graph}?from={from_step}", self.drops):
            got = decoded(msg.GraphEpochs.decode, payload, self.drops)
            if got is not None:
                return got.epochs
        return []

    def _with_reference(self, frames: list) -> list:
        """Frames whose reference sample never came (a message lost just after this viewer subscribed, on a busy
        machine) get it from the reference's queryable, as a robot that missed one does."""
        lost = [k for k, _, q0 in frames if q0 is None and k < self.scn.steps]
        if not lost:
            return frames
        got: dict[int, list[float]] = {}
        for payload in replies(self.session, range_selector(self.keys.reference_state, lost[0], lost[-1] + 1),
                               self.drops):
            batch = decoded(msg.ReferenceBatch.decode, payload, self.drops)
            if batch is not None:
                got.update((r.step, r.q0) for r in batch.states())
        return [(k, by_robot, q0 if q0 is not None else got.get(k)) for k, by_robot, q0 in frames]

    def pump(self) -> int:
        """Log the newest complete sample (skipping older complete ones if it fell behind); returns frames logged."""
        with self.lock:
            complete = sorted(k for k, v in self.samples.items() if len(v) == self.m)
            self.ready = 0
            if not complete:
                events, self.events = self.events, []
                for step, _kind, text in events:
                    self.logger.event(step, text)
                return 0
            # keep up: if more than a few are waiting, jump to the newest
            take = complete if len(complete) <= BACKLOG_FRAMES else complete[-1:]
            self.skipped += len(complete) - len(take)
            frames = [(k, self.samples.pop(k), self.refs.get(k)) for k in take]
            for k in complete:
                self.samples.pop(k, None)
            newest = take[-1]
            for k in [k for k in self.samples if k < newest]:
                del self.samples[k]
            for k in [k for k in self.refs if k < newest]:
                del self.refs[k]
            self.logged_until = newest
            events, self.events = self.events, []
        for step, kind, text in events:
            self.logger.event(step, text if kind != "live change" else f"topology: live change to {text!r}",
                              level="WARN" if kind == "restart" else "INFO")
        frames = self._with_reference(frames)
        index = self.scn.index_of
        with self.lock:
            replan, self.replan_from = self.replan_from, None
        if replan is not None and replan < self.graph_until:
            self.graph_until = max(replan, self.logged_until + 1 if not frames else frames[0][0])
            self.pending_epochs = [e for e in self.pending_epochs if e.start < self.graph_until]
        for k, by_robot, q0 in frames:
            if self.scn.communication is not None:  # the graph follows the robots: this step's, from the samples
                self._range_limited_graph(k, by_robot)
            while self.scn.communication is None and k >= self.graph_until:
                epochs = self._graph_epochs(self.graph_until)
                if not epochs:
                    break
                self.pending_epochs += [e for e in epochs if e.end > self.graph_until]
                self.graph_until = epochs[-1].end
            while self.pending_epochs and self.pending_epochs[0].end <= k:
                self.pending_epochs.pop(0)
            current = self.pending_epochs[0] if self.pending_epochs else None
            if current is not None and current.start <= k and current is not self.shown_epoch:
                self.shown_epoch = current
                self.logger.set_graph(current.start, current.graph, current.edges)
            poses = np.zeros((self.m, 3))
            active = np.ones(self.m, dtype=bool)
            filtering = np.zeros(self.m, dtype=bool)
            rho = np.zeros((2, self.m))
            for rid, (pose, on, acting, gains, _) in by_robot.items():
                poses[index[rid]] = pose
                active[index[rid]] = on
                filtering[index[rid]] = acting
                rho[:, index[rid]] = gains
            self.logger.frame(k, poses, None if q0 is None else np.asarray(q0), active, filtering,
                              rho if self.scn.gains.adaptive else None)
        return len(frames)


    def _range_limited_graph(self, k: int, by_robot: dict) -> None:
        """[communication]: the edges of step k from its samples (swarm.communication.edges_at), drawn as they
        appear and go, each change a line of the event log."""
        index = self.scn.index_of
        x, y = np.zeros(self.m), np.zeros(self.m)
        for rid, (pose, *_) in by_robot.items():
            x[index[rid]], y[index[rid]] = pose[0], pose[1]
        links = {rid: v[4] or [] for rid, v in by_robot.items()}
        i, j = edges_at(self.scn.communication, self.m, x, y, links, index, decide=k < self.scn.steps)
        ids = self.scn.robot_ids
        edges = [(ids[a], ids[b]) for a, b in zip(i.tolist(), j.tolist())]
        self.logger.set_edges(k, edges)


class ViewerProcess(Role):
    """The observer process: logs what it sees until the done signal (nothing waits for it, it is not restarted)."""

    def __init__(self, ctx: Context, sink: str, target: str | None, keep_serving: bool = False,
                 bind: str | None = None):
        self.presence = ctx.presence
        self.keep_serving = keep_serving
        self.rec, where = open_recording(sink, target, ctx.scn, bind=bind)
        if where:
            print(where, file=sys.stderr, flush=True)
        self.logger = SwarmLogger(self.rec, ctx.scn)
        for w in reference_warnings(ctx.scn):
            self.logger.event(0, w, level="WARN")
        self.live = LiveViewer(ctx.session, ctx.keys, ctx.scn, self.logger, ctx.drops)

    def run(self, start) -> None:
        p, live = self.presence, self.live
        while not (p.launcher_gone() or p.done()):
            if not live.pump():
                live.wait_ready(VIEWER_POLL_S)  # then the done signal is looked at again
        while live.pump():
            pass

    def report(self) -> None:
        """Everything is logged and flushed before the token goes (the launcher of a kept web viewer waits for that)."""
        self.logger.event(max(self.live.logged_until, 0),
                          f"viewer: logged {self.logger.frames} samples, skipped {self.live.skipped}")
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        if not self.keep_serving:
            self.rec.disconnect()


def run_viewer(*, endpoint: str, namespace: str, sink: str, target: str | None, zenoh_config: str | None = None,
               keep_serving: bool = False, launcher_grace_s: float = LAUNCHER_GRACE_S, bind: str | None = None) -> None:
    roles: list[ViewerProcess] = []

    def make(ctx: Context) -> ViewerProcess:
        roles.append(ViewerProcess(ctx, sink, target, keep_serving, bind))
        return roles[0]

    run_role(make, process=VIEWER, endpoint=endpoint, namespace=namespace, zenoh_config=zenoh_config,
             launcher_grace_s=launcher_grace_s)
    if keep_serving and roles:
        print(serve_line(target, keep_serving=True, bind=bind), file=sys.stderr, flush=True)
        serve_until_interrupted(roles[0].rec)
