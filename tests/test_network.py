"""The network as a model (`[network]`): parsed with one-line errors, the ideal network the law's bits, and delay,
loss, bursts and the trigger doing what they say, decided by the seed alone."""

import numpy as np
import pytest
from typer.testing import CliRunner

import swarm
from swarm.law import N_EXCHANGED, ZHAT1, Neighbourhood
from swarm.network import BURST_STREAM, LOSS_STREAM, Bursts, LinkState, Network, Trigger, draws
from swarm.scenarios import ScenarioError, parse_scenario_text, scenario_to_toml


def with_network(net: dict, name: str = "paper-fixed", duration: float | None = None):
    return swarm.scenario(name).replace("network", net).with_duration(duration)


def test_network_section_is_parsed_written_back_and_refused_in_one_line():
    scn = with_network({"delay_steps": 3, "loss": 0.1, "seed": 5, "bursts": {"enter": 0.01, "leave": 0.2},
                        "trigger": {"threshold": 0.05, "max_silence_steps": 40}})
    assert scn.network == Network(delay_steps=3, loss=0.1, seed=5, bursts=Bursts(0.01, 0.2, 1.0),
                                  trigger=Trigger(0.05, 40))
    assert parse_scenario_text(scenario_to_toml(scn)) == scn
    assert "[network]" not in scenario_to_toml(swarm.scenario("paper-fixed"))
    for net, message in [({"loss": 1.0}, "network.loss: must be in [0, 1), got 1.0"),
                         ({"loss": -0.1}, "network.loss: must be in [0, 1), got -0.1"),
                         ({"delay_steps": -1}, "network.delay_steps: must be a whole number >= 0, got -1"),
                         ({"delay_steps": 1.5}, "network.delay_steps: must be a whole number >= 0, got 1.5"),
                         ({"delay_steps": True}, "network.delay_steps: must be a whole number >= 0, got True"),
                         ({"trigger": {"threshold": -0.1}}, "network.trigger.threshold: must be >= 0, got -0.1"),
                         ({"trigger": {"max_silence_steps": 3}}, "network.trigger.threshold: missing"),
                         ({"bursts": {"enter": 0.1}}, "network.bursts.leave: missing (Gilbert-Elliott"),
                         ({"bursts": {"enter": 0.0, "leave": 0.5}}, "network.bursts.enter: must be in (0, 1]"),
                         ({"delay_steps": 10, "max_age_steps": 10}, "network.max_age_steps: 10 must be above "
                                                                    "the longest delay_steps = 10"),
                         ({"trigger": {"threshold": 0.1, "max_silence_steps": 999}, "delay_steps": 5},
                          "network.trigger.max_silence_steps: 999 + the longest delay_steps 5 must be at most"),
                         ({"delay_steps": {"edges": [[1, 4, 3]]}}, "network.delay_steps.edges[0]: robots 1 and 4 "
                                                                   "share no edge in any of the scenario's graphs"),
                         ({"delay_steps": {"edges": [[1, 2]]}}, "network.delay_steps.edges[0]: expected [ID, ID, "
                                                                "STEPS], got [1, 2]"),
                         ({"jitter": 1}, "network.jitter: unknown field (valid fields: delay_steps, loss, bursts")]:
        with pytest.raises(ScenarioError) as exc:
            with_network(net)
        assert str(exc.value).startswith(message) and "\n" not in str(exc.value), str(exc.value)


def test_the_ideal_network_gives_the_laws_bits():
    """A [network] of no delay, no loss and no trigger reads every message at its own step: the run of the
    scenario without [network], bit for bit (and every message counted as sent and received)."""
    plain = swarm.simulate("paper-switching", duration=4.0)
    modelled = swarm.simulate(with_network({"delay_steps": 0, "loss": 0.0}, "paper-switching", 4.0))
    for name in ("x", "y", "theta"):
        assert np.array_equal(getattr(plain, name), getattr(modelled, name)), name
    net = modelled.metrics["network"]
    assert set(net) == {"1", "2", "3", "4", "5"} and "network" not in plain.metrics
    assert all(v["sent"] == 4000 and v["suppressed"] == 0 and v["missed"] == 0 for v in net.values())
    # paper-switching's graphs give each robot 1 to 2 neighbours, and a robot is counted where it listens
    assert 4000 <= sum(v["received"] for v in net.values()) / 5 <= 2 * 4000


def _line(n: int) -> Neighbourhood:
    i = np.arange(n - 1)
    return Neighbourhood.from_edges(n, i, i + 1, np.ones(n - 1))


def _links(net: Network, n: int = 4, initial: np.ndarray | None = None):
    nb = _line(n)
    initial = np.zeros((N_EXCHANGED, n)) if initial is None else initial
    recv = np.repeat(np.arange(n), np.diff(nb.indptr))
    links = LinkState([net], n, np.arange(1, n + 1), initial, list(zip(nb.src.tolist(), recv.tolist())))
    of_edge, in_use = links.links(nb)
    return links, nb, of_edge, in_use


def _run(links, nb, of_edge, in_use, steps: int, values=lambda k, n: np.full((N_EXCHANGED, n), float(k))):
    """Step the links with every robot's exchanged values `values(k, n)`; the sums of the last step."""
    out = None
    for k in range(steps):
        v = values(k, nb.n)
        links.record_own(k, v[ZHAT1])
        links.send(k, v, None, in_use)
        links.deliver(k, in_use)
        out = links.sums(k, nb, of_edge, v[ZHAT1])
    return out


def test_a_delayed_message_is_read_delay_steps_later_with_the_realtime_zhat1_correction():
    links, nb, of_edge, in_use = _links(Network(delay_steps=3))
    sums, degree = _run(links, nb, of_edge, in_use, 20)
    assert np.all(links.held_step == 19 - 3)
    # every value of step k is k: a neighbour's held value is 16, its zhat1 corrected by own 19 - own 16 = 19
    assert np.array_equal(degree, nb.degree)
    assert np.allclose(sums[0], 16.0 * nb.degree) and np.allclose(sums[ZHAT1], 19.0 * nb.degree)


def test_a_link_silent_past_max_age_leaves_the_sums_and_the_degree():
    links, nb, of_edge, in_use = _links(Network(loss=0.0, trigger=Trigger(threshold=1e9, max_silence_steps=10),
                                                max_age_steps=10))
    # values never move past the threshold: each robot sends at step 0 and then every 10 steps
    sums, degree = _run(links, nb, of_edge, in_use, 25, values=lambda k, n: np.zeros((N_EXCHANGED, n)))
    assert np.array_equal(links.last_step, [20] * 4) and np.array_equal(degree, nb.degree)
    aged, _, _, _ = _links(Network(max_age_steps=5, delay_steps=0, trigger=Trigger(1e9, 5)))
    aged.held_step[:] = 0  # as if nothing came after step 0
    _, deg = aged.sums(6, nb, of_edge, np.zeros(4))
    assert np.array_equal(deg, np.zeros(4))


def test_loss_is_decided_by_the_seed_per_link_and_step_and_misses_its_share():
    p, steps = 0.3, 4000
    links, nb, of_edge, in_use = _links(Network(loss=p, seed=11))
    _run(links, nb, of_edge, in_use, steps)
    missed, got = links.missed.sum(), links.received.sum()
    n = missed + got
    assert n == len(of_edge) * steps and abs(missed / n - p) < 5 * np.sqrt(p * (1 - p) / n), missed / n
    # the same draw whatever else is asked: a link's draw does not depend on the others
    all_draws = draws(11, LOSS_STREAM, [1, 2, 3], [2, 3, 4], 77)
    assert draws(11, LOSS_STREAM, [2], [3], 77)[0] == all_draws[1]
    assert not np.array_equal(all_draws, draws(12, LOSS_STREAM, [1, 2, 3], [2, 3, 4], 77))
    assert not np.array_equal(all_draws, draws(11, BURST_STREAM, [1, 2, 3], [2, 3, 4], 77))
    again, *_ = _links(Network(loss=p, seed=11))
    _run(again, nb, of_edge, in_use, steps)
    assert np.array_equal(again.missed, links.missed)


def test_bursts_are_a_gilbert_elliott_chain():
    """enter 0.02, leave 0.25: the bad state's share is 0.02 / 0.27; every message is lost in it and 1 % out of
    it, so 1 % + 0.99 x 7.4 % of the messages are lost, in bursts of 4 steps on average."""
    enter, leave, good_loss, steps = 0.02, 0.25, 0.01, 20000
    links, nb, of_edge, in_use = _links(Network(loss=good_loss, seed=3, bursts=Bursts(enter, leave)), n=6)
    bad = []
    for k in range(steps):
        v = np.full((N_EXCHANGED, 6), float(k))
        links.send(k, v, None, in_use)
        links.deliver(k, in_use)
        bad.append(links.bad.copy())
    bad = np.array(bad)
    share = enter / (enter + leave)
    assert abs(bad.mean() - share) < 0.01, bad.mean()
    runs = [len(r) for col in bad.T for r in "".join("1" if b else "0" for b in col).split("0") if r]
    assert abs(np.mean(runs) - 1 / leave) < 0.4, np.mean(runs)
    lost = links.missed.sum() / (links.missed.sum() + links.received.sum())
    assert abs(lost - (share + (1 - share) * good_loss)) < 0.01, lost


def test_the_trigger_sends_when_a_value_moved_past_the_threshold_or_the_silence_is_up():
    links, nb, of_edge, in_use = _links(Network(trigger=Trigger(threshold=0.25, max_silence_steps=7)))
    sends = []
    for k in range(100):
        v = np.full((N_EXCHANGED, 4), 0.1 * k)  # moves 0.1 a step: past 0.25 every third step
        before = links.sent.copy()
        links.send(k, v, None, in_use)
        links.deliver(k, in_use)
        sends.append(links.sent - before)
    sends = np.array(sends)
    assert np.array_equal(np.flatnonzero(sends[:, 0]), np.arange(0, 100, 3))
    assert np.all(links.sent + links.suppressed == 100)
    still, nb, of_edge, in_use = _links(Network(trigger=Trigger(threshold=0.25, max_silence_steps=7)))
    _run(still, nb, of_edge, in_use, 50, values=lambda k, n: np.zeros((N_EXCHANGED, n)))
    assert np.all(still.sent == 8)  # steps 0, 7, ..., 49: the silence is up


def test_simulate_counts_what_the_trigger_saves_and_what_the_loss_costs():
    """paper-fixed over 10 s: the trigger sends a fraction of the messages; a lossy network misses its share; both
    still bring the swarm near the reference (the errors, the messages: docs/network.md)."""
    ideal = swarm.simulate("paper-fixed", duration=10.0)
    quiet = swarm.simulate(with_network({"trigger": {"threshold": 0.05, "max_silence_steps": 200}},
                                        duration=10.0))
    net = quiet.metrics["network"]
    sent = sum(v["sent"] for v in net.values())
    assert sent < 0.2 * 5 * 10000 and all(v["sent"] + v["suppressed"] == 10000 for v in net.values())
    lossy = swarm.simulate(with_network({"loss": 0.3, "seed": 1}, duration=10.0))
    lost = sum(v["missed"] for v in lossy.metrics["network"].values())
    assert 0.27 < lost / (8 * 10000) < 0.33
    assert max(quiet.final_centroid_error, lossy.final_centroid_error) < 10 * max(ideal.final_centroid_error, 0.05)


def test_a_sweep_over_loss_runs_the_model_and_a_realtime_run_refuses_a_modelled_loss(tmp_path):
    rows = swarm.sweep(with_network({"loss": 0.0}, duration=2.0), vary={"network.loss": [0.0, 0.5]}, workers=1)
    one = swarm.simulate(with_network({"loss": 0.5}, duration=2.0))
    assert rows[1]["final_formation_error"] == one.final_formation_error
    assert rows[0]["final_formation_error"] == swarm.simulate("paper-fixed", duration=2.0).final_formation_error
    path = tmp_path / "net.toml"
    path.write_text(scenario_to_toml(with_network({"loss": 0.1, "delay_steps": 2})))
    from swarm.cli.app import app

    r = CliRunner().invoke(app, ["run", str(path), "--mode", "realtime", "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and r.stderr.startswith("error: [network] delay_steps, loss: a realtime run meets the "
                                                    "real network's delay and loss"), r.stderr
    assert "\n" not in r.stderr.strip()
    with pytest.raises(swarm.RunError, match=r"\[network\] loss: a realtime run meets the real network"):
        swarm.run(with_network({"loss": 0.1}), mode="realtime")


def test_network_variants_batch_with_the_others_bit_for_bit():
    """swarm.batch steps variants with and without [network] together (each link with its own variant's delay,
    loss, bursts, seed and trigger): every variant's samples and counts are those of simulating it alone."""
    from swarm.batch import batchable, simulate_batch
    from swarm.simulator import simulate

    base = swarm.scenario("paper-switching").with_duration(3.0)
    variants = [base, base.replace("network", {"loss": 0.3, "seed": 2}), base.replace("network", {"delay_steps": 7}),
                base.replace("network", {"loss": 0.05, "bursts": {"enter": 0.02, "leave": 0.3}, "seed": 4}),
                base.replace("network", {"trigger": {"threshold": 0.02, "max_silence_steps": 100}, "delay_steps": 2}),
                base.replace({"gains.k1": 3.0, "network": {"loss": 0.3, "seed": 2}})]
    assert all(batchable(v) for v in variants)
    for v, together in zip(variants, simulate_batch(variants, track_commands=False)):
        alone, _ = simulate(v)
        assert np.array_equal(alone.x, together.x) and np.array_equal(alone.theta, together.theta)
        assert alone.network == together.network and (together.network is None) == (v.network is None)


def test_a_delay_per_edge_holds_for_both_ways_of_that_edge_only():
    from swarm.simulator import link_pairs

    scn = with_network({"delay_steps": {"default": 1, "edges": [[2, 3, 20]]}})
    assert parse_scenario_text(scenario_to_toml(scn)) == scn
    links = LinkState([scn.network], 5, scn.robot_ids, np.zeros((N_EXCHANGED, 5)), link_pairs(scn))
    by_ids = {(int(links.ids[i]), int(links.ids[j])): int(d) for (i, j), d in zip(links.pairs, links.delay)}
    assert by_ids[(2, 3)] == by_ids[(3, 2)] == 20 and {d for p, d in by_ids.items() if 3 not in p or 2 not in p} == {1}


def test_a_run_that_diverges_says_when_and_a_sweep_keeps_its_row(tmp_path):
    """A delay of 0.3 s destabilises paper-fixed: the run says by when its state left the floating-point range,
    `swarm report` draws it up to there, a sweep's row keeps its NaN figures (no traceback, no numpy warning),
    and the other rows run."""
    from swarm.report import write_report

    r = swarm.simulate(with_network({"delay_steps": 300}, duration=15.0))
    assert 5.0 < r.metrics["diverged_at_s"] < 15.0 and np.isnan(r.final_formation_error)
    assert len(write_report(r.save(tmp_path / "diverged"))) == 6
    assert "diverged_at_s" not in swarm.simulate("paper-fixed", duration=1.0).metrics
    rows = swarm.sweep(with_network({"delay_steps": 0}, duration=15.0), vary={"network.delay_steps": [0, 300]},
                       workers=1)
    assert [r["status"] for r in rows] == ["ok", "ok"] and np.isnan(rows[1]["final_formation_error"])
    assert rows[0]["final_formation_error"] < 1.0


def test_scenario_check_says_what_the_network_model_does(tmp_path):
    from swarm.cli.app import app

    path = tmp_path / "net.toml"
    path.write_text(scenario_to_toml(with_network({"delay_steps": 20, "loss": 0.05, "bursts": {"enter": 0.01,
                                                                                               "leave": 0.2}})))
    r = CliRunner().invoke(app, ["scenario", "check", str(path)])
    assert r.exit_code == 0 and ("network (model: simulate, sweep and lockstep; realtime runs the trigger only): "
                                 "delay 20 steps (0.02 s), loss 0.05, bursts (bad 4.8% of the time, 5 steps each, loss 1 in them)") in r.stdout, r.stdout


def test_the_summary_says_what_a_realtime_trigger_did_without_claiming_losses():
    """A realtime run's `network` has missed = null (a loss on the wire is not told from a silence): its summary
    line gives the trigger's figures and what arrived, and no loss count."""
    from swarm.cli.common import network_line

    realtime = {"1": {"sent": 10, "suppressed": 90, "received": 12, "missed": None},
                "2": {"sent": 20, "suppressed": 80, "received": 9, "missed": None}}
    assert network_line(realtime) == "  network (trigger): 30 of 200 messages sent (170 held back by the trigger), " \
                                     "21 received"
    modelled = {"1": {"sent": 10, "suppressed": 90, "received": 12, "missed": 3}}
    assert network_line(modelled).endswith("3 of 15 deliveries lost")
