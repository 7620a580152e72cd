"""The baseline of the speed benchmarks: a bare zenoh exchange with no control work, in lockstep or paced.

N processes, all clients of one router on loopback, on a chain graph (or the ring lattice of degree 4 that
`swarm scenario generate` makes: `--half-degree 2`); each step every process publishes a ~100-byte msgpack message
and waits for its neighbours' message of the same step. Run as a module for a quick figure:

    python -m swarm.benchmarks.exchange --processes 5 --steps 3000 [--delivery direct|thread|fifo|both|all]
    python -m swarm.benchmarks.exchange --rate 1000 --steps 4000 --delivery all          # paced at 1 kHz
    python -m swarm.benchmarks.exchange --rate 100 --steps 600 --processes 50 --half-degree 2

Lockstep (the default) steps as fast as the messages go: the baseline the speed targets were set against. Paced
(`--rate HZ`) ticks at a wall-clock rate from a start time all workers share, and waits for a neighbour's message
until 0.9 of a period after the tick (or after now, when the step is late), as a realtime robot does; it reports
the pace, the steps that went on without a neighbour's message and the p99 age of the data each step had. It is
the floor of a realtime swarm: a robot does everything it does, and the law, the samples and the reference besides.

How a message reaches the worker's Python (`--delivery`): `direct` (the lockstep baseline) runs the subscriber's
callback on zenoh's network thread (`Callback(..., indirect=False)`); `thread` is a plain callable, run on a Python
thread of the subscriber's own, as every swarm process subscribes; `fifo` runs no Python callback: the loop blocks in
`recv()` on each neighbour's zenoh channel. `fifo` is a lower bound, not a way a robot could receive: zenoh-python's
`recv()` has no timeout, so a late neighbour holds the step up (it never goes on without it) and nothing else can
wake the loop. `both` is direct and thread, `all` the three.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

import msgpack
import zenoh

from swarm.graph import ring_lattice
from swarm.wire.keys import Keys
from swarm.wire.transport import free_loopback_endpoint, open_client, open_router

DELIVERIES = ("direct", "thread", "fifo")
DELIVERY_SETS = {"both": ("direct", "thread"), "all": DELIVERIES}
AGE_BINS = 64  # paced: ages of neighbour data counted per step, the last bin holding all older
START_LEAD_S = 0.2  # paced: the first tick this long after the start is declared, so that every worker has it
RECEIVE_WINDOW = 0.9  # paced: a neighbour's message is waited for until 0.9 of a period after the tick (as robots)


def neighbours(me: int, n: int, half_degree: int) -> list[int]:
    """A chain (half_degree 0), or the ring lattice `swarm scenario generate` makes (half_degree 2: degree 4)."""
    if half_degree == 0:
        return [i for i in (me - 1, me + 1) if 0 <= i < n]
    return sorted({b if a == me else a for a, b in ring_lattice(n, half_degree).tolist() if me in (a, b)})


def worker(endpoint: str, namespace: str, me: int, n: int, steps: int, delivery: str = "direct", rate: float = 0.0,
           half_degree: int = 0) -> None:
    """One worker of the bare exchange: publish, wait for the neighbours, as a robot does with no law. Kept in one
    piece (over 60 lines): it is the baseline the robots are judged against, and its hot loop reads as one."""
    keys = Keys(namespace)
    nbrs = neighbours(me, n, half_degree)
    cond = threading.Condition()
    got: dict[int, set[int]] = {}
    newest = {i: -1 for i in nbrs}  # each neighbour's newest step heard
    waiting = [-1]  # paced: the step the loop waits for

    def on(sample: zenoh.Sample) -> None:
        m = msgpack.unpackb(sample.payload.to_bytes())
        with cond:
            have = got.setdefault(m["k"], set())
            have.add(m["id"])
            if not rate:  # lockstep wakes the loop on every message, as the baseline always did
                cond.notify_all()
                return
            # paced wakes it once per step, when the step's last message is in (as a robot's step loop is woken)
            newest[m["id"]] = max(newest[m["id"]], m["k"])
            if m["k"] == waiting[0] and len(have) == len(nbrs):
                cond.notify_all()

    with open_client(endpoint) as s:
        handler = {"direct": zenoh.handlers.Callback(on, indirect=False), "thread": on}.get(delivery)
        subs = [s.declare_subscriber(keys.robot_state(i), handler or zenoh.handlers.FifoChannel(64)) for i in nbrs]
        pub = s.declare_publisher(keys.robot_state(me), congestion_control=zenoh.CongestionControl.BLOCK)
        start = threading.Event()
        epoch: list[float] = []

        def on_start(smp: zenoh.Sample) -> None:
            epoch.append(int(str(smp.key_expr).rsplit("/", 1)[1]) / 1e6)
            start.set()

        go = s.liveliness().declare_subscriber(keys.alive("start") + "/*", on_start, history=True)
        token = s.liveliness().declare_token(keys.alive("robot", me))
        if not start.wait(60):
            raise SystemExit("no start signal")
        if rate:  # every worker's first tick at the same wall-clock time, as a swarm's robots share a start epoch
            time.sleep(max(0.0, epoch[0] - time.time()))
        t0, cpu0 = time.perf_counter(), time.process_time()
        body = {"v": 1, "t": "state", "id": me, "x": [0.1, 0.2, 0.3, 0.4], "p": [1.0, 2.0, 3.0]}
        period = 1.0 / rate if rate else 0.0
        held = 0
        ages = [0] * AGE_BINS
        for k in range(steps):
            if period:  # paced: sleep to the tick (lockstep's loop reads no clock, as it never did)
                tick = t0 + k * period
                wait = tick - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            body["k"] = k
            pub.put(msgpack.packb(body))
            if handler is None:  # fifo: block on each neighbour's channel until its step-k message
                for sub in subs:
                    while msgpack.unpackb(sub.recv().payload.to_bytes())["k"] < k:
                        pass
                ages[0] += len(nbrs)
                continue
            if not period:  # lockstep: the baseline's loop, as it always was
                with cond:
                    while not got.get(k, set()).issuperset(nbrs):
                        if not cond.wait(10):
                            raise SystemExit(f"worker {me}: stuck at step {k}")
                    got.pop(k, None)
                continue
            deadline = max(tick, time.perf_counter()) + RECEIVE_WINDOW * period
            with cond:
                waiting[0] = k
                while not got.get(k, set()).issuperset(nbrs):
                    left = deadline - time.perf_counter()
                    if left <= 0:
                        held += 1
                        break
                    cond.wait(left)
                for i in nbrs:
                    ages[min(k - newest[i], AGE_BINS - 1)] += 1
                for old in [j for j in got if j <= k]:  # a late message of a step gone by
                    del got[old]
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        s.put(keys.robot_report(me), msgpack.packb({"id": me, "elapsed": elapsed, "cpu": cpu, "held": held,
                                                     "ages": ages}))
        del subs, go, token


def bare_exchange(processes: int, steps: int, delivery: str = "direct") -> float:
    """Steps per second of the slowest process of a bare lockstep exchange."""
    return bare_exchange_stats(processes, steps, delivery)[0]


def bare_exchange_stats(processes: int, steps: int, delivery: str = "direct") -> tuple[float, float]:
    """(steps per second of the slowest process, CPU seconds per process-step: the workers' own, from their first
    step to their last, plus the router's over the same run, which is this process's)."""
    r = exchange_run(processes, steps, delivery)
    return r["steps_per_second"], r["cpu_per_step"]


def exchange_run(processes: int, steps: int, delivery: str = "direct", *, rate: float = 0.0,
                 half_degree: int = 0) -> dict:
    """One bare exchange, in lockstep (rate 0) or paced at `rate` steps per second of wall time. Returns
    steps_per_second (slowest process), cpu_per_step (as bare_exchange_stats), cores (the same CPU over the slowest
    process's time), router_cpu_per_step (the router's part of it), pace (rate given: its steps over rate times its
    time, 1 = kept the rate), held (steps that went on without a neighbour's step message, as a fraction of
    process-steps) and age_p99_s (rate given: p99 age of the neighbour data the steps had, in seconds)."""
    endpoint = free_loopback_endpoint()
    keys = Keys(f"bench-{processes}")
    reports: dict[int, dict] = {}
    alive: set[str] = set()
    cond = threading.Condition()

    def on_report(sample: zenoh.Sample) -> None:
        m = msgpack.unpackb(sample.payload.to_bytes())
        with cond:
            reports[m["id"]] = m
            cond.notify_all()

    def on_alive(sample: zenoh.Sample) -> None:
        with cond:
            alive.add(str(sample.key_expr))
            cond.notify_all()

    with open_router([endpoint]) as s:
        rep = s.declare_subscriber(keys.all_reports, on_report)
        liv = s.liveliness().declare_subscriber(keys.alive_robots, on_alive, history=True)
        procs = [
            subprocess.Popen([sys.executable, "-m", "swarm.benchmarks.exchange", "--worker", str(i), "--processes",
                              str(processes), "--steps", str(steps), "--connect", endpoint, "--namespace", keys.ns,
                              "--delivery", delivery, "--rate", repr(rate), "--half-degree", str(half_degree)])
            for i in range(processes)
        ]
        try:
            with cond:
                if not cond.wait_for(lambda: len(alive) == processes, 60 + processes):
                    raise RuntimeError("bare exchange: workers did not join")
            router_cpu = time.process_time()
            # the start's wall-clock time in its key (a token has no payload): paced workers tick from it
            token = s.liveliness().declare_token(keys.alive("start", int((time.time() + START_LEAD_S) * 1e6)))
            with cond:
                if not cond.wait_for(lambda: len(reports) == processes, 600):
                    raise RuntimeError("bare exchange: workers did not finish")
            router_cpu = time.process_time() - router_cpu
            del token
        finally:
            for p in procs:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        del rep, liv
    slowest = max(r["elapsed"] for r in reports.values())
    ages = [sum(col) for col in zip(*(r["ages"] for r in reports.values()))]
    cpu = sum(r["cpu"] for r in reports.values()) + router_cpu
    return {"steps_per_second": steps / slowest, "cpu_per_step": cpu / (processes * steps), "cores": cpu / slowest,
            "pace": steps / (rate * slowest) if rate else None,
            "held": sum(r["held"] for r in reports.values()) / (processes * steps),
            "router_cpu_per_step": router_cpu / (processes * steps),
            "age_p99_s": percentile_bin(ages, 0.99) / rate if rate else None}


def percentile_bin(counts: list[int], q: float) -> int:
    """The bin (here: an age in steps) below which a fraction q of the counts lie."""
    total, seen = sum(counts), 0
    for i, c in enumerate(counts):
        seen += c
        if seen >= q * total:
            return i
    return len(counts) - 1


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--processes", type=int, default=5)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--worker", type=int, default=None)
    p.add_argument("--connect", default="")
    p.add_argument("--namespace", default="bench")
    p.add_argument("--delivery", choices=[*DELIVERIES, *DELIVERY_SETS], default="direct")
    p.add_argument("--rate", type=float, default=0.0, help="steps per second of wall time (0: lockstep, as fast as "
                   "the exchange goes)")
    p.add_argument("--half-degree", type=int, default=0, help="0: a chain; 2: the ring lattice of degree 4 that "
                   "`swarm scenario generate` makes")
    a = p.parse_args(argv)
    if a.processes < 2:
        p.error(f"--processes: {a.processes} is too few: an exchange needs at least 2")
    if a.steps < 1:
        p.error(f"--steps: {a.steps} is not a positive number of steps")
    if not a.rate >= 0:
        p.error(f"--rate: {a.rate:g} is not a rate: give steps per second > 0, or 0 for lockstep")
    if not 0 <= a.half_degree <= (a.processes - 1) // 2:
        p.error(f"--half-degree: {a.half_degree} does not fit {a.processes} processes: give 0 (a chain) to "
                f"{(a.processes - 1) // 2}")
    if a.worker is not None:
        worker(a.connect, a.namespace, a.worker, a.processes, a.steps, a.delivery, a.rate, a.half_degree)
        return
    for delivery in DELIVERY_SETS.get(a.delivery, (a.delivery,)):
        r = exchange_run(a.processes, a.steps, delivery, rate=a.rate, half_degree=a.half_degree)
        line = (f"{a.processes} processes, {delivery} delivery: {r['steps_per_second']:,.0f} steps/s, "
                f"{r['cpu_per_step'] * 1e6:.0f} us of CPU per process-step (router included: "
                f"{r['router_cpu_per_step'] * 1e6:.0f}), {r['cores']:.2f} cores")
        if a.rate:
            line += (f", pace {r['pace']:.3f}, {r['held']:.1%} of steps without a neighbour's message, p99 age "
                     f"{r['age_p99_s'] * 1e3:.0f} ms")
        print(line, flush=True)


if __name__ == "__main__":
    main()
