"""Inertial motion: energy-level form, Proposition 1, invariant manifolds, separatrices,
U-turns."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_state, random_vehicle

import mlvjax
from mlvjax import energy_level
from mlvjax import theory as analysis

ZERO = mlvjax.ZeroRotor()


@pytest.mark.parametrize("N", [0, 2, 5])
def test_energy_level_field_is_the_reduced_field_in_other_coordinates(N):
    """d/dtau of (vartheta, phi, t, h) by the chain rule through the map from (v1, omega,
    phi), times dt/dtau, equals eq_vartheta / eq_vartheta2."""
    v = random_vehicle(N, seed=N + 20)
    for s in range(3):
        y = jnp.asarray(random_state(N, seed=s))
        f = mlvjax.reduced_vector_field(0.0, y, v, ZERO)
        el, d_dt = jax.jvp(lambda y: energy_level.to_energy_level(y, v), (y,), (f,))
        field = energy_level.energy_level_vector_field(0.0, el, v)
        dt_dtau = field[N + 1]
        # (vartheta, phi): chain rule times dt/dtau; h: conserved (eqE)
        np.testing.assert_allclose(d_dt[: N + 1] * dt_dtau, field[: N + 1], rtol=1e-12, atol=1e-12)
        assert abs(float(d_dt[-1])) < 1e-12 * (1 + float(el[-1])) and float(field[-1]) == 0.0
        assert (
            float(dt_dtau)
            == pytest.approx(
                float(
                    jnp.sqrt(  # dt = sqrt(Phi0 / 2h) dtau
                        mlvjax.model.Phi_functions(mlvjax.theta_from_phi(y[2:]), v)[0]
                        / (2 * el[-1])
                    )
                )
            )
        )
        np.testing.assert_allclose(energy_level.from_energy_level(el, v), y, rtol=1e-13, atol=1e-13)


def test_energy_form_solve_agrees_with_the_time_solve_and_vartheta_decouples():
    v = random_vehicle(3, seed=1)
    y0 = np.array([0.8, -1.1, 0.5, -0.4, 1.2])
    el0 = np.asarray(energy_level.to_energy_level(y0, v))
    taus = np.linspace(0, 30, 31)
    el = mlvjax.simulate(
        v,
        ZERO,
        el0,
        30.0,
        saveat=taus,
        form=mlvjax.EnergyForm(),
        settings=mlvjax.SolverSettings(rtol=1e-12, atol=1e-12),
    )
    # vartheta' = -(b/J) sin vartheta: tan(vartheta/2) = tan(vartheta0/2) exp(-b tau / J)
    vt = 2 * np.arctan(np.tan(el0[0] / 2) * np.exp(-float(v.b / v.J) * taus))
    np.testing.assert_allclose(el.ys[:, 0], vt, atol=1e-10)
    t = np.asarray(el.t)
    phys = mlvjax.simulate(
        v, ZERO, y0, float(t[-1]), saveat=t, settings=mlvjax.SolverSettings(rtol=1e-12, atol=1e-12)
    )
    np.testing.assert_allclose(el.canonical, phys.ys, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(el.v1, phys.v1, rtol=1e-8, atol=1e-9)
    with pytest.raises(ValueError, match="k = 0 only"):
        mlvjax.simulate(
            v, mlvjax.FourierRotor(period=1.0, sin=[1.0]), el0, 1.0, form=mlvjax.EnergyForm()
        )


@pytest.mark.parametrize("N", range(1, 9))
def test_proposition_1(N):
    """Autodiff Jacobian = the paper's A; its eigenvalues are A's diagonal; one stable node
    (Sigma_+ with phi = 0), one unstable node (Sigma_- with phi = 0), saddles otherwise."""
    v = random_vehicle(N, seed=N)
    fp = analysis.fixed_points(v)
    assert len(fp.labels) == 2 ** (N + 1)
    np.testing.assert_allclose(fp.jacobians, fp.A, atol=1e-12)
    np.testing.assert_allclose(
        fp.eigenvalues, np.sort(np.diagonal(fp.A, axis1=-2, axis2=-1), -1), atol=1e-10
    )
    zeros = ",".join(["0"] * N)
    assert [lab for lab, k in zip(fp.labels, fp.kinds) if k == "stable node"] == [
        f"Sigma_+^({zeros})"
    ]
    assert [lab for lab, k in zip(fp.labels, fp.kinds) if k == "unstable node"] == [
        f"Sigma_-^({zeros})"
    ]
    assert sum(k.startswith("saddle") for k in fp.kinds) == 2 ** (N + 1) - 2
    # on Sigma_+ the number of unstable directions is the number of phi_i = pi ... (sigma_i = -1)
    for state, n in zip(fp.states, fp.n_unstable):
        sigma_i = np.cos(state[1:] @ mlvjax.model.B_matrix(N).T)
        expected = np.sum(sigma_i < 0) if state[0] == 0 else 1 + np.sum(sigma_i > 0)
        assert n == expected


def test_the_papers_eight_points_for_N_2():
    fp = analysis.fixed_points(mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, c=[1.0, 1.5]))
    kinds = dict(zip(fp.labels, fp.kinds))
    assert kinds.pop("Sigma_+^(0,0)") == "stable node"
    assert kinds.pop("Sigma_-^(0,0)") == "unstable node"
    expected = {
        f"Sigma_{s}^({a},{b})" for s in "+-" for a, b in [("0", "pi"), ("pi", "0"), ("pi", "pi")]
    }
    assert set(kinds) == expected and all(k.startswith("saddle") for k in kinds.values())


def test_fixed_points_for_N_12():
    v = mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, c=np.linspace(0.5, 1.5, 12))
    fp = analysis.fixed_points(v)
    assert len(fp.labels) == 8192 and fp.kinds.count("stable node") == 1
    np.testing.assert_allclose(fp.jacobians, fp.A, atol=1e-12)


def test_invariant_manifolds_and_time_reversal():
    v = random_vehicle(3, seed=5)
    for s in range(3):
        phi = jnp.asarray(random_state(3, seed=s)[2:])
        on = lambda vt: energy_level.energy_level_vector_field(  # noqa: E731
            0.0, jnp.concatenate([jnp.array([vt]), phi, jnp.array([0.0, 0.5])]), v
        )
        plus, minus = on(0.0), on(jnp.pi)
        assert float(plus[0]) == 0.0  # vartheta' = 0 on M_+
        np.testing.assert_allclose(
            plus[1:4], energy_level.manifold_vector_field(0, phi, v, +1), atol=1e-15
        )
        np.testing.assert_allclose(
            minus[1:4], energy_level.manifold_vector_field(0, phi, v, -1), atol=1e-12
        )
        np.testing.assert_allclose(
            energy_level.manifold_vector_field(0, phi, v, -1),
            -energy_level.manifold_vector_field(0, phi, v, +1),
        )
    # started on M_+ (omega = 0), a physical-time solve stays on it
    sol = mlvjax.simulate(
        v,
        ZERO,
        [1.0, 0.0, 2.0, -1.0, 0.5],
        50.0,
        saveat=np.linspace(0, 50, 11),
        settings=mlvjax.SolverSettings(rtol=1e-11, atol=1e-12),
    )
    vt = np.asarray(energy_level.to_energy_level(sol.ys, v))[..., 0]
    assert np.max(np.abs(vt)) < 1e-12


def test_heteroclinic_connections_for_N_2():
    v = mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, c=[1.0, 1.5])
    fp = analysis.fixed_points(v)
    seps = analysis.separatrices(v)
    conns = analysis.heteroclinic_connections(seps, dict(zip(fp.labels, fp.kinds)))
    assert {(a, b) for a, b, _ in conns} == {
        ("Sigma_+^(pi,pi)", "Sigma_+^(pi,0)"),
        ("Sigma_+^(pi,pi)", "Sigma_+^(0,pi)"),
    }
    assert all(d < 1e-5 for _, _, d in conns)
    # every other branch ends at the stable node
    assert {s.target for s in seps} - {"Sigma_+^(pi,0)", "Sigma_+^(0,pi)"} == {"Sigma_+^(0,0)"}


def test_u_turn_of_the_chaplygin_sleigh_at_its_known_time(caplog):
    """N = 0: v1 = V tanh(bVt/J + c0) vanishes at t = -c0 J / (b V). The search to the
    event and the step past it are one program."""
    v = mlvjax.Vehicle(m0=1.3, I0=0.8, a0=0.6)
    b, m, J = float(v.b), float(v.mass), float(v.J)
    y0 = np.array([-0.7, 1.1])
    V = np.sqrt((m * y0[0] ** 2 + J * y0[1] ** 2) / m)
    with jax.log_compiles(), caplog.at_level(logging.WARNING, logger="jax"):
        turns = analysis.u_turns(v, ZERO, y0, 20.0)
    compiled = [r.getMessage() for r in caplog.records]
    assert sum("XLA compilation of jit(_solve_to_event)" in m for m in compiled) == 1
    assert turns.complete and turns.result == 0
    assert len(turns.times[0]) == 1
    assert turns.times[0][0] == pytest.approx(-np.arctanh(y0[0] / V) * J / (b * V), abs=1e-9)


@pytest.mark.slow
def test_u_turns_match_sign_changes_of_the_sampled_speeds():
    v = random_vehicle(2, seed=3)
    y0 = np.array([-1.0, 1.5, 0.3, -0.2])
    turns = analysis.u_turns(v, ZERO, y0, 15.0)
    ts = np.linspace(0, 15, 150001)
    sol = mlvjax.simulate(
        v,
        ZERO,
        y0,
        15.0,
        saveat=ts,
        kinematics=True,
        settings=mlvjax.SolverSettings(rtol=1e-10, atol=1e-12),
    )
    speeds = np.asarray(analysis.platform_speeds(sol.ys, v))
    assert sum(len(t) for t in turns.times) >= 3
    for i in range(3):
        sampled = ts[1:][np.diff(np.sign(speeds[:, i])) != 0]
        assert len(sampled) == len(turns.times[i])
        np.testing.assert_allclose(turns.times[i], sampled, atol=2 * (ts[1] - ts[0]))
        # the recorded position is that wheel point at the root
        for t_turn, pos in zip(turns.times[i], turns.positions[i]):
            k = np.argmin(np.abs(ts - t_turn))
            wp = np.asarray(mlvjax.wheel_points(sol.x[k], sol.y[k], sol.psi[k], sol.phi[k], v.c))[i]
            np.testing.assert_allclose(pos, wp, atol=1e-6)


def test_attractor_search_small():
    c = np.random.default_rng(0).uniform(0.3, 3.0, (3, 3))
    vs = mlvjax.Vehicle.from_reduced(b=np.full(3, 0.5), m=np.full(3, 3.0), J=np.ones(3), c=c)
    row = analysis.attractor_search(vs, 100, tau_max=200.0)
    assert row["trajectories"] == 300 and row["failed"] == 0
    assert row["fraction_at_node"] == 1.0 and row["max_distance"] < 1e-6


def test_fixed_points_print_as_a_compact_table():
    fp = analysis.fixed_points(random_vehicle(2, seed=3))
    text = repr(fp)
    lines = text.splitlines()
    assert len(lines) == 2 + 8 and "Sigma_+^(0,0)" in text and "stable node" in text
    assert "[[" not in text  # no Jacobian dumps
    row = lines[2 + fp.index("Sigma_-^(0,0)")].split()
    assert [float(x) for x in row[-3:]] == pytest.approx(
        fp.eigenvalues[fp.index("Sigma_-^(0,0)")], rel=1e-3
    )
