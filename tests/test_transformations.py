"""``simulate`` under JAX's transformations takes the engine of a plain call: ``jax.jit``
gives the plain call's numbers bit for bit, ``jax.vmap`` a batch's, and ``jax.grad`` by
default (the ensemble engine's discrete adjoint, through final and saved states) equals
central differences, diffrax's reverse mode and the forward mode of the same solve, on
every form."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_states, random_vehicle

import mlvjax
from mlvjax.model import energy_level, lagrange
from mlvjax.model.presets import fig7_rotor, fig7_vehicle

TIGHT = mlvjax.SolverSettings(rtol=1e-12, atol=1e-14)
DIFFRAX = mlvjax.BatchSettings(engine=mlvjax.DiffraxEngine())


def test_jit_and_vmap_take_the_engine_of_a_plain_call():
    """Under jit the batch is the plain call's, bit for bit (the same engine, the same
    sorted chunks, sharded alike); vmap of a one-trajectory call gives the batch's to
    rounding, and its step counts."""
    vehicle, rotor, y0 = fig7_vehicle(), fig7_rotor(), random_states(12, 1, v_max=3.0)
    ts = np.linspace(0.0, 10.0, 6)
    plain = mlvjax.simulate(vehicle, rotor, y0, 10.0, saveat=ts)
    jitted = jax.jit(lambda y: mlvjax.simulate(vehicle, rotor, y, 10.0, saveat=ts))(y0)
    np.testing.assert_array_equal(np.asarray(jitted.ys), np.asarray(plain.ys))
    np.testing.assert_array_equal(np.asarray(jitted.num_steps), np.asarray(plain.num_steps))
    mapped = jax.vmap(lambda y: mlvjax.simulate(vehicle, rotor, y, 10.0, saveat=ts).ys)(y0)
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(plain.ys), rtol=1e-12, atol=1e-12)


def test_a_sharded_gradient_has_no_collective():
    """jax.grad of a batch over the devices traces the sharded program (shard_map), and the
    shared vehicle's and rotor's cotangents are summed outside it: no psum, a rendezvous of
    all devices that XLA's CPU runtime aborts after 40 s when one device's backward pass
    runs that much longer (tests/test_sharding.py checks the gradient's values on 4
    devices, in the slow run)."""
    if len(jax.devices()) < 2:
        pytest.skip("one JAX device")
    y0 = random_states(4, 5, v_max=3.0)

    def total(vehicle, rotor):
        return jnp.sum(mlvjax.simulate(vehicle, rotor, y0, 2.0).v1[..., -1])

    jaxpr = str(jax.make_jaxpr(jax.grad(total, argnums=(0, 1)))(fig7_vehicle(), fig7_rotor()))
    assert "shard_map" in jaxpr and "psum" not in jaxpr


def _problem(name):
    """(vehicle, rotor, y0, t1, form, kinematics, saveat) of a small solve of each form."""
    ts = np.linspace(0.0, 4.0, 5)
    rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=[1.0], cos=[0.2])
    y0 = random_states(3, 2, v_max=3.0)
    if name == "phi":
        return fig7_vehicle(), rotor, y0, 4.0, mlvjax.PhiForm(), False, ts
    if name == "pose":
        return fig7_vehicle(), rotor, y0, 4.0, mlvjax.PhiForm(), True, ts
    if name == "theta":
        theta = np.concatenate([y0[:, :2], np.asarray(mlvjax.theta_from_phi(y0[:, 2:]))], axis=1)
        return fig7_vehicle(), rotor, theta, 4.0, mlvjax.ThetaForm(), False, ts
    if name == "tangent":
        return (
            fig7_vehicle(),
            rotor,
            mlvjax.solve.tangent_state(y0),
            2.0,
            mlvjax.solve.TangentForm(),
            False,
            ts / 2,
        )
    general = mlvjax.GeneralVehicle.from_vehicle(random_vehicle(2, seed=3), d0=0.3)
    if name == "general":
        return general, rotor, y0, 4.0, mlvjax.GeneralForm(), False, ts
    if name == "full":
        full0 = np.stack([np.asarray(lagrange.full_from_reduced(y, general)) for y in y0])
        return general, rotor, full0, 2.0, mlvjax.FullForm(alpha=1.0), False, ts / 2
    assert name == "energy"
    el0 = np.stack([np.asarray(energy_level.to_energy_level(y, fig7_vehicle())) for y in y0])
    return fig7_vehicle(), mlvjax.ZeroRotor(), el0, 4.0, mlvjax.EnergyForm(), False, ts


# ~40 s a form (four gradient programs each): the default run checks the default gradient
# against central differences in both modes (test_design) and through saves against central
# differences and forward mode (test_ensemble::test_gradient_through_saves)
@pytest.mark.slow
@pytest.mark.parametrize("name", ["phi", "pose", "theta", "tangent", "general", "full", "energy"])
def test_default_gradient_through_saves_on_every_form(name):
    """jax.grad of a loss over every saved state (and so the final one) in y0 and, where the
    rotor turns, its coefficients: the default path (the ensemble engine's discrete adjoint)
    equals central differences to 1e-6, diffrax's reverse mode to 1e-6 (the two engines'
    steps agree to the tolerance, not bit for bit) and the forward mode of the same solve
    (``diffrax.ForwardMode()``: the same steps) to 1e-9."""
    vehicle, rotor, y0, t1, form, kinematics, ts = _problem(name)
    weights = jnp.linspace(0.5, 1.5, ts.shape[0])[:, None]

    def loss(y0, rotor, settings=TIGHT, batch=mlvjax.BatchSettings()):
        sol = mlvjax.simulate(
            vehicle,
            rotor,
            y0,
            t1,
            saveat=ts,
            form=form,
            kinematics=kinematics,
            settings=settings,
            batch=batch,
        )
        return jnp.sum(weights * jnp.sin(sol.ys))

    turns = not isinstance(rotor, mlvjax.ZeroRotor)
    argnums = (0, 1) if turns else 0
    g = jax.grad(loss, argnums=argnums)(y0, rotor)
    g_dfx = jax.grad(lambda y, r: loss(y, r, batch=DIFFRAX), argnums=argnums)(y0, rotor)
    g_y0, g_dfx_y0 = (g[0], g_dfx[0]) if turns else (g, g_dfx)
    np.testing.assert_allclose(g_y0, g_dfx_y0, rtol=1e-6, atol=1e-9)
    if turns:
        np.testing.assert_allclose(g[1].sin, g_dfx[1].sin, rtol=1e-6)
    h, e = 1e-5, np.zeros_like(y0)
    e[1, 0] = 1.0
    fd = (loss(y0 + h * e, rotor) - loss(y0 - h * e, rotor)) / (2 * h)
    assert float(g_y0[1, 0]) == pytest.approx(float(fd), rel=1e-6, abs=1e-9)
    forward = TIGHT.replace(adjoint=diffrax.ForwardMode())
    tangent = jax.jvp(lambda y: loss(y, rotor, settings=forward), (y0,), (e,))[1]
    assert float(g_y0[1, 0]) == pytest.approx(float(tangent), rel=1e-9, abs=1e-12)


def _final_speeds():
    """(final: y -> the sum of v1(3) over 4 states from y, those states, a tangent on one of
    their entries)."""
    vehicle, rotor, y0 = fig7_vehicle(), fig7_rotor(), random_states(4, 3, v_max=3.0)

    def final(y, settings=mlvjax.SolverSettings(), batch=mlvjax.BatchSettings()):
        return jnp.sum(mlvjax.simulate(vehicle, rotor, y, 3.0, settings=settings, batch=batch).v1)

    e = np.zeros_like(y0)
    e[2, 1] = 1.0
    return final, y0, e


def test_jvp_through_reverse_mode_names_the_setting():
    """jax.jvp through a solve differentiated in reverse mode (the default adjoint) is a
    ValueError naming ``SolverSettings(adjoint=diffrax.ForwardMode())``, on either engine
    (inside an outer ``jax.jit`` the jvp transforms the traced program after simulate has
    returned, and JAX's own TypeError for a custom VJP is what remains, as for diffrax)."""
    final, y0, e = _final_speeds()
    for fn in (final, lambda y: final(y, batch=DIFFRAX)):
        with pytest.raises(ValueError, match=r"adjoint=diffrax\.ForwardMode\(\)"):
            jax.jvp(fn, (y0,), (e,))
    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(jax.jit(final), (y0,), (e,))


# ~15 s (forward and reverse mode compiled): the default run compares both modes with
# central differences in test_design::test_gradient_matches_central_differences
@pytest.mark.slow
def test_forward_mode_equals_reverse_mode():
    """With ``SolverSettings(adjoint=diffrax.ForwardMode())`` the ensemble engine's jvp
    equals its reverse mode."""
    final, y0, e = _final_speeds()
    forward = mlvjax.SolverSettings(adjoint=diffrax.ForwardMode())
    tangent = jax.jvp(lambda y: final(y, settings=forward), (y0,), (e,))[1]
    assert float(tangent) == pytest.approx(float(jax.grad(final)(y0)[2, 1]), rel=1e-10)
