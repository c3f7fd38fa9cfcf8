"""The full-coordinate Lagrange-d'Alembert model against the paper's reduced equations and
against sympy's KanesMethod; vehicles beyond assumptions B1 and C1."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sm
import sympy.physics.mechanics as me
from helpers import random_state, random_vehicle

import mlvjax
from mlvjax import lagrange

ROTOR = mlvjax.FourierRotor(period=2.0, cos=[0.3, 0.0], sin=[1.0, 0.4])
reduced_vf = jax.jit(mlvjax.reduced_vector_field)
general_vf = jax.jit(lagrange.general_vector_field)


@pytest.mark.parametrize("N", range(7))
def test_full_model_vector_field_equals_reduced(N):
    """The autodiff Lagrange-d'Alembert model on the constraint manifold gives the paper's
    (v1', omega', phi') (eq_dvdw, eq_dphi) at random states and random physical vehicles."""
    for seed in range(3):
        v = random_vehicle(N, seed=10 * N + seed)
        g = mlvjax.GeneralVehicle.from_vehicle(v)
        for s in range(3):
            y = jnp.asarray(random_state(N, seed=s + 7 * seed))
            want = reduced_vf(0.3 * s, y, v, ROTOR)
            got = general_vf(0.3 * s, y, g, ROTOR)
            scale = float(jnp.max(jnp.abs(want)))
            assert float(jnp.max(jnp.abs(got - want))) < 1e-10 * scale


@pytest.mark.slow
@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_full_model_trajectories_agree_and_keep_the_constraints(alpha):
    N = 3
    v = random_vehicle(N, seed=1)
    g = mlvjax.GeneralVehicle.from_vehicle(v)
    rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=[1.0])
    y0 = np.array([2.0, 0.3, 0.4, -0.3, 0.2])
    ts = np.linspace(0, 100, 101)
    tol = mlvjax.SolverSettings(rtol=1e-11, atol=1e-12)
    reduced = mlvjax.simulate(v, rotor, y0, 100.0, saveat=ts, kinematics=True, settings=tol)
    full = mlvjax.simulate(
        g,
        rotor,
        lagrange.full_from_reduced(jnp.asarray(y0), g),
        100.0,
        saveat=ts,
        form=mlvjax.FullForm(alpha),
        settings=tol,
    )
    assert bool(full.success)
    np.testing.assert_allclose(full.canonical, reduced.canonical, atol=1e-7)
    for a, b in ((full.x, reduced.x), (full.y, reduced.y), (full.psi, reduced.psi)):
        np.testing.assert_allclose(a, b, atol=1e-7 * (1 + float(jnp.max(jnp.abs(b)))))
    assert float(jnp.max(lagrange.constraint_violation(full.ys, g))) < 1e-8


def test_multipliers_are_the_lateral_wheel_forces():
    """Newton for the whole vehicle: the sum of the ground's lateral forces lambda_j n_j at the
    wheel pairs equals the rate of change of the total momentum sum m_i a_Gi (hinge forces
    are internal)."""
    N = 2
    v = random_vehicle(N, seed=4)
    g = mlvjax.GeneralVehicle.from_vehicle(v, d0=0.3, L=2.4 * np.asarray(v.c))
    y = lagrange.full_from_reduced(jnp.array([1.5, -0.6, 0.4, -0.8]), g, pose=(0.2, -0.1, 0.7))
    t = 0.4
    lam = jax.jit(lagrange.multipliers)(t, y, g, ROTOR)
    q, qdot = y[: N + 3], y[N + 3 :]
    qddot, _ = jax.jit(lagrange.accelerations)(t, q, qdot, g, ROTOR)

    def coms(q):
        p = lagrange.positions(q, g)
        return jnp.concatenate([p["G0"][None], p["coms"]])

    # second derivative of the centres of mass along (qdot, qddot)
    vel = lambda q, qd: jax.jvp(coms, (q,), (qd,))[1]  # noqa: E731
    acc = jax.jvp(lambda q, qd: vel(q, qd), (q, qdot), (qdot, qddot))[1]
    masses = jnp.concatenate([g.m0[None], g.m])
    n = mlvjax.model.normals(q[2], q[3:])
    np.testing.assert_allclose(
        jnp.sum(lam[:, None] * n, 0), jnp.sum(masses[:, None] * acc, 0), atol=1e-12
    )


@pytest.mark.slow
def test_general_form_batches_and_differentiates():
    g = mlvjax.GeneralVehicle.from_vehicle(random_vehicle(1, seed=2), d0=0.4, L=[2.5])
    y0 = np.array([[1.0, 0.2, 0.3], [2.0, -0.1, -0.4]])
    batch = mlvjax.simulate(
        g,
        ROTOR,
        y0,
        5.0,
        form=mlvjax.GeneralForm(),
        settings=mlvjax.SolverSettings(rtol=1e-11, atol=1e-12),
    )
    for i in range(2):
        one = mlvjax.simulate(
            g,
            ROTOR,
            y0[i],
            5.0,
            form=mlvjax.GeneralForm(),
            settings=mlvjax.SolverSettings(rtol=1e-11, atol=1e-12),
        )
        np.testing.assert_allclose(batch.ys[i], one.ys, rtol=1e-9)

    def final_v1(d0):
        gd = mlvjax.GeneralVehicle.from_vehicle(g.vehicle(), d0=d0, L=g.L)
        return mlvjax.simulate(
            gd,
            ROTOR,
            y0[0],
            5.0,
            form=mlvjax.GeneralForm(),
            settings=mlvjax.SolverSettings(rtol=1e-12, atol=1e-12),
        ).v1[-1]

    h = 1e-5
    fd = (float(final_v1(0.4 + h)) - float(final_v1(0.4 - h))) / (2 * h)
    assert float(jax.grad(final_v1)(0.4)) == pytest.approx(fd, rel=1e-6)


def test_general_vehicle_bounds():
    v = random_vehicle(2, seed=0)
    with pytest.raises(ValueError, match="d0 must be >= 0"):
        mlvjax.GeneralVehicle.from_vehicle(v, d0=-0.1)
    with pytest.raises(ValueError, match="c_i <= L_i"):
        mlvjax.GeneralVehicle.from_vehicle(v, L=0.5 * np.asarray(v.c))
    with pytest.raises(ValueError, match="L must have length N = 2"):
        mlvjax.GeneralVehicle.from_vehicle(v, L=[1.0])


def kane_rates(N, params, state, kdot_value):
    """(v1', omega', phi') by sympy's KanesMethod with dependent speeds: bodies, points and
    skate constraints from geometry, independent speeds (x', psi'), the rotor as a torque
    -kdot on the sleigh (the Euler-Lagrange term of k(t) psi')."""
    t = me.dynamicsymbols._t
    q = me.dynamicsymbols(f"x y psi phi1:{N + 1}")
    u = me.dynamicsymbols(f"ux uy upsi uphi1:{N + 1}")
    x, y, psi, phis = q[0], q[1], q[2], q[3:]
    m0, I0, a0 = params["m0"], params["I0"], params["a0"]
    kd = sm.symbols("kdot")
    Nf = me.ReferenceFrame("N")
    O = me.Point("O")
    O.set_vel(Nf, 0)
    S = Nf.orientnew("S", "Axis", (psi, Nf.z))
    C = O.locatenew("C", x * Nf.x + y * Nf.y)
    G0 = C.locatenew("G0", a0 * S.x)
    frames = [S]
    bodies = [me.RigidBody("sleigh", G0, S, m0, (me.inertia(S, 0, 0, I0), G0))]
    wheels = [C]
    H = C.locatenew("H0", -params["d0"] * S.x)
    for i in range(N):
        F = Nf.orientnew(f"F{i}", "Axis", (psi + phis[i], Nf.z))
        c, a, L = params["c"][i], params["a"][i], params["L"][i]
        W = H.locatenew(f"W{i}", -c * F.x)
        G = H.locatenew(f"G{i}", -a * F.x)
        bodies.append(
            me.RigidBody(f"t{i}", G, F, params["m"][i], (me.inertia(F, 0, 0, params["I"][i]), G))
        )
        frames.append(F)
        wheels.append(W)
        H = H.locatenew(f"H{i + 1}", -L * F.x)
    kd_eqs = [qi.diff(t) - ui for qi, ui in zip(q, u)]
    subs_qd = {qi.diff(t): ui for qi, ui in zip(q, u)}
    for B in bodies:
        B.masscenter.set_vel(Nf, B.masscenter.pos_from(O).dt(Nf).subs(subs_qd))
    cons = []
    for W, F in zip(wheels, frames):
        vW = W.pos_from(O).dt(Nf).subs(subs_qd)
        cons.append(sm.simplify(vW.dot(F.y)))
    # frames' angular velocities in terms of u
    for F in frames:
        F.set_ang_vel(Nf, F.ang_vel_in(Nf).subs(subs_qd))
    u_ind = [u[0], u[2]]
    u_dep = [u[1]] + list(u[3:])
    KM = me.KanesMethod(
        Nf, q_ind=q, u_ind=u_ind, u_dependent=u_dep, kd_eqs=kd_eqs, velocity_constraints=cons
    )
    loads = [
        (S, -kd * Nf.z)
    ]  # the rotor: d/dt (k psi') = kdot psi'' ... torque -kdot on the sleigh
    KM.kanes_equations(bodies, loads)
    Mf, ff = KM.mass_matrix_full, KM.forcing_full
    xv, yv, psiv, phiv, v1, om, phidot = state
    vals = {x: xv, y: yv, psi: psiv, kd: kdot_value}
    vals.update({p: val for p, val in zip(phis, phiv)})
    vals.update({u[0]: float(v1 * np.cos(psiv)), u[1]: float(v1 * np.sin(psiv)), u[2]: om})
    vals.update({ui: val for ui, val in zip(u[3:], phidot)})
    M = np.array(Mf.subs(vals).evalf(), dtype=float)
    f = np.array(ff.subs(vals).evalf(), dtype=float).ravel()
    rates = np.linalg.solve(M, f)
    n_q = N + 3
    ud = dict(zip(KM.u, rates[n_q:]))
    return np.array([ud[u[0]] * np.cos(psiv) + ud[u[1]] * np.sin(psiv), ud[u[2]], *rates[3:n_q]])


@pytest.mark.parametrize(
    "N, d0, stretch",
    [
        pytest.param(1, 0.0, 2.0, marks=pytest.mark.slow),
        pytest.param(2, 0.0, 2.0, marks=pytest.mark.slow),
        pytest.param(2, 0.35, 2.6, marks=pytest.mark.slow),
    ],
)
def test_sympy_kanes_method_agrees(N, d0, stretch):
    """KanesMethod with dependent speeds, from the same geometry written in sympy's
    vector language, against the reduced equations (paper geometry) and the autodiff
    Lagrange-d'Alembert model (also without B1 and C1: d0 > 0, L = stretch * c)."""
    v = random_vehicle(N, seed=N)
    g = mlvjax.GeneralVehicle.from_vehicle(v, d0=d0, L=stretch * np.asarray(v.c))
    params = {
        k: np.asarray(getattr(g, k)).tolist()
        for k in ("m0", "I0", "a0", "m", "I", "a", "c", "L", "d0")
    }
    rotor = mlvjax.FourierRotor(period=2.0, sin=[1.0])
    y = jnp.asarray(np.array([1.3, -0.4] + [0.5, -0.7][:N]))
    f = np.asarray(lagrange.general_vector_field(0.2, y, g, rotor))
    # Python floats: sympy 1.12 (the lowest tested) reads a NumPy 2 scalar by its repr
    state = (0.1, -0.2, 0.3, np.asarray(y[2:]).tolist(), float(y[0]), float(y[1]), f[2:].tolist())
    kane = kane_rates(N, params, state, float(rotor.kdot(0.2)))
    np.testing.assert_allclose(kane, f, rtol=1e-10, atol=1e-12)
    if d0 == 0.0 and stretch == 2.0:
        np.testing.assert_allclose(
            kane, mlvjax.reduced_vector_field(0.2, y, v, rotor), rtol=1e-10, atol=1e-12
        )
