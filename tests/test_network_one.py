"""The network model as one robot runs it (`swarm.network_one.RobotNetwork`), robot by robot on Python floats
with `law_step_one`, against `swarm simulate`: the same trajectory bit for bit (delay per edge, loss, bursts, the
trigger, a switching graph), also when a robot's end of the network is snapshotted and restored mid-run, as a
restarted robot's is from its checkpoint. No process, no network: what the lockstep robots compute."""

import numpy as np
import pytest

import swarm
from swarm.law import N_EXCHANGED, THETA, ZHAT1, X, Y, initial_state, law_step_one
from swarm.network_one import RobotNetwork
from swarm.reference import OMEGA0, THETA0, reference_table, z20_series
from swarm.simulator import simulate

NETWORKS = {
    "delay per edge": {"delay_steps": {"default": 2, "edges": [[2, 3, 7]]}},
    "loss": {"loss": 0.3, "seed": 4},
    "bursts": {"loss": 0.02, "seed": 9, "bursts": {"enter": 0.05, "leave": 0.3}},
    "trigger": {"trigger": {"threshold": 0.02, "max_silence_steps": 60}},
    "all": {"delay_steps": 3, "loss": 0.2, "seed": 1, "bursts": {"enter": 0.02, "leave": 0.5, "loss": 0.8},
            "trigger": {"threshold": 0.01, "max_silence_steps": 40}, "max_age_steps": 120},
}


def robot_by_robot(scn, restore_at: int | None = None):
    """The run as the robot processes compute it, each robot's network its own; the sampled poses (3, n, m) and
    the network figures. `restore_at`: there, every robot's network is rebuilt from its snapshot."""
    m, ids = len(scn.robots), scn.robot_ids
    table = reference_table(scn.reference, scn.dt, scn.steps)
    z20 = z20_series(table, scn.gains.k3)
    state = initial_state(*scn.initial_poses, scn.gains)
    cols = [state[:, j].tolist() for j in range(m)]
    nets = [RobotNetwork.for_robot(scn, rid) for rid in ids]
    record = set(scn.record_steps().tolist())
    poses = []
    epochs = scn.epochs()
    _, switch_at, name, active = next(epochs)
    for k in range(scn.steps):
        if k == switch_at:
            _, switch_at, name, active = next(epochs)
        if k == restore_at:
            fresh = [RobotNetwork.for_robot(scn, rid) for rid in ids]
            for net, new in zip(nets, fresh):
                new.restore(net.snapshot())
            nets = fresh
        if k in record:
            poses.append([[c[X] for c in cols], [c[Y] for c in cols], [c[THETA] for c in cols]])
        nb = scn.neighbourhood_for(name, active)
        flags = []
        for j in range(m):
            nets[j].record_own(k, cols[j][ZHAT1])
            flags.append(nets[j].send(k, cols[j][:N_EXCHANGED]))
        nxt = []
        for j in range(m):
            src, w = nb.row(j)
            # as a robot's inbox holds a message: the exchanged rows, zhat3 and its trigger flag
            messages = [(cols[i][:N_EXCHANGED + 1] + [float(flags[i])], flags[i]) for i in src.tolist()]
            values, weights = nets[j].take(k, [ids[i] for i in src.tolist()], w.tolist(), messages, cols[j][ZHAT1])
            informed = float(scn.informed[j])
            ref = (table[k, THETA0], table[k, OMEGA0], z20[k]) if informed > 0 else (0.0, 0.0, 0.0)
            one, _, _ = law_step_one(cols[j], values, weights, informed, *ref, float(scn.offsets[0, j]),
                                     float(scn.offsets[1, j]), scn.gains, scn.dt, scn.limits)
            nxt.append(one)
        cols = nxt
    poses.append([[c[X] for c in cols], [c[Y] for c in cols], [c[THETA] for c in cols]])
    return np.array(poses).transpose(1, 0, 2), {str(rid): net.figures() for rid, net in zip(ids, nets)}


@pytest.mark.parametrize("which", list(NETWORKS))
def test_each_robot_alone_reproduces_the_simulated_network_bit_for_bit(which):
    scn = swarm.scenario("paper-switching").replace("network", NETWORKS[which]).with_duration(1.6)
    traj, _ = simulate(scn)
    poses, figures = robot_by_robot(scn, restore_at=777)
    assert np.array_equal(poses, np.stack([traj.x, traj.y, traj.theta]))
    assert figures == traj.network
    if which in ("loss", "bursts"):
        assert sum(f["missed"] for f in figures.values()) > 100
    if which == "trigger":
        assert sum(f["suppressed"] for f in figures.values()) > sum(f["sent"] for f in figures.values())


def test_a_neighbour_gained_at_a_switch_is_unheard_until_its_first_message_since_arrives():
    """The edge 2-3 enters robot 3's graph at a switch; with 7 steps of delay on it, robot 3 reads nothing from
    robot 2 for 7 steps (the link holds nothing: its edge was out of the graph), then robot 2's message of the
    switch step."""
    net = swarm.scenario("paper-fixed").replace("network", {"delay_steps": 7}).network
    r = RobotNetwork(net, 3, {2: [9.0] * N_EXCHANGED, 4: [0.0] * N_EXCHANGED}, [0.0] * 9)
    heard = []
    for k in range(20):
        r.record_own(k, 0.0)
        ids = [4] if k < 5 else [4, 2]  # robot 2 joins robot 3's neighbours at step 5
        messages = [([float(k)] * N_EXCHANGED, True) for _ in ids]
        values, weights = r.take(k, ids, [1.0] * len(ids), messages, 0.0)
        heard.append((values[-1][0], weights[-1]) if k >= 5 else None)
    assert heard[5:12] == [(0.0, 0.0)] * 7  # unheard: it leaves the sums and the degree
    assert heard[12] == (5.0, 1.0) and heard[19] == (12.0, 1.0)
