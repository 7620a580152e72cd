"""The network model (swarm.network) as one robot process runs it, on Python floats: its trigger as a sender, and
what it holds of each neighbour as a receiver, decided from the messages it took and the seed alone. The same
numbers as the simulator's `LinkState` column for column (tests/test_network_one.py drives one per robot against
`swarm simulate`, bit for bit), so a lockstep run reproduces the modelled network exactly.

A step k of an active robot: `record_own(k, zhat1)`; `send(k, exchanged)` (with the trigger: whether it sends, a
flag its message carries); then, with the step-k messages of its current neighbours (each value with its sender's
flag), `take(k, ids, weights, messages, zhat1)` gives what `law_step_one` sums: one value per neighbour, with its
weight, 0 for one unheard. `snapshot()` is everything it holds as a flat list of floats, carried in the robot's
checkpoint samples; `restore` takes it back in a restarted robot. The Gilbert-Elliott chains need no snapshot:
each link's chain is a pure function of its draws, replayed from step 0 as far as asked.
"""

from __future__ import annotations

from swarm.law import N_EXCHANGED, ZHAT1, initial_state
from swarm.network import BURST_STREAM, LOSS_STREAM, NEVER, Network, draws

CHAIN_BLOCK = 4096  # steps of a link's burst draws computed at once


class Chain:
    """One link's Gilbert-Elliott state after each step's draw, replayed in blocks (`bad(s)`: after step s's)."""

    def __init__(self, net: Network, sender: int, receiver: int):
        self.net, self.sender, self.receiver = net, sender, receiver
        self.states: list[bool] = []

    def bad(self, s: int) -> bool:
        b = self.net.bursts
        while len(self.states) <= s:
            lo = len(self.states)
            u = draws(self.net.seed, BURST_STREAM, self.sender, self.receiver,
                      list(range(lo, lo + CHAIN_BLOCK))).tolist()
            state = self.states[-1] if self.states else False
            for x in u:
                state = x >= b.leave if state else x < b.enter
                self.states.append(state)
        return self.states[s]


class RobotNetwork:
    """Robot `me`'s end of the modelled network. `initial`: each sender's exchanged values at step 0 (the
    scenario's, known to all), held on the links in use at step 0, as the simulator holds them."""

    def __init__(self, net: Network, me: int, initial: dict[int, list[float]], own_initial: list[float]):
        self.net, self.me = net, me
        self.delay = {i: net.delay_of(i, me) for i in initial}
        self.chains = {i: Chain(net, i, me) for i in initial} if net.bursts is not None else {}
        trig = net.trigger
        self.threshold = -float("inf") if trig is None else trig.threshold
        self.silence = 0 if trig is None else trig.max_silence_steps
        self.triggered = trig is not None
        self.last_sent, self.last_step = list(own_initial[:N_EXCHANGED]), 0
        self.own: dict[int, float] = {}  # own zhat1 of the last max_delay + 1 steps
        # sender -> (step, values, own zhat1 then); step 0's are the initial values, kept on the links in use then
        self.held: dict[int, tuple[int, list[float], float]] = {i: (0, list(v[:N_EXCHANGED]), own_initial[ZHAT1])
                                                                for i, v in initial.items()}
        self.flight: dict[int, dict[int, tuple[list[float], bool]]] = {}  # sender -> step -> (values, sent)
        self.sent = self.suppressed = self.received = self.missed = 0

    @classmethod
    def for_robot(cls, scn, robot_id: int) -> RobotNetwork:
        """Robot `robot_id`'s end of scenario `scn`'s network: its senders every robot it shares an edge with in
        any of the scenario's graphs, with their initial values."""
        initial = initial_state(*scn.initial_poses, scn.gains)
        col = {rid: initial[:, j].tolist() for j, rid in enumerate(scn.robot_ids)}
        senders = {a if b == robot_id else b for g in scn.topology.graphs for a, b, _ in g.edges
                   if robot_id in (a, b)}
        return cls(scn.network, robot_id, {i: col[i][:N_EXCHANGED] for i in sorted(senders)}, col[robot_id])

    def _link(self, i: int) -> None:
        """A sender no graph of the scenario names (a repair edge after a loss): its delay and chain, once."""
        if i not in self.delay:
            self.delay[i] = self.net.delay_of(i, self.me)
            if self.net.bursts is not None:
                self.chains[i] = Chain(self.net, i, self.me)

    def record_own(self, k: int, zhat1: float) -> None:
        self.own[k] = zhat1
        self.own.pop(k - self.net.max_delay - 1, None)

    def send(self, k: int, exchanged) -> bool:
        """Whether the robot sends at step k (always without the trigger)."""
        moved = max(abs(a - b) for a, b in zip(exchanged[:N_EXCHANGED], self.last_sent)) > self.threshold
        go = moved or k - self.last_step >= self.silence or k == 0
        if go:
            self.last_sent, self.last_step = list(exchanged[:N_EXCHANGED]), k
            self.sent += 1
        else:
            self.suppressed += 1
        return go

    def take(self, k: int, ids: list[int], weights: list[float], messages: list[tuple[list[float], bool]],
             zhat1: float) -> tuple[list[list[float]], list[float]]:
        """Step k's deliveries from the step-k `messages` of neighbours `ids` ((values, sent) each), and what the
        law sums: (values per neighbour, weights), as `LinkState.sums` reads them."""
        current = set(ids)
        for i in [i for i in self.held if i not in current]:
            del self.held[i]  # its edge left the graph: the link holds nothing
        for i, (q, sent) in zip(ids, messages):
            self._link(i)
            self.flight.setdefault(i, {})[k] = (q[:N_EXCHANGED], sent)  # a message may carry more (zhat3, ...)
        for i in ids:
            self._deliver(k, i)
        for i, kept in self.flight.items():  # what can no longer be delivered goes
            for s in [s for s in kept if s <= k - self.delay[i]]:
                del kept[s]
        values, used = [], []
        for i, w in zip(ids, weights):
            step, q, then = self.held.get(i, (NEVER, None, 0.0))
            if k - step > self.net.max_age_steps:
                values.append([0.0] * N_EXCHANGED)
                used.append(0.0)
                continue
            if step < k:
                q = list(q)
                q[ZHAT1] += zhat1 - then
            values.append(q)
            used.append(w)
        return values, used

    def _deliver(self, k: int, i: int) -> None:
        s = k - self.delay[i]
        m = self.flight[i].get(s) if s >= 0 else None
        if m is None or not m[1]:
            return  # nothing sent then (its trigger held it back, or the edge was not in the graph)
        loss = self.net.loss
        if i in self.chains and self.chains[i].bad(s):
            loss = self.net.bursts.loss
        if draws(self.net.seed, LOSS_STREAM, i, self.me, s) < loss:
            self.missed += 1
            return
        self.held[i] = (s, m[0], self.own[s])
        self.received += 1

    def figures(self) -> dict:
        """metrics.json's `network` entry of this robot."""
        return {"sent": self.sent, "suppressed": self.suppressed, "received": self.received, "missed": self.missed}

    # ---- a checkpoint: everything held, as floats ---------------------------------------------------------------
    def snapshot(self) -> list[float]:
        """[sent, suppressed, received, missed, last_step, *last_sent, n_own, (step, zhat1) * n_own, n_held,
        (sender, step, *values, then) * n_held, n_flight, (sender, step, *values, sent) * n_flight]."""
        out = [self.sent, self.suppressed, self.received, self.missed, self.last_step, *self.last_sent,
               len(self.own)]
        for s, z in self.own.items():
            out += [s, z]
        out.append(len(self.held))
        for i, (s, q, then) in self.held.items():
            out += [i, s, *q, then]
        flying = [(i, s, m) for i, kept in self.flight.items() for s, m in kept.items()]
        out.append(len(flying))
        for i, s, (q, sent) in flying:
            out += [i, s, *q, 1.0 if sent else 0.0]
        return [float(x) for x in out]

    def restore(self, flat: list[float]) -> None:
        """Take back what `snapshot` gave (a restarted robot, from its checkpoint)."""
        it = iter(flat)

        def ints(n: int) -> list[int]:
            return [int(next(it)) for _ in range(n)]

        def floats(n: int) -> list[float]:
            return [next(it) for _ in range(n)]

        self.sent, self.suppressed, self.received, self.missed, self.last_step = ints(5)
        self.last_sent = floats(N_EXCHANGED)
        self.own = {}
        for _ in range(int(next(it))):
            s = int(next(it))
            self.own[s] = next(it)
        self.held = {}
        for _ in range(int(next(it))):
            i, s = ints(2)
            self._link(i)
            self.held[i] = (s, floats(N_EXCHANGED), next(it))
        self.flight = {}
        for _ in range(int(next(it))):
            i, s = ints(2)
            q = floats(N_EXCHANGED)
            self._link(i)
            self.flight.setdefault(i, {})[s] = (q, next(it) != 0.0)
