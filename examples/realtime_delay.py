"""What staleness does to a range-limited run: `range-limited` in-process with every robot seeing the others' state
as old as a realtime run's robots may see it (docs/communication.md, 'Realtime').

    python examples/realtime_delay.py [--delays 0,1,2] [--wake-seeds 4] [--seeds 0] [--duration 90]
                                      [--scenario range-limited] [--parts sums,points,links]

Two models of staleness. `--delays D`: every robot sees every other D steps old. `--wake-seeds N`: the pattern of
a realtime run whose robots take the others' newest at once (`swarm run --receive-window 0`), N runs: each step
the robots wake in a random order (seeded), each publishes its state and then reads the others' newest, so it
sees those that woke before it at this step and the others one step old. Either
way each robot decides its edges from its own pose and the others' as seen (`swarm.communication.linked`, its own
hysteresis state), uses an edge only while the other end decided it at the step before too (the realtime rule),
sums the others' estimates as seen over the edges it uses, and with maintain keeps the barrier on their look-ahead
points as seen; `--parts` makes only some of the three stale (the others see the step's own state). D = 0 is
`swarm simulate`'s run to the bit's neighbourhood (the same rules; the sums are added in another order). Seeds > 0
add starts perturbed by 1 cm and 0.05 rad.
"""

import argparse

import numpy as np

import swarm
from swarm.communication import formation_linked, linked
from swarm.law import N_EXCHANGED, THETA, X, Y, initial_state, law_step_sums
from swarm.metrics import error_series
from swarm.reference import OMEGA0, THETA0, reference_table, z20_series
from swarm.safety import Sensed, sensed_arrays

SETTLED_M = 0.05  # the formation error a run settles within (the summary's tolerance)
PARTS = ("sums", "points", "links")


def uniform(delay: int):
    """Staleness: every other robot `delay` steps old."""
    return delay, lambda m: np.full((m, m), delay)


def wake_order(seed: int):
    """Staleness: a random wake order each step; a robot sees those that woke before it fresh, the rest one step
    old ([i, j]: robot i's view of robot j)."""
    rng = np.random.default_rng(seed)

    def ages(m):
        order = rng.permutation(m)
        return (order[None, :] > order[:, None]).astype(np.int64)
    return 1, ages


def delayed_run(scn, staleness, start, parts=PARTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, formation error) at each record step of `scn` from the poses `start`, the others seen as `staleness`
    (uniform or wake_order) makes them, in the `parts` named."""
    table = reference_table(scn.reference, scn.dt, scn.steps)
    z20 = z20_series(table, scn.gains.k3)
    px, py = scn.offsets
    comm, m = scn.communication, len(scn.robots)
    depth, ages = staleness
    state = initial_state(*start, scn.gains)
    history = [state] * (depth + 1)  # history[-1]: the step's own
    was = np.zeros((m, m), dtype=bool)
    keep = formation_linked(px[:, None] - px[None, :], py[:, None] - py[None, :], comm)
    column = np.arange(m)[None, :]
    out = []
    for k in range(scn.steps):
        stacked = np.stack(history)
        old = np.moveaxis(stacked[depth - ages(m), :, column], 2, 0)  # (rows, i, j): robot j as robot i sees it
        own = np.broadcast_to(state[:, None, :], old.shape)
        seen = {part: old if part in parts else own for part in PARTS}
        dx, dy = state[X][:, None] - seen["links"][X], state[Y][:, None] - seen["links"][Y]
        now = linked(dx * dx + dy * dy, was, comm) & ~np.eye(m, dtype=bool)
        used = now & was.T if depth and "links" in parts else now  # the other end decided it at the step before
        was = now
        sums = (seen["sums"][:N_EXCHANGED] * used[None]).sum(axis=2) * comm.weight
        sensed = _kept(scn, seen["points"], used & keep) if comm.maintain else None
        state, _, _ = law_step_sums(state, sums, used.sum(axis=1) * comm.weight, scn.informed, table[k, THETA0],
                                    table[k, OMEGA0], z20[k], px, py, scn.gains, scn.dt, scn.limits, None,
                                    scn.filter if sensed is not None else None, sensed)
        history = history[1:] + [state]
        if (k + 1) % scn.record_every == 0:
            e = error_series(state[X][None], state[Y][None], state[THETA][None], table[k + 1:k + 2, :3], px, py)
            out.append(((k + 1) * scn.dt, float(e["formation"][0])))
    t, f = np.array(out).T
    return t, f


def _kept(scn, seen, kept: np.ndarray) -> Sensed:
    """What the filter senses: for each robot i, the look-ahead points of the robots j of its kept edges as i sees
    them, in ascending order, padded (`sensed_arrays` over the pairs' own points)."""
    m = len(kept)
    ell = scn.filter.lookahead
    lx, ly = seen[X] + ell * np.cos(seen[THETA]), seen[Y] + ell * np.sin(seen[THETA])
    i, j = np.nonzero(kept)
    sensed = Sensed.empty(m)
    sensed.keep_points(sensed_arrays(m, i, np.arange(len(i)), lx[i, j], ly[i, j]))
    return sensed


def settled_at(t: np.ndarray, f: np.ndarray) -> float | None:
    """The first time from which the formation error stays within SETTLED_M, if it does."""
    outside = np.flatnonzero(f >= SETTLED_M)
    if not len(outside):
        return float(t[0])
    return None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="range-limited", help="a built-in name or a TOML file with "
                        "[communication]")
    parser.add_argument("--delays", default="0,1,2", help="uniform staleness, steps, comma-separated ('' none)")
    parser.add_argument("--wake-seeds", type=int, default=4, help="runs with a random wake order each step")
    parser.add_argument("--seeds", type=int, default=0, help="perturbed starts besides the scenario's own")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--parts", default=",".join(PARTS), help="what is seen old: of " + ", ".join(PARTS))
    args = parser.parse_args()
    delays = [d for d in args.delays.split(",") if d]
    if not all(d.isdigit() for d in delays):
        raise SystemExit(f"--delays: {args.delays!r} is not a list of steps (integers >= 0, comma-separated)")
    if args.wake_seeds < 0:
        raise SystemExit(f"--wake-seeds: {args.wake_seeds} is not a number of runs (an integer >= 0)")
    parts = tuple(args.parts.split(","))
    if not set(parts) <= set(PARTS):
        raise SystemExit(f"--parts: {args.parts!r} is not a list of {', '.join(PARTS)}")
    scn = swarm.scenario(args.scenario)
    scn = scn if args.duration is None else scn.with_duration(args.duration)
    if scn.communication is None:
        raise SystemExit(f"--scenario: {args.scenario!r} has no [communication]; give one with a range")
    starts = [np.array(scn.initial_poses, dtype=np.float64)]
    for seed in range(args.seeds):
        noise = np.random.default_rng(seed).normal(size=starts[0].shape) * np.array([[0.01], [0.01], [0.05]])
        starts.append(starts[0] + noise)
    models = [(f"delay {d}", uniform(int(d))) for d in delays]
    models += [(f"wake {w}", wake_order(w)) for w in range(args.wake_seeds)]
    marks = [round(scn.duration * q, 1) for q in (0.5, 2 / 3, 1.0)]
    print(f"{'staleness':>9} {'start':>7} " + " ".join(f"{'at %g s' % s:>9}" for s in marks) + f" {'settles':>9}")
    for name, staleness in models:
        for n, start in enumerate(starts):
            t, f = delayed_run(scn, staleness, start, parts)
            at = [f[np.argmin(np.abs(t - s))] for s in marks]
            s = settled_at(t, f)
            print(f"{name:>9} {'own' if n == 0 else 'seed %d' % (n - 1):>7} " + " ".join(f"{v:9.3f}" for v in at)
                  + f" {'never' if s is None else '%.1f s' % s:>9}", flush=True)


if __name__ == "__main__":
    main()
