"""`swarm reference`: system 0, eq. (2), publishing q0(t_k), v0, omega0 (and z20) step by step for the informed
robots. It uses the simulator's own reference table, so both see the very same numbers, and it has no other
state: any step can be served again (a queryable, `?from=;to=`), and a restarted reference simply carries on
from where the launcher says the robots stand.

lockstep: publishes batches of REFERENCE_BATCH_STEPS steps, a few batches ahead of the slowest informed robot
(it follows their samples), so robots never wait on it and nothing floods. realtime: paced by the wall clock,
publishes each batch REFERENCE_PREVIEW_S ahead of time (a preview of the planned trajectory).
"""

from __future__ import annotations

import threading
import time

import zenoh

from agents.defaults import (
    LAUNCHER_GRACE_S,
    REFERENCE_BATCH_STEPS,
    REFERENCE_MAX_REPLY_STEPS,
    REFERENCE_PREVIEW_S,
    STEP_POLL_S,
)
from agents.runtime.process import Context, Role, RunAborted, Start, run_role
from agents.runtime.receipt import Drops, decoded
from swarm.reference import OMEGA0, THETA0, V0, X0, Y0, reference_table, z20_series
from swarm.wire import messages as msg
from swarm.wire.identity import REFERENCE
from swarm.wire.keys import step_range


class Progress:
    """How far each informed robot has got, from its samples (at every checkpoint step); a malformed or foreign
    sample is counted in `drops` and dropped."""

    def __init__(self, session: zenoh.Session, keys, ids: list[int], floor: int, drops: Drops):
        self.drops = drops
        self.cond = threading.Condition()
        self.step = {i: floor for i in ids}
        self.subs = [
            session.declare_subscriber(keys.robot_sample(i), self._make(i))
            for i in ids
        ]

    def _make(self, robot_id: int):
        def on(sample: zenoh.Sample) -> None:
            m = decoded(msg.Sample.decode, sample.payload.to_bytes(), self.drops)
            if m is None:
                return
            if m.robot_id != robot_id:
                self.drops()  # another robot's sample on this robot's key
                return
            with self.cond:
                if m.step > self.step[robot_id]:
                    self.step[robot_id] = m.step
                    self.cond.notify_all()

        return on

    def slowest(self) -> int:
        return min(self.step.values())


class ReferenceProcess(Role):
    serves = True  # robots that re-run steps (after a restart) fetch them again until the end

    def __init__(self, ctx: Context):
        self.session, self.keys, self.scn, self.presence = ctx.session, ctx.keys, ctx.scn, ctx.presence
        self.give_up_s = ctx.give_up_s  # how long it waits on the robots (Context.give_up_s)
        scn = self.scn
        self.table = reference_table(scn.reference, scn.dt, scn.steps)
        self.z20 = z20_series(self.table, scn.gains.k3)
        self.resume = ctx.resume
        self.pub = ctx.session.declare_publisher(self.keys.reference_state,
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
        self.queryable = ctx.session.declare_queryable(self.keys.reference_state, self._on_query)
        informed = [r.id for r in scn.robots if r.informed > 0]
        self.drops = ctx.drops
        self.progress = Progress(ctx.session, self.keys, informed, ctx.resume.step if ctx.resume.started else -1,
                                 ctx.drops)

    def _batch(self, k0: int, k1: int) -> bytes:
        rows = self.table[k0:k1]
        return msg.ReferenceBatch.pack(k0, rows[:, [X0, Y0, THETA0]].tolist(), rows[:, [V0, OMEGA0]].tolist(),
                                       self.z20[k0:k1].tolist())

    def _on_query(self, query: zenoh.Query) -> None:
        with query:
            rng = step_range(query.parameters)
            if rng is None or rng[0] >= self.scn.steps:
                self.drops()
                query.reply_err(f"expected ?from=<step>;to=<step> within the run's {self.scn.steps} steps")
                return
            lo = rng[0]
            hi = min(rng[1], self.scn.steps, lo + REFERENCE_MAX_REPLY_STEPS)
            query.reply(self.keys.reference_state, self._batch(lo, hi))

    def _go_on_or_end(self) -> None:
        """A reference cut off from every router for --step-timeout (or left without a launcher for its grace)
        ends: a resumed launcher starts another one after that long (agents.launcher.adopted), never two at once."""
        if self.presence.launcher_gone():
            raise RunAborted("no router or launcher for too long (--step-timeout, --launcher-grace): ending, so that "
                             "another reference may lead the run")

    def run(self, start: Start) -> None:
        scn = self.scn
        if start.mode == "lockstep":
            # stay up to `window` steps ahead of the slowest informed robot, whose progress shows in its samples;
            # a restarted reference carries on from the step every robot has checkpointed
            first = (self.resume.step // REFERENCE_BATCH_STEPS) * REFERENCE_BATCH_STEPS if self.resume.started else 0
            window = 4 * REFERENCE_BATCH_STEPS + 2 * scn.record_every
            progress = self.progress
            for k0 in range(first, scn.steps, REFERENCE_BATCH_STEPS):
                deadline = time.monotonic() + self.give_up_s
                while True:
                    with progress.cond:
                        if k0 + REFERENCE_BATCH_STEPS <= progress.slowest() + window:
                            break
                        if time.monotonic() > deadline:
                            raise RunAborted(f"the informed robots did not get past step {progress.slowest()}")
                        progress.cond.wait(STEP_POLL_S)
                    deadline += self.presence.hold()  # no launcher: the robots hold, and so does this wait
                    self._go_on_or_end()
                self.pub.put(self._batch(k0, min(k0 + REFERENCE_BATCH_STEPS, scn.steps)))
        else:
            # the reference is a planned trajectory: paced by the wall clock, publish each batch of
            # REFERENCE_BATCH_STEPS steps REFERENCE_PREVIEW_S ahead of time, so an informed robot has q0 of its
            # step when it gets there even if this process is held up for a while; a restarted reference starts
            # from the current step
            ahead = max(REFERENCE_BATCH_STEPS, int(round(REFERENCE_PREVIEW_S / scn.dt)))
            now_step = int((time.time() - start.wall_s) / scn.dt) if self.resume.started else 0
            first = (max(0, now_step) // REFERENCE_BATCH_STEPS) * REFERENCE_BATCH_STEPS
            for k0 in range(first, scn.steps, REFERENCE_BATCH_STEPS):
                lag = start.wall_s + (k0 - ahead) * scn.dt - time.time()
                if lag > 0:
                    time.sleep(lag)
                self._go_on_or_end()
                self.pub.put(self._batch(k0, min(k0 + REFERENCE_BATCH_STEPS, scn.steps)))


def run_reference(*, endpoint: str, namespace: str, step_timeout_s: float, zenoh_config: str | None = None,
                  launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    run_role(ReferenceProcess, process=REFERENCE, endpoint=endpoint, namespace=namespace,
             step_timeout_s=step_timeout_s, zenoh_config=zenoh_config, launcher_grace_s=launcher_grace_s)
