"""The law's identities: the change of variables (8)-(11), Lemma 3, and per-robot == vectorised evaluation."""

import subprocess
import sys

import numpy as np
import pytest

from swarm.benchmarks.naive import naive_step
from swarm.graph import components, neighbourhood
from swarm.law import (
    N_EXCHANGED,
    NO_LIMITS,
    RHO1,
    RHO2,
    THETA,
    Gains,
    Limits,
    Neighbourhood,
    X,
    Y,
    change_of_variables,
    initial_state,
    law_step,
    law_step_one,
    transformed_rates,
    unicycle_step,
)


def random_connected_edges(rng, n, extra):
    """A random spanning tree plus `extra` random chords, with random weights."""
    perm = rng.permutation(n)
    edges = set()
    for k in range(1, n):
        a, b = perm[k], perm[rng.integers(0, k)]
        edges.add((min(a, b), max(a, b)))
    target = min(n - 1 + extra, n * (n - 1) // 2)
    while len(edges) < target:
        a, b = rng.choice(n, 2, replace=False)
        edges.add((min(a, b), max(a, b)))
    e = np.array(sorted(edges), dtype=np.float64)
    return np.column_stack([e, rng.uniform(0.5, 3.0, len(e))])


def dense_laplacian(nb: Neighbourhood) -> np.ndarray:
    L = np.zeros((nb.n, nb.n))
    for j in range(nb.n):
        for p in range(nb.indptr[j], nb.indptr[j + 1]):
            L[j, nb.src[p]] -= nb.weight[p]
        L[j, j] = nb.degree[j]
    return L


def test_change_of_variables_matches_transformed_model():
    """d/dt of (8) along (1) equals (9)-(11), by central differences of a finely integrated trajectory."""
    rng = np.random.default_rng(1)
    k3 = 2.0
    for _ in range(20):
        x, y, th = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3)
        px, py = rng.uniform(-2, 2, 2)
        v, dv = rng.uniform(-3, 3, 2)
        w, dw = rng.uniform(-2, 2, 2)  # omega(t) = w + dw t, so u1' = dw

        def z_at(t_end):
            """Integrate (1) from 0 to t_end with RK4 and return (z1, z2, z3) of (8) there."""
            n = 200
            h = t_end / n
            q = np.array([x, y, th])

            def f(t, q):
                vv, ww = v + dv * t, w + dw * t
                return np.array([vv * np.cos(q[2]), vv * np.sin(q[2]), ww])

            t = 0.0
            for _ in range(n):
                k1 = f(t, q)
                k2 = f(t + h / 2, q + h / 2 * k1)
                k3_ = f(t + h / 2, q + h / 2 * k2)
                k4 = f(t + h, q + h * k3_)
                q = q + h / 6 * (k1 + 2 * k2 + 2 * k3_ + k4)
                t += h
            z1, z2, z3, _, _ = change_of_variables(q[0], q[1], q[2], px, py, w + dw * t_end, v + dv * t_end, k3)
            return np.array([z1, z2, z3])

        h = 1e-4
        numeric = (z_at(h) - z_at(-h)) / (2 * h)
        _, z2, z3, u1, u2 = change_of_variables(x, y, th, px, py, w, v, k3)
        analytic = np.array(transformed_rates(z2, z3, u1, u2, dw, k3))
        np.testing.assert_allclose(numeric, analytic, rtol=1e-6, atol=1e-6)


def test_unicycle_step_is_exact_on_the_arc():
    x, y, th = unicycle_step(1.0, 2.0, 0.3, 2.0, 0.5, 0.1)
    # centre of the circle of radius v/w on the left of the heading
    r = 2.0 / 0.5
    cx, cy = 1.0 - r * np.sin(0.3), 2.0 + r * np.cos(0.3)
    assert np.hypot(x - cx, y - cy) == pytest.approx(r, rel=1e-14)
    assert th == pytest.approx(0.35)
    # straight line when omega = 0
    assert unicycle_step(0.0, 0.0, 0.0, 3.0, 0.0, 0.5) == pytest.approx((1.5, 0.0, 0.0))


@pytest.mark.parametrize("seed", range(10))
def test_lemma3_positive_definite_when_connected(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 30))
    e = random_connected_edges(rng, n, int(rng.integers(0, n)))
    nb = neighbourhood(n, e)
    mu = np.zeros(n)
    mu[rng.choice(n, int(rng.integers(1, n + 1)), replace=False)] = rng.uniform(0.1, 3.0)
    M = dense_laplacian(nb) + np.diag(mu)
    assert np.allclose(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 1e-9
    # the Laplacian alone is singular (the all-ones vector), so mu != 0 is what makes it definite
    assert abs(np.linalg.eigvalsh(dense_laplacian(nb)).min()) < 1e-9


@pytest.mark.parametrize("seed", range(5))
def test_lemma3_singular_when_disconnected(seed):
    rng = np.random.default_rng(100 + seed)
    n1, n2 = int(rng.integers(2, 10)), int(rng.integers(1, 10))
    e1 = random_connected_edges(rng, n1, 1) if n1 > 1 else np.zeros((0, 3))
    e2 = random_connected_edges(rng, n2, 1) if n2 > 1 else np.zeros((0, 3))
    e2[:, :2] += n1
    nb = neighbourhood(n1 + n2, np.vstack([e1, e2]))
    assert len(components(n1 + n2, nb.src, np.repeat(np.arange(nb.n), np.diff(nb.indptr)))) == 2
    mu = np.zeros(n1 + n2)
    mu[: n1] = rng.uniform(0.1, 3.0, n1)  # the reference reaches only the first component
    vals, vecs = np.linalg.eigh(dense_laplacian(nb) + np.diag(mu))
    assert abs(vals[0]) < 1e-9
    assert np.allclose(vecs[:n1, 0], 0.0, atol=1e-9)  # the null vector lives on the cut-off robots


def random_law_inputs(seed, n=12):
    rng = np.random.default_rng(seed)
    e = random_connected_edges(rng, n, n)
    nb = neighbourhood(n, e)
    px, py = rng.uniform(-3, 3, (2, n))
    state = initial_state(*rng.uniform(-10, 10, (2, n)), rng.uniform(-3, 3, n), Gains())
    state[:5] += rng.normal(0, 0.1, (5, n))
    a = np.where(rng.uniform(size=n) < 0.3, rng.uniform(0.5, 3, n), 0.0)
    a[0] = 2.0
    return nb, e, state, a, px, py, rng


@pytest.mark.parametrize("limits", [NO_LIMITS, Limits(v_max=0.5, omega_max=0.8)])
@pytest.mark.parametrize("boundary_layer", [0.0, 0.05])
@pytest.mark.parametrize("seed", range(8))
def test_per_robot_call_equals_its_row_of_the_vectorised_call(seed, boundary_layer, limits):
    """What a robot process computes from its own data and its neighbours' messages only (`law_step_one`, and
    `law_step` on a one-column state) equals its column of the simulator's `law_step`, bit for bit, with and
    without actuator limits."""
    nb, _, state, a, px, py, _ = random_law_inputs(seed)
    gains = Gains(boundary_layer=boundary_layer)
    ref = (0.7, 0.5, -3.0)  # theta0, omega0, z20
    full, v, w = law_step(state, state[:N_EXCHANGED], nb, a, *ref, px, py, gains, 1e-3, limits)
    for j in range(nb.n):
        lo, hi = nb.indptr[j], nb.indptr[j + 1]
        msgs = state[:N_EXCHANGED][:, nb.src[lo:hi]]  # what the neighbours' messages carry, in CSR order
        heard = ref if a[j] > 0 else (0.0, 0.0, 0.0)  # a robot that is not informed hears nothing
        one, vj, wj = law_step_one(state[:, j].tolist(), msgs.T.tolist(), nb.weight[lo:hi].tolist(), float(a[j]),
                                   *heard, float(px[j]), float(py[j]), gains, 1e-3, limits)
        assert one == full[:, j].tolist(), j
        assert (vj, wj) == (v[j], w[j])
        col, vc, wc = law_step(state[:, [j]], msgs, Neighbourhood.single(nb.weight[lo:hi]), a[[j]], *heard,
                               px[[j]], py[[j]], gains, 1e-3, limits)
        assert np.array_equal(col[:, 0], full[:, j]) and vc[0] == v[j]


@pytest.mark.parametrize("seed", range(4))
def test_limits_saturate_the_commands_and_nothing_else(seed):
    """With limits, v and omega are the law's own clipped to the limits, the pose moves by the clipped commands
    along the arc, and the estimator's rows are those of the unlimited law, bit for bit."""
    nb, _, state, a, px, py, _ = random_law_inputs(seed)
    gains, dt = Gains(boundary_layer=0.05), 1e-3
    ref = (0.7, 0.5, -3.0)
    free, v, w = law_step(state, state[:N_EXCHANGED], nb, a, *ref, px, py, gains, dt)
    lim = Limits(v_max=float(np.median(np.abs(v))), omega_max=float(np.median(np.abs(w))))
    held, vs, ws = law_step(state, state[:N_EXCHANGED], nb, a, *ref, px, py, gains, dt, lim)
    assert np.array_equal(vs, np.clip(v, -lim.v_max, lim.v_max)) and np.array_equal(ws, np.clip(w, -lim.omega_max, lim.omega_max))
    assert (np.abs(v) > lim.v_max).any() and (np.abs(w) > lim.omega_max).any()  # some were saturated
    assert np.array_equal(held[:X], free[:X])  # the estimators do not see the saturation
    x1, y1, th1 = unicycle_step(state[X], state[Y], state[THETA], vs, ws, dt)
    assert np.array_equal(held[X], x1) and np.array_equal(held[Y], y1) and np.array_equal(held[THETA], th1)


@pytest.mark.parametrize("seed", range(4))
def test_law_agrees_with_a_plain_transcription_of_the_equations(seed):
    """`law_step` (rearranged for speed) against `naive_step` (one expression per term) over 200 steps."""
    nb, e, state, a, px, py, _ = random_law_inputs(seed, n=30)
    gains = Gains(boundary_layer=0.05)  # smooth, so tiny rounding differences cannot flip a sign()
    dst = np.repeat(np.arange(nb.n), np.diff(nb.indptr))
    s1, s2 = state.copy(), state.copy()
    for k in range(200):
        ref = (0.5 * k * 1e-3, 0.5, 1.0)
        s1, v1, _ = law_step(s1, s1[:N_EXCHANGED], nb, a, *ref, px, py, gains, 1e-3)
        s2, v2, _ = naive_step(s2, dst, nb.src, nb.weight, a, *ref, px, py, gains, 1e-3)
    np.testing.assert_allclose(s1, s2, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(v1, v2, rtol=1e-9, atol=1e-9)


def test_numeric_core_imports_only_numpy_and_the_standard_library():
    """The core (the planner and membership included) imports neither zenoh, msgpack nor the wire protocol."""
    code = (
        "import sys; import swarm.law, swarm.graph, swarm.reference, swarm.scenarios, swarm.simulator, swarm.metrics,"
        " swarm.planner, swarm.membership;"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('zenoh', 'rerun', 'typer', 'msgpack', 'click', 'rich',"
        " 'agents') or m in ('swarm.wire.messages', 'swarm.wire.keys', 'swarm.wire.transport')];"
        "print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _import_graph() -> dict[str, set[str]]:
    """Every import of a swarm or agents module, at any level of a file (a function's too): module -> the project
    modules it imports."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    modules = {".".join(p.relative_to(root).with_suffix("").parts): p
               for pkg in ("swarm", "agents") for p in (root / pkg).rglob("*.py")}
    modules = {name.removesuffix(".__init__"): p for name, p in modules.items()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
        graph[name] = {d for d in deps if d != name and not name.startswith(d + ".")
                       and (d in modules or d.split(".")[0] in ("zenoh", "typer", "rerun", "msgpack"))}
    return graph


ROLES = ("agents.robot", "agents.launcher", "agents.viewer", "agents.topology_manager", "agents.reference_publisher",
         "agents.router", "agents.ros2_sim", "swarm.cli")


def test_the_layers_import_only_downwards():
    """The runtime and the supervision every process shares know no process of the run (no role, no command
    line); a robot never imports the viewer or typer; a robot's stores, plan and step syncs hold no zenoh session
    (a test fills them by hand); the wire's declarations import no zenoh."""
    graph = _import_graph()

    def within(name: str, prefixes) -> bool:
        return any(name == p or name.startswith(p + ".") for p in prefixes)

    shared = [n for n in graph if within(n, ("agents.runtime", "agents.supervision"))]
    assert shared and {n: sorted(d for d in graph[n] if within(d, ROLES)) for n in shared} == {n: [] for n in shared}
    robot = [n for n in graph if within(n, ("agents.robot",))]
    assert not [(n, d) for n in robot for d in graph[n] if within(d, ("agents.viewer", "typer", "swarm.cli"))]
    pure = ["agents.robot.inbox", "agents.robot.plan", "agents.robot.sync", "agents.robot.sensing",
            "agents.runtime.receipt", "agents.runtime.errors", "swarm.wire.spec", "swarm.wire.messages",
            "swarm.wire.identity"]
    assert {n: sorted(d for d in graph[n] if d.startswith("zenoh")) for n in pure} == {n: [] for n in pure}


def test_no_import_cycles_between_the_project_modules():
    """The import graph of the project's modules has no cycles, so each layer can be read (and loaded) without
    the ones above it."""
    graph = {n: {d for d in deps if d.split(".")[0] in ("swarm", "agents")} for n, deps in _import_graph().items()}

    seen: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(n: str, path: list[str]) -> None:
        seen[n] = 1
        for d in sorted(graph[n]):
            assert seen.get(d) != 1, f"import cycle: {' -> '.join(path[path.index(d):] + [d]) if d in path else d}"
            if d not in seen:
                visit(d, path + [d])
        seen[n] = 2

    for n in sorted(graph):
        if n not in seen:
            visit(n, [n])


@pytest.mark.parametrize("seed", range(4))
def test_adaptive_sliding_gains_are_each_robots_own_and_the_same_bits_in_both_callers(seed):
    """With rho_adaptive each robot's rho1, rho2 take an Euler step of rate (max(|s| - zone, 0) - leak rho) from its own
    sliding variables: a robot process (floats) gets its column of the simulator's step bit for bit, and the
    gains move, up where |s| is large; with rate = 0 they stay exactly as they were."""
    nb, _, state, a, px, py, rng = random_law_inputs(seed)
    state[RHO1], state[RHO2] = rng.uniform(0.1, 3.0, (2, nb.n))
    gains = Gains(rho_rate=1.5, rho_leak=0.01, rho_dead_zone=2.0)
    ref, dt = (0.7, 0.5, -3.0), 1e-3
    full, v, w = law_step(state, state[:N_EXCHANGED], nb, a, *ref, px, py, gains, dt)
    for j in range(nb.n):
        lo, hi = nb.indptr[j], nb.indptr[j + 1]
        msgs = state[:N_EXCHANGED][:, nb.src[lo:hi]]
        heard = ref if a[j] > 0 else (0.0, 0.0, 0.0)
        one, vj, wj = law_step_one(state[:, j].tolist(), msgs.T.tolist(), nb.weight[lo:hi].tolist(), float(a[j]),
                                   *heard, float(px[j]), float(py[j]), gains, dt)
        assert one == full[:, j].tolist() and (vj, wj) == (v[j], w[j]), j
    assert not np.array_equal(full[RHO1], state[RHO1]) and not np.array_equal(full[RHO2], state[RHO2])
    fixed, _, _ = law_step(state, state[:N_EXCHANGED], nb, a, *ref, px, py, Gains(), dt)
    assert np.array_equal(fixed[RHO1], state[RHO1]) and np.array_equal(fixed[RHO2], state[RHO2])
    assert np.array_equal(fixed[:RHO1], law_step(state, state[:N_EXCHANGED], nb, a, *ref, px, py,
                                                 Gains(rho_leak=0.5), dt)[0][:RHO1])
