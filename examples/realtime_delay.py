"""What staleness does to a range-limited run: `range-limited` in-process with every robot seeing the others' state
`d` steps old, as a realtime run's robots see each other's newest messages (docs/communication.md, 'Realtime').

    python examples/realtime_delay.py [--delays 0,1,2,3,5] [--seeds 0] [--duration 90] [--scenario range-limited]
                                      [--parts sums,points,links]

Each robot decides its edges from its own pose and the others' d-step-old ones (`swarm.communication.linked`, its
own hysteresis state), uses an edge only while the other end decided it at the step before too (the realtime
rule), sums the others' d-step-old estimates over the edges it uses, and with maintain keeps the barrier on their
d-step-old look-ahead points; `--parts` delays only some of the three (the others see the step's own state).
d = 0 is `swarm simulate`'s run to the bit's neighbourhood (the same rule; the sums
are added in another order). Seeds > 0 add starts perturbed by 1 cm and 0.05 rad.
"""

import argparse

import numpy as np

import swarm
from swarm.communication import formation_linked, linked
from swarm.law import N_EXCHANGED, THETA, X, Y, initial_state, law_step_sums
from swarm.metrics import error_series
from swarm.reference import OMEGA0, THETA0, reference_table, z20_series
from swarm.safety import Sensed, lookahead_points, sensed_arrays

SETTLED_M = 0.05  # the formation error a run settles within (the summary's tolerance)


PARTS = ("sums", "points", "links")


def delayed_run(scn, delay: int, start, parts=PARTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, formation error) at each record step of `scn` from the poses `start`, the others seen `delay` old in
    the `parts` named."""
    table = reference_table(scn.reference, scn.dt, scn.steps)
    z20 = z20_series(table, scn.gains.k3)
    px, py = scn.offsets
    comm, m = scn.communication, len(scn.robots)
    state = initial_state(*start, scn.gains)
    seen = [state] * (delay + 1)  # seen[0]: the state `delay` steps ago
    was = np.zeros((m, m), dtype=bool)
    keep = formation_linked(px[:, None] - px[None, :], py[:, None] - py[None, :], comm)
    out = []
    for k in range(scn.steps):
        old = {part: seen[0] if part in parts else state for part in PARTS}
        dx, dy = state[X][:, None] - old["links"][X][None, :], state[Y][:, None] - old["links"][Y][None, :]
        now = linked(dx * dx + dy * dy, was, comm) & ~np.eye(m, dtype=bool)
        used = now & was.T if delay and "links" in parts else now  # the other end decided it at the step before
        was = now
        sums = (old["sums"][:N_EXCHANGED][:, None, :] * used[None]).sum(axis=2) * comm.weight
        p = old["points"]
        lx, ly = lookahead_points(p[X], p[Y], np.cos(p[THETA]), np.sin(p[THETA]), scn.filter.lookahead)
        kept = sensed_arrays(m, *np.nonzero(used & keep), lx, ly) if comm.maintain else None
        sensed = Sensed(px=np.zeros((m, 0)), py=np.zeros((m, 0)), valid=np.zeros((m, 0), dtype=bool),
                        kx=kept.px, ky=kept.py, kvalid=kept.valid) if kept is not None else None
        state, _, _ = law_step_sums(state, sums, used.sum(axis=1) * comm.weight, scn.informed, table[k, THETA0],
                                    table[k, OMEGA0], z20[k], px, py, scn.gains, scn.dt, scn.limits, None,
                                    scn.filter if kept is not None else None, sensed)
        seen = seen[1:] + [state]
        if (k + 1) % scn.record_every == 0:
            e = error_series(state[X][None], state[Y][None], state[THETA][None], table[k + 1:k + 2, :3], px, py)
            out.append(((k + 1) * scn.dt, float(e["formation"][0])))
    t, f = np.array(out).T
    return t, f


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
    parser.add_argument("--delays", default="0,1,2,3,5", help="steps, comma-separated")
    parser.add_argument("--seeds", type=int, default=0, help="perturbed starts besides the scenario's own")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--parts", default=",".join(PARTS), help="what is seen old: of " + ", ".join(PARTS))
    args = parser.parse_args()
    delays = [d for d in args.delays.split(",") if d.isdigit()]
    if len(delays) != len(args.delays.split(",")):
        raise SystemExit(f"--delays: {args.delays!r} is not a list of steps (integers >= 0, comma-separated)")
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
    marks = [round(scn.duration * q, 1) for q in (0.5, 2 / 3, 1.0)]
    print(f"{'delay':>5} {'start':>7} " + " ".join(f"{'at %g s' % s:>9}" for s in marks) + f" {'settles':>9}")
    for delay in map(int, delays):
        for n, start in enumerate(starts):
            t, f = delayed_run(scn, delay, start, parts)
            at = [f[np.argmin(np.abs(t - s))] for s in marks]
            s = settled_at(t, f)
            print(f"{delay:>5} {'own' if n == 0 else 'seed %d' % (n - 1):>7} " + " ".join(f"{v:9.3f}" for v in at)
                  + f" {'never' if s is None else '%.1f s' % s:>9}", flush=True)


if __name__ == "__main__":
    main()
