"""`swarm reference`: system 0, eq. (2), publishing q0(t_k), v0, omega0 (and z20) step by step for the informed
robots. It uses the simulator's own reference table, so both see the very same numbers.

lockstep: publishes batches of BATCH steps, a few batches ahead of the slowest informed robot (it follows their
samples), so robots never wait on it and nothing floods. realtime: paced by the wall clock, publishes each batch
PREVIEW_S ahead of time (a preview of the planned trajectory).
"""

from __future__ import annotations

import threading
import time

import zenoh

from agents.common import Presence, RunAborted, fetch_scenario
from swarm import messages as msg
from swarm.keys import Keys
from swarm.reference import OMEGA0, THETA0, V0, X0, Y0, reference_table, z20_series

BATCH = 50  # steps per message
PREVIEW_S = 0.5  # realtime: how long ahead of time each batch goes out


class Progress:
    """How far each informed robot has got, from its samples (one every record_interval)."""

    def __init__(self, session: zenoh.Session, keys: Keys, ids: list[int]):
        self.cond = threading.Condition()
        self.step = {i: -1 for i in ids}
        self.subs = [
            session.declare_subscriber(keys.robot_sample(i), zenoh.handlers.Callback(self._make(i), indirect=False))
            for i in ids
        ]

    def _make(self, robot_id: int):
        def on(sample: zenoh.Sample) -> None:
            try:
                m = msg.decode_sample(sample.payload.to_bytes())
            except msg.MessageError:
                return
            if m.robot_id != robot_id:
                return
            with self.cond:
                if m.step > self.step[robot_id]:
                    self.step[robot_id] = m.step
                    self.cond.notify_all()

        return on

    def slowest(self) -> int:
        return min(self.step.values())


def run_reference(*, endpoint: str, namespace: str, join_timeout_s: float = 60.0,
                  step_timeout_s: float = 10.0) -> None:
    from swarm.transport import open_client

    keys = Keys(namespace)
    with open_client(endpoint) as session:
        presence = Presence(session, keys)
        scn = fetch_scenario(session, keys, presence, join_timeout_s)
        table = reference_table(scn.reference, scn.dt, scn.steps)
        z20 = z20_series(table, scn.gains.k3)
        pub = session.declare_publisher(keys.reference_state, congestion_control=zenoh.CongestionControl.BLOCK)
        informed = [r.id for r in scn.robots if r.informed > 0]
        progress = Progress(session, keys, informed)

        def publish(k0: int, k1: int) -> None:
            rows = table[k0:k1]
            pub.put(msg.encode_reference(k0, rows[:, [X0, Y0, THETA0]].tolist(), rows[:, [V0, OMEGA0]].tolist(),
                                         z20[k0:k1].tolist()))

        token = session.liveliness().declare_token(keys.alive("reference"))
        start, mode = presence.start(join_timeout_s)
        if mode == "lockstep":
            # stay up to `window` steps ahead of the slowest informed robot, whose progress shows in its samples
            window = 4 * BATCH + 2 * scn.record_every
            for k0 in range(0, scn.steps, BATCH):
                deadline = time.monotonic() + step_timeout_s
                with progress.cond:
                    while k0 + BATCH > progress.slowest() + window:
                        if time.monotonic() > deadline or presence.launcher_gone():
                            raise RunAborted(f"the informed robots did not get past step {progress.slowest()}")
                        progress.cond.wait(0.2)
                publish(k0, min(k0 + BATCH, scn.steps))
        else:
            # the reference is a planned trajectory: paced by the wall clock, publish each batch of BATCH steps
            # PREVIEW_S ahead of time, so an informed robot has q0 of its step when it gets there even if this
            # process is held up for a while
            time.sleep(max(0.0, start - time.time()))
            wall0 = time.time()
            ahead = max(BATCH, int(round(PREVIEW_S / scn.dt)))
            for k0 in range(0, scn.steps, BATCH):
                lag = wall0 + (k0 - ahead) * scn.dt - time.time()
                if lag > 0:
                    time.sleep(lag)
                publish(k0, min(k0 + BATCH, scn.steps))
        try:
            presence.wait_for(lambda alive: keys.alive("done") in alive or presence.launcher_gone(), 600.0,
                              "the launcher's done signal")
        finally:
            token.undeclare()
