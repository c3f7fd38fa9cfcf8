"""The ensemble engine against diffrax's vmapped solve: same tableau, same controller rule,
so the same answers to the tolerance, the same result codes and (nearly) the same steps."""

import warnings

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_states, random_vehicle

import mlvjax
from mlvjax.model import energy_level, lagrange
from mlvjax.model.presets import fig7_rotor, fig7_vehicle

ENSEMBLE = mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(chunk_size=32))
DIFFRAX = mlvjax.BatchSettings(engine=mlvjax.DiffraxEngine(chunk_size=32))


def _both(vehicle, rotor, y0, t1, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mlvjax.SolveFailedWarning)
        return (
            mlvjax.simulate(vehicle, rotor, y0, t1, batch=ENSEMBLE, **kw),
            mlvjax.simulate(vehicle, rotor, y0, t1, batch=DIFFRAX, **kw),
        )


def _assert_agree(a, b, v1_rtol=1e-7, atol=1e-7):
    np.testing.assert_array_equal(np.asarray(a.result), np.asarray(b.result))
    reached_a, reached_b = np.isfinite(np.asarray(a.v1)), np.isfinite(np.asarray(b.v1))
    if np.all(np.asarray(b.result) == 0):
        np.testing.assert_array_equal(np.asarray(a.ts), np.asarray(b.ts))
    else:  # a lane stopped by max_steps next to a save time may reach it in one engine only
        differs = np.any(reached_a != reached_b, axis=-1)
        assert np.count_nonzero(differs) <= max(2, 0.05 * differs.size)
        assert np.all(np.abs(reached_a.sum(-1) - reached_b.sum(-1)) <= 1)
    both = reached_a & reached_b
    np.testing.assert_array_equal(np.asarray(a.ts)[both], np.asarray(b.ts)[both])
    ya, yb = np.asarray(a.v1), np.asarray(b.v1)
    np.testing.assert_allclose(ya[both], yb[both], rtol=v1_rtol)
    sa, sb = np.asarray(a.ys), np.asarray(b.ys)
    assert np.all(np.isinf(sa[~reached_a])) and np.all(np.isfinite(sa[reached_a]))
    np.testing.assert_allclose(sa[both], sb[both], rtol=1e-6, atol=atol)
    # the same steps up to rounding in the stage sums
    steps_a, steps_b = np.asarray(a.num_steps), np.asarray(b.num_steps)
    assert np.all(np.abs(steps_a - steps_b) <= 0.01 * steps_b + 3)


# the theta form on the ensemble engine: test_simulate's phi-theta agreement in the default run
@pytest.mark.parametrize(
    "form", [mlvjax.PhiForm(), pytest.param(mlvjax.ThetaForm(), marks=pytest.mark.slow)]
)
def test_reduced_forms_agree(form):
    vehicle = fig7_vehicle()
    y0 = random_states(64)
    if isinstance(form, mlvjax.ThetaForm):
        y0 = np.concatenate([y0[:, :2], np.asarray(mlvjax.theta_from_phi(y0[:, 2:]))], axis=1)
    a, b = _both(vehicle, fig7_rotor(), y0, 60.0, form=form, saveat=np.linspace(0.0, 60.0, 9))
    _assert_agree(a, b)
    assert np.all(np.asarray(a.result) == 0)


@pytest.mark.slow
def test_general_and_full_forms_agree():
    g = mlvjax.GeneralVehicle.from_vehicle(random_vehicle(2, seed=3), d0=0.3)
    y0 = random_states(24, seed=1, v_max=2.0)
    rotor = mlvjax.FourierRotor(period=3.0, sin=[0.4])
    _assert_agree(*_both(g, rotor, y0, 20.0, form=mlvjax.GeneralForm(), saveat=[5.0, 20.0]))
    full0 = np.stack([np.asarray(lagrange.full_from_reduced(y, g)) for y in y0[:8]])
    _assert_agree(*_both(g, rotor, full0, 5.0, form=mlvjax.FullForm(alpha=1.0)), atol=1e-6)


@pytest.mark.slow  # the energy form is solved by the default engine in test_theory too
def test_energy_form_agrees():
    v = fig7_vehicle()
    el0 = np.stack(
        [np.asarray(energy_level.to_energy_level(y, v)) for y in random_states(32, seed=2)]
    )
    _assert_agree(
        *_both(
            v,
            mlvjax.ZeroRotor(),
            el0,
            30.0,
            form=mlvjax.EnergyForm(),
            saveat=np.linspace(0.0, 30.0, 4),
        )
    )


def test_failures_agree_and_are_marked():
    """A batch where max_steps stops some lanes: the same lanes fail with the same code,
    unreached saves are inf in both, the reached ones agree."""
    a, b = _both(
        fig7_vehicle(),
        fig7_rotor(),
        random_states(128, seed=4, v_max=10.0),
        50.0,
        saveat=np.linspace(0.0, 50.0, 6),
        settings=mlvjax.SolverSettings(max_steps=900),
    )
    codes = np.asarray(a.result)
    assert 0 < np.count_nonzero(codes) < codes.size
    _assert_agree(a, b)
    assert np.all(np.isinf(np.asarray(a.ys)[codes != 0, -1]))


def test_kinematics_t0_and_batched_rotor_and_vehicle():
    vehicles = mlvjax.Vehicle(
        m0=[1.0, 1.5], I0=1.0, a0=0.5, m=[1.0, 1.0], I=[0.5, 0.5], a=[0.4, 0.4], c=[1.0, 1.2]
    )
    rotor = mlvjax.FourierRotor(period=[2.0, 3.0, 4.0], sin=[[1.0], [0.5], [0.2]])
    y0 = random_states(3 * 2, seed=5).reshape(3, 2, 4)
    save = diffrax.SaveAt(t0=True, ts=np.array([1.0, 7.5]), t1=True)
    a, b = _both(vehicles, _column(rotor), y0, 15.0, saveat=save, kinematics=True)
    assert a.ys.shape == (3, 2, 4, 7)
    _assert_agree(a, b)


def _column(rotor):
    """A (3,) batched rotor as shape (3, 1), broadcasting against a (2,) vehicle batch."""
    return jax.tree.map(lambda x: x[:, None] if x.ndim == 1 else x[:, None, :], rotor)


def test_dopri5_runs_on_the_engine():
    settings = mlvjax.SolverSettings(solver=diffrax.Dopri5())
    _assert_agree(
        *_both(
            fig7_vehicle(),
            fig7_rotor(),
            random_states(40, seed=6),
            60.0,
            settings=settings,
            saveat=[10.0, 60.0],
        )
    )


def test_sorting_and_chunking_do_not_change_results():
    """The engine sorts a batch by initial speed before chunking: a permuted batch gives the
    permuted answers, and another chunk size in two calls the same answers (lanes are
    independent; the last call padded)."""
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    y0 = random_states(200, seed=7, v_max=10.0)
    perm = np.random.default_rng(0).permutation(200)
    a = mlvjax.simulate(vehicle, rotor, y0, 40.0, batch=ENSEMBLE)
    b = mlvjax.simulate(
        vehicle,
        rotor,
        y0[perm],
        40.0,
        batch=mlvjax.BatchSettings(
            engine=mlvjax.EnsembleEngine(chunk_size=48), max_batch_per_call=100
        ),
    )
    np.testing.assert_allclose(np.asarray(a.ys)[perm], np.asarray(b.ys), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(a.num_steps)[perm], np.asarray(b.num_steps))


def _page_chunk_problem():
    """512 states and a rotor batched alike: one chunk of 512 float64 lanes (rows of whole
    4 KiB pages, which the engine pads by 8 lanes) against chunks of 500 (not padded)."""
    from mlvjax.solve._engines import _alias_padding

    assert _alias_padding(512, 8) == 8 and _alias_padding(500, 8) == 0
    y0 = random_states(512, seed=11, v_max=10.0)
    amp = jnp.linspace(0.5, 1.5, 512)[:, None]

    def final(y0, amp, chunk):
        rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=amp)
        batch = mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(chunk_size=chunk))
        return mlvjax.simulate(fig7_vehicle(), rotor, y0, 3.0, batch=batch)

    return y0, amp, final


@pytest.mark.slow  # ~13 s: a batch of 512 lanes solved in two layouts
def test_a_chunk_padded_off_whole_pages_gives_each_lanes_own_result():
    """The padding lanes (copies of the chunk's last, lane-batched arguments included) are
    dropped: every trajectory's state, steps and result equal an unpadded chunk's."""
    y0, amp, final = _page_chunk_problem()
    padded, plain = final(y0, amp, 512), final(y0, amp, 500)
    np.testing.assert_allclose(padded.ys, plain.ys, rtol=1e-13, atol=1e-14)
    np.testing.assert_array_equal(padded.num_steps, plain.num_steps)
    np.testing.assert_array_equal(padded.result, plain.result)


@pytest.mark.slow
def test_a_chunk_padded_off_whole_pages_gives_each_lanes_own_gradient():
    """The padding lanes get no cotangent: the gradient of a loss over the batch, in y0 and
    the batched rotor, equals an unpadded chunk's."""
    y0, amp, final = _page_chunk_problem()

    def loss(y0, amp, chunk):
        return jnp.sum(final(y0, amp, chunk).v1[..., -1] ** 2)

    g_padded = jax.grad(loss, argnums=(0, 1))(y0, amp, 512)
    g_plain = jax.grad(loss, argnums=(0, 1))(y0, amp, 500)
    for a, b in zip(g_padded, g_plain):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-13)


@pytest.mark.slow  # ~13 s: batched vehicles against single ones are in test_simulate's default run
def test_a_shared_vehicle_solves_as_its_copies_in_every_lane():
    """One concrete vehicle for a batch is shared by the lanes (not copied to each); the
    batch ends where it ends with the vehicle copied to every trajectory (a batched vehicle,
    one copy per lane), with the same steps, forward and under jit in y(0)."""
    from mlvjax._batching import broadcast_batch

    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    y0 = random_states(64, seed=5, v_max=10.0)
    copies = broadcast_batch(vehicle, (64,))
    a = mlvjax.simulate(vehicle, rotor, y0, 20.0, batch=ENSEMBLE)
    b = mlvjax.simulate(copies, rotor, y0, 20.0, batch=ENSEMBLE)
    np.testing.assert_allclose(np.asarray(a.ys), np.asarray(b.ys), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(a.num_steps), np.asarray(b.num_steps))
    c = jax.jit(lambda y: mlvjax.simulate(vehicle, rotor, y, 20.0, batch=ENSEMBLE).ys)(y0)
    np.testing.assert_array_equal(np.asarray(a.ys), np.asarray(c))


@pytest.mark.slow  # ~10 s: a jitted batch equal to the plain one is test_transformations' first
def test_traced_batches_are_sorted_as_concrete_ones():
    """Under jit in the initial states (a traced batch, as in a gradient in y(0)) the batch
    is sorted by the same difficulty in the program: the placement equals numpy's, chunk
    for chunk and device for device (every lane in another slot would cost lockstep steps,
    not values), and the jitted solve gives the concrete one's numbers."""
    from mlvjax._batching import take
    from mlvjax.solve._simulate import _placement

    order = np.random.default_rng(1).permutation(1000)
    for n_dev, n_chunks in ((1, 4), (2, 2), (4, 3)):
        concrete = _placement(1000, 1024 * n_dev * n_chunks // 4, 256, n_dev, n_chunks, order)
        traced = jax.jit(
            lambda o: _placement(1000, 1024 * n_dev * n_chunks // 4, 256, n_dev, n_chunks, o)
        )(jnp.asarray(order))
        for want, got in zip(concrete, traced):
            np.testing.assert_array_equal(np.asarray(got), want)
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    y0 = random_states(100, seed=3, v_max=10.0)
    a = mlvjax.simulate(vehicle, rotor, y0, 20.0, batch=ENSEMBLE)
    b = jax.jit(lambda y: mlvjax.simulate(vehicle, rotor, y, 20.0, batch=ENSEMBLE))(y0)
    np.testing.assert_array_equal(np.asarray(a.ys), np.asarray(b.ys))
    np.testing.assert_array_equal(np.asarray(a.num_steps), np.asarray(b.num_steps))
    # concrete states gathered by a traced placement (jit in the rotor alone: newer JAX
    # keeps the states concrete inside the trace)
    index = np.random.default_rng(2).permutation(100)[:10]
    np.testing.assert_array_equal(jax.jit(lambda i: take(y0, i))(jnp.asarray(index)), y0[index])


def test_gradient_through_saves():
    """A cotangent on the saves at ts enters the discrete adjoint at the step that made each
    save (through the VJP of its dense interpolation): the gradient of a loss over the saves
    and the final state equals central differences, and the forward mode of the
    forward-only solve (an ordinary while loop); the saves are the forward-only solve's, bit
    for bit (the engine alone, on a forced oscillator whose lanes have their own a, b, saves
    at t0 and between steps, several in one step)."""
    from mlvjax.solve import _ensemble

    def vf(t, y, ab):
        return jnp.stack([y[1], -ab[0] * y[0] - ab[1] * y[1] + jnp.cos(t)])

    ab = jnp.asarray([[4.0, 0.1], [9.0, 0.3], [1.0, 0.05]])
    y0 = jnp.asarray([[1.0, 0.0], [0.0, 2.0], [0.5, 0.5]])
    settings = mlvjax.SolverSettings(rtol=1e-11, atol=1e-13)
    ts = jnp.concatenate([jnp.zeros(1), jnp.linspace(0.01, 0.03, 3), jnp.linspace(1.0, 30.0, 9)])
    saves = diffrax.SaveAt(ts=ts, t1=True)
    weights = jnp.linspace(0.5, 1.5, ts.shape[0] + 1)[None, :, None]

    def loss(ab, y0=y0):
        ys = _ensemble.solve_final(vf, settings, (ab,), (0,), y0, 0.0, 30.0, saveat=saves).ys
        return jnp.sum(weights * ys**2)

    def lanes(ab, y0):
        return _ensemble.solve_lanes(vf, settings, (ab,), (0,), y0, 0.0, 30.0, saves).ys

    def forward_loss(ab, y0):
        return jnp.sum(weights * lanes(ab, y0) ** 2)

    # jitted: eagerly, each call would compile its while loops again, and every operation
    # around them as a program of its own
    g_ab, g_y0 = jax.jit(jax.grad(loss, argnums=(0, 1)))(ab, y0)
    saved = jax.jit(
        lambda ab, y0: (
            _ensemble.solve_final(vf, settings, (ab,), (0,), y0, 0.0, 30.0, saveat=saves).ys
        )
    )
    np.testing.assert_array_equal(saved(ab, y0), jax.jit(lanes)(ab, y0))

    def value(ab):  # the loss, from the saves' program
        return np.sum(np.asarray(weights) * np.asarray(saved(ab, y0)) ** 2)

    tangent = jax.jit(lambda ab, y0, e_ab, e_y0: jax.jvp(forward_loss, (ab, y0), (e_ab, e_y0))[1])
    h, no_ab, no_y0 = 1e-6, jnp.zeros_like(ab), jnp.zeros_like(y0)
    for i, j in ((0, 0), (1, 1), (2, 0)):
        e = no_ab.at[i, j].set(1.0)
        fd = (value(ab + h * e) - value(ab - h * e)) / (2 * h)
        assert float(g_ab[i, j]) == pytest.approx(float(fd), rel=1e-6)
        assert float(g_ab[i, j]) == pytest.approx(float(tangent(ab, y0, e, no_y0)), rel=1e-8)
    e = no_y0.at[1, 0].set(1.0)
    assert float(g_y0[1, 0]) == pytest.approx(float(tangent(ab, y0, no_ab, e)), rel=1e-8)


def test_a_driven_field_takes_its_drive_once_a_step():
    """A vector field whose last argument enters through a function of time alone (a rotor
    through k'(t): ``Driven``) is solved with the drive evaluated at a step's stage times in
    one operation: the same solution as the field evaluated stage by stage, from a program
    with the drive's code once in its loop instead of once a stage (a forced oscillator
    driven by a 12-harmonic Fourier series, lanes with their own a, b)."""
    from mlvjax.solve import _ensemble

    def drive(t, rotor):
        return rotor.kdot(t)

    def rates(d, y, ab):
        return jnp.stack([y[1], -ab[:, 0] * y[0] - ab[:, 1] * y[1] + d])

    driven = _ensemble.Driven(drive, rates)
    rotor = mlvjax.FourierRotor(2.0, cos=jnp.linspace(0.1, 1.2, 12), sin=jnp.linspace(1.0, 0.1, 12))
    ab = jnp.asarray([[4.0, 0.1], [9.0, 0.3], [1.0, 0.05]])
    y0 = jnp.asarray([[1.0, 0.0], [0.0, 2.0], [0.5, 0.5]])
    settings = mlvjax.SolverSettings(rtol=1e-10, atol=1e-12)
    saves = diffrax.SaveAt(ts=jnp.linspace(0.0, 10.0, 6))

    def lane(t, y, ab, rotor):  # one lane's field, for the first step
        return jnp.stack([y[1], -ab[0] * y[0] - ab[1] * y[1] + rotor.kdot(t)])

    def solve(rows):
        def run(ab, y0):
            out = _ensemble.solve_lanes(
                lane, settings, (ab, rotor), (0, None), y0, 0.0, 10.0, saves, rows_vf=rows
            )
            return out.ys, out.num_steps

        return run

    stagewise = lambda t, y, ab, rotor: driven(t, y, ab, rotor)  # noqa: E731
    (ys_d, n_d), (ys_s, n_s) = (jax.jit(solve(rows))(ab, y0) for rows in (driven, stagewise))
    np.testing.assert_array_equal(np.asarray(n_d), np.asarray(n_s))
    # the drive in one operation rounds apart from the drive in each stage
    np.testing.assert_allclose(np.asarray(ys_d), np.asarray(ys_s), rtol=1e-9, atol=1e-9)

    def size(rows):  # the equations of the solve's jaxpr, nested ones included
        def count(jaxpr):
            return sum(
                1 + sum(count(j) for j in jax.extend.core.jaxprs_in_params(e.params))
                for e in jaxpr.eqns
            )

        return count(jax.make_jaxpr(solve(rows))(ab, y0).jaxpr)

    assert size(driven) < 0.8 * size(stagewise)


def test_engine_choice():
    """One choice point: by default the ensemble engine wherever it supports the solve
    (concrete or traced), diffrax where it does not; an engine named that cannot run a
    solve says why."""
    from mlvjax.solve import choose_engine

    form, plain, t1 = mlvjax.PhiForm(), mlvjax.SolverSettings(), diffrax.SaveAt(t1=True)
    implicit = mlvjax.SolverSettings(solver=diffrax.Kvaerno5())
    assert isinstance(choose_engine(None, plain, t1, form), mlvjax.EnsembleEngine)
    forward = plain.replace(adjoint=diffrax.ForwardMode())
    assert isinstance(choose_engine(None, forward, t1, form), mlvjax.EnsembleEngine)
    for settings, saveat in (
        (implicit, t1),
        (plain, diffrax.SaveAt(steps=True)),
        (plain.replace(adjoint=diffrax.BacksolveAdjoint()), t1),
    ):
        assert isinstance(choose_engine(None, settings, saveat, form), mlvjax.DiffraxEngine)
    vehicle, rotor, y0 = fig7_vehicle(), fig7_rotor(), random_states(8)
    with pytest.raises(
        ValueError, match="EnsembleEngine cannot run this solve: the solver Kvaerno5"
    ):
        mlvjax.simulate(vehicle, rotor, y0, 1.0, settings=implicit, batch=ENSEMBLE)
    with pytest.raises(ValueError, match="saves at given times only"):
        mlvjax.simulate(vehicle, rotor, y0, 1.0, saveat=diffrax.SaveAt(steps=True), batch=ENSEMBLE)
    qr = mlvjax.solve.TangentForm(qr_interval=1.0)
    with pytest.raises(ValueError, match="DiffraxEngine cannot run this solve.*qr_interval"):
        mlvjax.simulate(
            vehicle, rotor, mlvjax.solve.tangent_state(y0, logs=True), 1.0, form=qr, batch=DIFFRAX
        )


def test_solution_to_xarray_labels_a_batch():
    y0 = random_states(3, seed=8)
    sol = mlvjax.simulate(
        fig7_vehicle(), fig7_rotor(), y0, 5.0, saveat=[0.0, 2.5, 5.0], kinematics=True
    )
    ds = sol.to_xarray()
    assert dict(ds.sizes) == {"trajectory": 3, "time": 3, "trailer": 2}
    np.testing.assert_array_equal(ds.time, [0.0, 2.5, 5.0])
    np.testing.assert_array_equal(ds.phi.values, np.asarray(sol.phi))
    np.testing.assert_array_equal(ds.psi.values, np.asarray(sol.psi))
    assert ds.phi.sel(trailer=2).dims == ("trajectory", "time")
    assert len(ds.to_dataframe()) == 3 * 3 * 2


def test_hold_changes_no_value_and_no_derivative():
    """``hold`` (x / 1 behind an optimization_barrier, which the discrete adjoint's step and
    the Fourier rotor's bases use to keep XLA from recomputing values) is the identity, bit
    for bit, on values (signed zeros, huge, inf and NaN included; not subnormals, which
    XLA's CPU runtime flushes to zero in all its arithmetic, x * 1 too) and under jit,
    grad, jvp and vmap."""
    from mlvjax._hold import hold

    x = jnp.asarray([-0.0, 2.3e-308, 1e308, -3.7, np.inf, np.nan, 2.5])
    y = x[::-1] * 0.5
    held_x, held_y = jax.jit(lambda a, b: hold(a, b))(x, y)
    for got, want in ((held_x, x), (held_y, y), (hold(x), x)):
        assert np.array_equal(np.asarray(got), np.asarray(want), equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))
    z = jnp.asarray([0.3, -1.2, 4.0])
    f = lambda a: jnp.sum(jnp.sin(a) * a)  # noqa: E731
    assert np.array_equal(jax.grad(lambda a: f(hold(a)))(z), jax.grad(f)(z))
    assert np.array_equal(
        jax.jvp(lambda a: f(hold(a)), (z,), (z[::-1],))[1], jax.jvp(f, (z,), (z[::-1],))[1]
    )
    assert np.array_equal(
        jax.vmap(jax.grad(lambda a: f(hold(a))))(z[:, None] * z),
        jax.vmap(jax.grad(f))(z[:, None] * z),
    )


def test_the_clip_floor_is_diffrax_s_chain_of_prevbefore():
    """The engine clips a step's end to t1 above the floor diffrax computes by 100 calls of
    equinox's prevbefore; its closed form gives the same floor bit for bit: over the whole
    exponent range, both signs, and where the chain is irregular (zero, subnormals, which
    prevbefore flushes, the smallest normals and the largest finite floats)."""
    from mlvjax.solve._ensemble import _prevbefore_chain, _t1_clip_floor

    fi = np.finfo(np.float64)
    near = [fi.tiny, fi.max, 5e-324, 1e-310]
    bits = [
        np.float64(x).view(np.int64) + k
        for x in near
        for k in (-150, -100, -99, -1, 0, 1, 99, 100, 101)
    ]
    edges = [
        np.int64(b).view(np.float64) for b in bits if 0 <= b < np.float64(np.inf).view(np.int64)
    ]
    rng = np.random.default_rng(0)
    drawn = rng.uniform(0.5, 1.0, 400) * 2.0 ** rng.integers(-1074, 1024, 400)
    t1 = np.concatenate([[0.0, 1.0, 200.0, np.inf], edges, drawn])
    t1 = jnp.asarray(np.concatenate([t1, -t1]))
    floor = np.asarray(jax.jit(jax.vmap(_t1_clip_floor))(t1))
    chain = np.asarray(jax.jit(jax.vmap(_prevbefore_chain))(t1))
    np.testing.assert_array_equal(floor.view(np.int64), chain.view(np.int64))
    one, one_chain = jax.jit(_t1_clip_floor), jax.jit(_prevbefore_chain)  # lax.cond, unbatched
    for x in (200.0, -3.5, 0.0, fi.tiny, 1e-310, fi.max):
        assert np.asarray(one(x)).view(np.int64) == np.asarray(one_chain(x)).view(np.int64)
    assert float(one(200.0)) == 200.0 - 100 * np.spacing(200.0)


@pytest.mark.slow
def test_discrete_adjoint_matches_diffrax_and_central_differences():
    """jax.grad of a function of simulate's final states by default runs the
    ensemble engine's discrete adjoint (sharded over the devices): it equals diffrax's
    reverse-mode gradient
    and central differences (at tight tolerances, so that the differences are accurate to
    1e-6), for rotor coefficients, the initial states and t1."""
    vehicle = fig7_vehicle()
    y0 = random_states(8, seed=9, v_max=3.0)
    tight = mlvjax.SolverSettings(rtol=1e-12, atol=1e-14)

    def loss(coef, y0=y0, t1=20.0, engine=None):
        rotor = mlvjax.FourierRotor(2 * np.pi, sin=coef[:2], cos=coef[2:])
        sol = mlvjax.simulate(
            vehicle, rotor, y0, t1, settings=tight, batch=mlvjax.BatchSettings(engine=engine)
        )
        return (sol.v1[:, -1] ** 2).sum()

    coef = np.array([1.0, 0.3, 0.2, -0.1])
    g = jax.grad(loss)(coef)
    g_diffrax = jax.grad(lambda c: loss(c, engine=mlvjax.DiffraxEngine()))(coef)
    np.testing.assert_allclose(g, g_diffrax, rtol=1e-6)
    h = 1e-5
    fd = [(loss(coef + h * e) - loss(coef - h * e)) / (2 * h) for e in np.eye(4)]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    g_y0 = jax.grad(lambda y: loss(coef, y0=y))(y0)
    e = np.zeros_like(y0)
    e[3, 0] = 1.0
    fd_y0 = (loss(coef, y0=y0 + h * e) - loss(coef, y0=y0 - h * e)) / (2 * h)
    assert float(g_y0[3, 0]) == pytest.approx(float(fd_y0), rel=1e-6)
    g_t1 = jax.grad(lambda t: loss(coef, t1=t))(20.0)  # the continuous cotangent
    fd_t1 = (loss(coef, t1=20.0 + 1e-4) - loss(coef, t1=20.0 - 1e-4)) / 2e-4
    assert float(g_t1) == pytest.approx(float(fd_t1), rel=1e-5)


@pytest.mark.slow  # three tape budgets compiled (~18 s); the default run's gradients use one
def test_adjoint_checkpoint_segments_do_not_change_the_gradient():
    """The discrete adjoint keeps the lane state every K ~ sqrt(max_steps) loop iterations
    and the steps of as many of the last segments as its tape holds; it replays the others
    from their checkpoints. A solve cut into some 16 segments (max_steps = 1024: K = 33),
    with no tape, with a tape of the last 3 segments (the others replayed, ring slots
    reused) and with a tape of them all, must give the gradient of the same solve in one
    segment (max_steps = 10^6: K = 1001): the same steps, so the same numbers (here for the
    engine alone, on a forced oscillator x'' = -a x - b x' + cos t whose lanes have their
    own a, b); and that gradient is the solve's (central differences), and its parts are
    the gradients in some of the arguments."""
    from mlvjax.solve import _ensemble

    def vf(t, y, ab):
        return jnp.stack([y[1], -ab[0] * y[0] - ab[1] * y[1] + jnp.cos(t)])

    def loss(ab, y0, max_steps, tape_bytes=0):
        settings = mlvjax.SolverSettings(max_steps=max_steps)
        ys = _ensemble.solve_final(
            vf, settings, (ab,), (0,), y0, 0.0, 30.0, tape_bytes=tape_bytes
        ).ys
        return jnp.sum(ys[:, -1, 0] ** 2 + ys[:, -1, 1])

    ab = jnp.asarray([[4.0, 0.1], [9.0, 0.3], [1.0, 0.05]])
    y0 = jnp.asarray([[1.0, 0.0], [0.0, 2.0], [0.5, 0.5]])
    settings = mlvjax.SolverSettings(max_steps=1024)
    steps = _ensemble.solve_final(vf, settings, (ab,), (0,), y0, 0.0, 30.0).num_steps
    assert 8 * 33 < int(np.max(steps)) < 1001
    grad = jax.grad(loss, argnums=(0, 1))
    segments, whole = grad(ab, y0, 1024), grad(ab, y0, 10**6)
    segment_bytes = 33 * 3 * (4 * 8 + 1)  # K lanes' (tp, dt, y, accepted)
    taped = [grad(ab, y0, 1024, tape_bytes) for tape_bytes in (3 * segment_bytes, 10**6)]
    for got in (segments, *taped):
        for g, want in zip(got, whole):
            np.testing.assert_allclose(g, want, rtol=1e-13, atol=1e-15)
    # a gradient in some of the arguments (the others then get no cotangents: symbolic
    # zeros) is that part of the whole gradient
    for argnum in (0, 1):
        part = jax.grad(loss, argnums=argnum)(ab, y0, 1024)
        np.testing.assert_allclose(part, segments[argnum], rtol=1e-13, atol=1e-15)
    h = 1e-6
    e = jnp.zeros_like(ab).at[1, 0].set(h)
    fd = (loss(ab + e, y0, 1024) - loss(ab - e, y0, 1024)) / (2 * h)
    assert float(whole[0][1, 0]) == pytest.approx(float(fd), rel=1e-5)


@pytest.mark.slow  # ~22 s: several chunk counts' adjoints compiled
def test_chunks_under_one_adjoint_equal_one_chunk():
    """A device's chunks solved one after the other under one custom VJP (``solve_final``'s
    n_chunks): every lane's saves and final state, and the gradient of a loss over them in
    the lane-batched argument (a, b), in the argument the lanes share (the forcing's
    frequency w: its cotangents summed over the chunks) and in y0, equal those of the same
    lanes as one chunk (the engine alone, on x'' = -a x - b x' + cos(w t))."""
    from mlvjax.solve import _ensemble

    def vf(t, y, ab, w):
        return jnp.stack([y[1], -ab[0] * y[0] - ab[1] * y[1] + jnp.cos(w * t)])

    ab = jnp.stack([jnp.linspace(1.0, 9.0, 6), jnp.linspace(0.05, 0.3, 6)], axis=1)
    y0 = jnp.stack([jnp.linspace(0.0, 1.0, 6), jnp.linspace(2.0, -1.0, 6)], axis=1)
    saves = diffrax.SaveAt(ts=jnp.linspace(1.0, 20.0, 5), t1=True)
    weights = jnp.linspace(0.5, 1.5, 6)[None, :, None]
    settings = mlvjax.SolverSettings(rtol=1e-10, atol=1e-12)

    def solve(ab, w, y0, n_chunks):
        return _ensemble.solve_final(
            vf, settings, (ab, w), (0, None), y0, 0.0, 20.0, saveat=saves, n_chunks=n_chunks
        )

    def loss(ab, w, y0, n_chunks):
        return jnp.sum(weights * jnp.sin(solve(ab, w, y0, n_chunks).ys))

    w = jnp.asarray(1.3)
    chunked, whole = solve(ab, w, y0, 3), solve(ab, w, y0, 1)
    np.testing.assert_allclose(chunked.ys, whole.ys, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(chunked.num_steps, whole.num_steps)
    grad = jax.grad(loss, argnums=(0, 1, 2))
    for g, want in zip(grad(ab, w, y0, 3), grad(ab, w, y0, 1)):
        np.testing.assert_allclose(g, want, rtol=1e-12, atol=1e-14)


class _CountingForm(mlvjax.PhiForm):
    """PhiForm that counts the traces of its one-trajectory vector field."""

    def vector_field(self, t, y, params, rotor):
        _TRACES.append(None)
        return super().vector_field(t, y, params, rotor)


_TRACES: list = []


@pytest.mark.parametrize("engine", [mlvjax.EnsembleEngine(), mlvjax.DiffraxEngine()])
def test_a_gradient_traces_the_vector_field_once(engine):
    """The reverse-mode program of a batch traces the form's vector field once, however
    often the steps, the first step's choice, the backward pass and diffrax's solver call
    it (the ensemble engine's rows are PhiForm's rates): a vector field built by autodiff
    (GeneralForm's, over a thousand equations) costs most of a second a trace."""
    batch = mlvjax.BatchSettings(engine=engine)

    def total(y0):
        sol = mlvjax.simulate(
            fig7_vehicle(), fig7_rotor(), y0, 1.0, form=_CountingForm(), batch=batch
        )
        return jnp.sum(sol.v1)

    _TRACES.clear()
    jax.make_jaxpr(jax.grad(total))(random_states(4, 2, v_max=3.0))
    assert len(_TRACES) == 1
