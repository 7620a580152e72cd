"""Scenario files: parsing, defaults, the schedule, round trips, and every validation error naming its field."""

import math
import re

import numpy as np
import pytest

from swarm.law import NO_LIMITS, Limits
from swarm.scenarios import (
    ScenarioError,
    builtin_names,
    load_scenario,
    parse_scenario_data,
    parse_scenario_text,
    reference_warnings,
    scenario_to_toml,
)


def test_builtins_are_the_paper_scenarios_the_turtlebot_one_and_the_crossing():
    assert builtin_names() == ["adaptive-rho", "adaptive-wander", "crossing", "paper-fixed", "paper-switching", "range-limited", "turtlebot"]
    for name in ("paper-fixed", "paper-switching"):
        scn = load_scenario(name)
        assert len(scn.robots) == 5
        assert scn.dt == 0.001
        assert [r.informed for r in scn.robots] == [2.0, 0, 0, 0, 0]
        assert scn.offsets[:, 0].tolist() == [2.0, 0.0]
        assert scn.gains.k1 == scn.gains.k2 == scn.gains.k3 == scn.gains.rho1 == scn.gains.rho2 == 2.0
        assert scn.gains.boundary_layer == 0.0
        assert reference_warnings(scn) == []
        assert scn.limits == NO_LIMITS
        assert scn.safety is None  # the paper's law alone: no filter, no sensing
    tb = load_scenario("turtlebot")
    assert (tb.dt, tb.limits, len(tb.robots)) == (0.02, Limits(v_max=0.22, omega_max=2.84), 5)
    assert reference_warnings(tb) == []
    assert (tb.safety.radius, tb.safety.lookahead, tb.safety.arena) == (0.3, 0.05, (-2.0, 2.0, -3.2, 1.8))


def test_limits_are_parsed_validated_and_written_back(paper_doc):
    paper_doc["limits"] = {"v_max": 8.0}
    scn = parse_scenario_data(paper_doc)
    assert scn.limits == Limits(v_max=8.0) and scn.limits.omega_max == math.inf
    assert parse_scenario_text(scenario_to_toml(scn)) == scn
    assert "[limits]" not in scenario_to_toml(parse_scenario_data({**paper_doc, "limits": {}}))
    for bad, message in [({"v_max": 0}, "limits.v_max: must be > 0, got 0"),
                         ({"omega_max": "fast"}, "limits.omega_max: expected a number, got 'fast'"),
                         ({"a_max": 1.0}, "limits.a_max: unknown field (valid fields: v_max, omega_max)")]:
        paper_doc["limits"] = bad
        with pytest.raises(ScenarioError, match=re.escape(message)):
            parse_scenario_data(paper_doc)


def test_a_reference_faster_than_the_limits_warns_with_the_numbers(paper_doc):
    paper_doc["limits"] = {"v_max": 5.0, "omega_max": 0.4}  # the paper's reference: v0 = 6 m/s, omega0 = 0.5 rad/s
    warnings = reference_warnings(parse_scenario_data(paper_doc))
    assert warnings[0].startswith("limits.v_max: 5 m/s < max|v0| = 6 m/s of the reference: the robots cannot follow it")
    assert warnings[1].startswith("limits.omega_max: 0.4 rad/s < max|omega0| = 0.5 rad/s of the reference")
    paper_doc["limits"] = {"v_max": 6.5, "omega_max": 0.5}
    assert reference_warnings(parse_scenario_data(paper_doc)) == []


def test_paper_switching_rule():
    """Fig. 2 on [n, n + 0.5), Fig. 7 on [n + 0.5, n + 1): MATLAB's t - round(t) >= 0."""
    scn = load_scenario("paper-switching")
    sch = scn.schedule
    for t, graph in [(0.0, "fig2"), (0.499, "fig2"), (0.5, "fig7"), (0.999, "fig7"), (1.0, "fig2"), (37.5, "fig7")]:
        assert sch.graph_at(round(t / scn.dt)) == graph, t
    assert sch.next_switch(0) == 500 and sch.next_switch(500) == 1000 and sch.next_switch(1234) == 1500
    assert load_scenario("paper-fixed").schedule.next_switch(10) is None


def test_defaults(paper_doc):
    del paper_doc["gains"]
    del paper_doc["record_interval"]
    del paper_doc["topology"]["weight"]
    scn = parse_scenario_data(paper_doc)
    assert scn.gains.k1 == 2.0 and scn.gains.boundary_layer == 0.0
    assert scn.record_interval == 0.01
    assert scn.topology.graphs[0].edges[0] == (1, 2, 2.0)


def test_round_trip_through_toml(seven_doc):
    scn = parse_scenario_data(seven_doc)
    again = parse_scenario_text(scenario_to_toml(scn))
    assert again == scn


def test_weights_and_neighbours(seven_doc):
    scn = parse_scenario_data(seven_doc)
    assert scn.neighbours_of("star", 13) == tuple((i, 1.5) for i in (10, 11, 12, 14, 15, 16))
    assert scn.neighbours_of("chain", 12) == ((11, 1.25), (13, 1.5))
    assert scn.neighbours_of("ring", 10) == ((11, 2.0), (16, 2.0))


def test_offsets_are_recentred_with_a_notice(paper_doc):
    for r in paper_doc["robots"]:
        r["offset"][0] += 1.0
    scn = parse_scenario_data(paper_doc)
    assert abs(scn.offsets.sum(axis=1)).max() < 1e-12
    assert scn.offsets[0, 0] == pytest.approx(2.0)
    assert len(scn.notices) == 1 and "re-centred" in scn.notices[0] and "(5, 0)" in scn.notices[0]


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value


BAD = [
    (("robots", 1, "id"), 1, "robots[1].id: duplicate robot id 1 (also robots[0].id)"),
    (("robots", 1, "id"), 0, "robots[1].id: expected a positive integer robot id, got 0"),
    (("robots", 1, "id"), "two", "robots[1].id: expected a positive integer robot id, got 'two'"),
    (("topology", "graphs", "fig2", 0), [1, 9], "topology.graphs.fig2[0]: edge [1, 9] names robot 9, which is not among the robots (1, 2, 3, 4, 5)"),
    (("topology", "graphs", "fig2", 0), [2, 2], "topology.graphs.fig2[0]: self-loop [2, 2]"),
    (("topology", "graphs", "fig2", 1), [2, 1], "topology.graphs.fig2[1]: duplicate edge [2, 1]"),
    (("topology", "graphs", "fig2", 0), [1, 2, -1.0], "topology.graphs.fig2[0][2] (weight): must be > 0, got -1.0"),
    (("topology", "schedule", 1), [0.5, "fig9"], "topology.schedule[1]: graph 'fig9' is not defined in topology.graphs (defined: fig2, fig7)"),
    (("topology", "graphs", "fig7"), [[1, 3], [3, 5], [2, 4]], "topology.graphs.fig7: graph 'fig7' is disconnected (2 components): robots 2, 4 are cut off"),
    (("topology", "schedule"), KeyError, "topology.schedule: required when more than one graph is defined (graphs: fig2, fig7)"),
    (("topology", "schedule", 0), [0.1, "fig2"], "topology.schedule[0]: the first entry must start at 0.0, got 0.1"),
    (("topology", "schedule", 1), [0.0, "fig7"], "topology.schedule[1]: start 0.0 s must be later than the previous start 0.0 s"),
    (("topology", "schedule", 1), [0.0005, "fig7"], "topology.schedule[1][0]: 0.0005 s is not a whole number of steps of dt = 0.001 s"),
    (("topology", "period"), 0.5, "topology.period: 0.5 s must be longer than the last schedule start 0.5 s"),
    (("robots", 0, "informed"), 0.0, "robots: no informed robot"),
    (("robots", 0, "informed"), -2.0, "robots[0].informed: must be >= 0, got -2.0"),
    (("gains", "k1"), 0.0, "gains.k1: must be > 0, got 0.0"),
    (("gains", "rho2"), -1.0, "gains.rho2: must be > 0, got -1.0"),
    (("gains", "k3"), math.inf, "gains.k3: expected a finite number, got inf"),
    (("gains", "boundary_layer"), -0.1, "gains.boundary_layer: must be >= 0, got -0.1"),
    (("gains", "k_1"), 2.0, "gains.k_1: unknown field (valid fields: k1, k2, k3, rho1, rho2, boundary_layer, rho_adaptive)"),
    (("topology", "weight"), 0.0, "topology.weight: must be > 0, got 0.0"),
    (("dt",), 0.0, "dt: must be > 0, got 0.0"),
    (("dt",), -0.001, "dt: must be > 0, got -0.001"),
    (("dt",), 0.003, "record_interval: 0.01 s is not a whole number of steps of dt = 0.003 s"),
    (("record_interval",), 0.0005, "record_interval: 0.0005 s is shorter than dt = 0.001 s"),
    (("duration",), 10.0005, "duration: 10.0005 s is not a whole number of steps of dt = 0.001 s"),
    (("duration",), math.nan, "duration: expected a finite number, got nan"),
    (("robots", 2, "initial"), [1.0, 2.0], "robots[2].initial: expected 3 numbers [x_m, y_m, theta_rad], got [1.0, 2.0]"),
    (("robots", 2, "initial"), [1.0, 2.0, math.inf], "robots[2].initial[2]: expected a finite number, got inf"),
    (("robots", 2, "offset"), [1.0, 2.0, 3.0], "robots[2].offset: expected 2 numbers [p_x_m, p_y_m], got [1.0, 2.0, 3.0]"),
    (("robots", 2, "offset"), [1.0, "x"], "robots[2].offset[1]: expected a number, got 'x'"),
    (("robots", 2, "offset"), KeyError, "robots[2].offset: missing"),
    (("reference", "initial"), [0.0, 1.0], "reference.initial: expected 3 numbers [x0_m, y0_m, theta0_rad], got [0.0, 1.0]"),
    (("reference", "v0"), {"mean": 1.0, "terms": [[1.0, 2.0]]}, "reference.v0.terms[0]: expected 3 numbers [amplitude, frequency_rad_s, phase_rad]"),
    (("reference", "omega0"), "fast", "reference.omega0: expected a number or"),
    (("robots",), [], "robots: expected at least one [[robots]] table"),
    (("speed",), 3, "speed: unknown field"),
    (("name",), "", "name: expected a non-empty string"),
]


@pytest.mark.parametrize("path,value,message", BAD, ids=[m.split(":")[0] + "=" + repr(v)[:20] for _, v, m in BAD])
def test_bad_scenarios_name_the_problem(paper_doc, path, value, message):
    _set(paper_doc, path, value)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario_data(paper_doc)
    assert str(exc.value).startswith(message), str(exc.value)
    assert "\n" not in str(exc.value)


def test_toml_syntax_error_names_the_line():
    with pytest.raises(ScenarioError, match=r"my\.toml: TOML syntax error: .*line 3"):
        parse_scenario_text('name = "x"\ndt = 0.001\nduration = = 3\n', source="my.toml")


def test_disconnected_scheduled_graph_in_a_large_file_lists_the_cut_off_robots(seven_doc):
    seven_doc["topology"]["graphs"]["chain"] = [[10, 11], [11, 12], [13, 14], [14, 15], [15, 16]]
    with pytest.raises(ScenarioError, match=r"graph 'chain' is disconnected \(2 components\): robots 10, 11, 12 are cut off"):
        parse_scenario_data(seven_doc)


def test_unknown_builtin_and_missing_file():
    with pytest.raises(ScenarioError, match="'nope' is neither a file nor a built-in scenario"):
        load_scenario("nope")


def test_straight_line_reference_warns_assumption_1(paper_doc):
    paper_doc["reference"]["omega0"] = 0.0
    paper_doc["duration"] = 5.0
    warnings = reference_warnings(parse_scenario_data(paper_doc))
    assert warnings[0].startswith("reference.omega0: not persistently exciting (Assumption 1)")
    # a straight line at 6 m/s from (0, -12): z20 = x0 = 6 t, so Remark 2's rho2 >= |z20'| = 6 fails too
    assert warnings[1].startswith("gains.rho2: 2 < max|z20'| = 6 over the run")


def test_remark2_warnings_give_the_numbers(paper_doc):
    """omega0 = 0.5 + 0.4 sin(2t): theta0'' = 0.8 cos(2t), so max|theta0''| = 0.8 > rho1 = 0.5."""
    paper_doc["reference"]["omega0"] = {"mean": 0.5, "terms": [[0.4, 2.0, 0.0]]}
    paper_doc["reference"]["initial"] = [15.0, 0.0, 0.0]  # off-centre: z20 is no longer constant
    paper_doc["gains"]["rho1"] = 0.5
    paper_doc["duration"] = 10.0
    warnings = reference_warnings(parse_scenario_data(paper_doc))
    assert len(warnings) == 2
    assert warnings[0].startswith("gains.rho1: 0.5 < max|theta0''| = 0.8 over the run")
    assert warnings[1].startswith("gains.rho2: 2 < max|z20'| = ")
    assert float(warnings[1].split("= ")[1].split()[0]) > 2


def test_with_duration_checks_its_value():
    scn = load_scenario("paper-fixed")
    assert scn.with_duration(3.0).steps == 3000
    with pytest.raises(ScenarioError, match="--duration: must be > 0"):
        scn.with_duration(-1.0)
    assert np.array_equal(scn.record_steps()[:3], [0, 10, 20])


def test_adaptive_gains_are_parsed_validated_and_written_back(paper_doc):
    """gains.rho_adaptive: a table of rate, dead_zone, leak (each with its default), or `true` for all the
    defaults; written back whole, and refused in one line naming the field."""
    paper_doc["gains"]["rho_adaptive"] = {"rate": 1.5, "leak": 0.01}
    scn = parse_scenario_data(paper_doc)
    assert (scn.gains.rho_rate, scn.gains.rho_leak, scn.gains.rho_dead_zone, scn.gains.adaptive) == (1.5, 0.01,
                                                                                                     2.0, True)
    assert parse_scenario_text(scenario_to_toml(scn)) == scn
    paper_doc["gains"]["rho_adaptive"] = True
    g = parse_scenario_data(paper_doc).gains
    assert (g.rho_rate, g.rho_dead_zone, g.rho_leak) == (3.0, 2.0, 0.0)
    paper_doc["gains"]["rho_adaptive"] = {"dead_zone": 0.0}
    g = parse_scenario_data(paper_doc).gains
    assert (g.rho_rate, g.rho_dead_zone, g.rho_leak) == (3.0, 0.0, 0.0)
    paper_doc["gains"]["rho_adaptive"] = False
    assert not parse_scenario_data(paper_doc).gains.adaptive
    assert "rho_adaptive" not in scenario_to_toml(load_scenario("paper-fixed"))
    for bad, message in [({"rate": -1.0}, "gains.rho_adaptive.rate: must be >= 0, got -1.0"),
                         ({"dead_zone": -2.0}, "gains.rho_adaptive.dead_zone: must be >= 0, got -2.0"),
                         ({"rate": 1.0, "decay": 0.1}, "gains.rho_adaptive.decay: unknown field (valid fields: "
                                                       "rate, dead_zone, leak)"),
                         ({"rate": 2000.0, "leak": 1.0}, "gains.rho_adaptive: rate x leak x dt = 2 must be below 1"),
                         (3.0, "gains.rho_adaptive: expected a table, got 3.0")]:
        paper_doc["gains"]["rho_adaptive"] = bad
        with pytest.raises(ScenarioError) as exc:
            parse_scenario_data(paper_doc)
        assert str(exc.value).startswith(message), str(exc.value)
