"""Chunked and sharded solves and their gradients (4 simulated CPU devices, in a subprocess)
equal unsharded ones."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import jax
    import jax.numpy as jnp
    import mlvjax
    from mlvjax.model.presets import fig7_rotor, fig7_vehicle
    assert len(jax.devices()) == 4, jax.devices()
    rng = np.random.default_rng(0)
    n = 37  # not a multiple of the devices or chunks: exercises the padding
    y0 = np.column_stack([rng.uniform(0.5, 10, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, 2))])
    ts = np.linspace(0, 60, 5)
    settings = mlvjax.SolverSettings(rtol=1e-9, atol=1e-11)
    out = {}
    for name, batch in {
        "one_device": mlvjax.BatchSettings(devices=jax.devices()[:1], engine=mlvjax.EnsembleEngine(n)),
        "sharded_chunk4": mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(4)),
        "sharded_chunk3_calls": mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(3), max_batch_per_call=10),
    }.items():
        sol = mlvjax.simulate(fig7_vehicle(), fig7_rotor(), y0, 60.0, saveat=ts, settings=settings,
                              batch=batch)
        out[name] = {"ys": np.asarray(sol.ys).tolist(), "steps": np.asarray(sol.num_steps).tolist(),
                     "ok": bool(np.all(sol.success))}
    # under jit: the same sharded program (shard_map inside the jit), the same numbers
    plain = mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(4))
    solve = lambda y: mlvjax.simulate(fig7_vehicle(), fig7_rotor(), y, 60.0, saveat=ts, settings=settings,
                                      batch=plain).ys
    out["jit_equal"] = bool(np.array_equal(np.asarray(jax.jit(solve)(y0)), np.asarray(solve(y0))))
    out["jit_sharded"] = "shard_map" in str(jax.make_jaxpr(solve)(y0))
    # reverse mode through the sharded ensemble engine: the shared rotor's and the vehicle's
    # cotangents summed outside the sharded program, with no collective inside it
    def total(vehicle, rotor, batch):
        sol = mlvjax.simulate(vehicle, rotor, y0, 20.0, settings=settings, batch=batch)
        return jnp.sum(sol.v1[..., -1])

    grad = lambda batch: jax.grad(total, argnums=(0, 1))(fig7_vehicle(), fig7_rotor(), batch)
    sharded = mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(4))
    if sys.argv[1] == "gradients":
        out["grad"] = {
            name: [np.asarray(g).tolist() for g in jax.tree.leaves(grad(batch))]
            for name, batch in {
                "one_device": mlvjax.BatchSettings(devices=jax.devices()[:1],
                                                   engine=mlvjax.EnsembleEngine(n)),
                "sharded": sharded,
            }.items()
        }
    jaxpr = jax.make_jaxpr(lambda v, r: jax.grad(total, argnums=(0, 1))(v, r, sharded))(
        fig7_vehicle(), fig7_rotor())
    out["collective"] = "psum" in str(jaxpr)
    json.dump(out, sys.stdout)
    """
)


# a subprocess of four devices compiling four solves (about 25 s): the slow run; the default
# run checks a sharded solve against one device (test_reliability's scan resumed on one
# device), under jit (test_transformations), in chunks and calls (test_ensemble's sorting
# and chunking) and that a sharded gradient has no collective (test_transformations)
@pytest.mark.slow
@pytest.mark.parametrize("gradients", [False, True])
def test_sharded_and_chunked_equal_unsharded(gradients):
    env = dict(os.environ, MLVJAX_CPU_DEVICES="4")
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, "gradients" if gradients else "forward"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    ref = np.asarray(out["one_device"]["ys"])
    assert out["one_device"]["ok"]
    for name in ("sharded_chunk4", "sharded_chunk3_calls"):
        assert out[name]["ok"]
        np.testing.assert_allclose(np.asarray(out[name]["ys"]), ref, rtol=1e-10, atol=1e-12)
        # lockstep vmaps of different widths may round differently in the last bit, which can
        # move a step-size decision; allow one step of difference per trajectory
        assert np.max(np.abs(np.subtract(out[name]["steps"], out["one_device"]["steps"]))) <= 1
    assert gradients == ("grad" in out)
    assert out["jit_equal"] and out["jit_sharded"]
    if gradients:
        for got, want in zip(out["grad"]["sharded"], out["grad"]["one_device"]):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14 * np.max(np.abs(want)))
    # a psum of the shared cotangents is a rendezvous of all devices, which XLA's CPU runtime
    # aborts after 40 s when one device's backward pass runs that much longer
    assert not out["collective"]


FAULT_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import mlvjax
    from mlvjax.model import AbstractRotor
    from mlvjax.model.presets import fig7_vehicle
    assert len(jax.devices()) == 2, jax.devices()

    class Faulty(AbstractRotor):
        # k = amp sin t; the torque of a lane with amp > 1.5 fails from t = 5 on: NaN, or
        # a runtime check (eqx.error_if) that raises inside the compiled solve
        amp: jax.Array
        mode: str = eqx.field(static=True)
        _event_ndim = {"amp": 0}
        period = 2 * np.pi

        def k(self, t):
            return self.amp * jnp.sin(t)

        def kdot(self, t):
            kdot, bad = self.amp * jnp.cos(t), (self.amp > 1.5) & (t > 5.0)
            if self.mode == "nan":
                return jnp.where(bad, jnp.nan, kdot)
            return eqx.error_if(kdot, bad, "injected fault")

    amps = jnp.array([1.0, 1.1, 1.2, 1.3, 1.4, 1.45, 1.49, 2.0])
    y0 = jnp.array([1.0, 0.1, 0.3, -0.2])
    engine = {"ensemble": mlvjax.EnsembleEngine(2), "diffrax": mlvjax.DiffraxEngine(2)}[sys.argv[1]]

    def solve(mode, amps, devices=None):
        batch = mlvjax.BatchSettings(engine=engine, devices=devices)
        return mlvjax.simulate(fig7_vehicle(), Faulty(amps, mode), y0, 20.0, batch=batch)

    out = {}
    sol = solve("nan", amps)  # over both devices, one lane failing
    alone = solve("nan", amps[:-1], devices=jax.devices()[:1])
    out["result"] = np.asarray(sol.result).tolist()
    out["v1"] = np.asarray(sol.v1[..., -1]).tolist()
    out["v1_alone"] = np.asarray(alone.v1[..., -1]).tolist()
    jitted = jax.jit(lambda a: solve("nan", a).result)(amps)  # the sharded program, traced
    out["result_jit"] = np.asarray(jitted).tolist()
    try:
        solve("error", amps)
        out["raised"] = None
    except Exception as e:
        out["raised"] = [type(e).__name__, "injected fault" in str(e)]
    if sys.argv[2] == "gradient":  # the same runtime check met in the backward pass
        loss = lambda a: jnp.sum(solve("error", a).v1[..., -1])
        try:
            jax.grad(loss)(amps)
            out["raised_in_gradient"] = None
        except Exception as e:
            out["raised_in_gradient"] = [type(e).__name__, "injected fault" in str(e)]
    json.dump(out, sys.stdout)
    """
)


@pytest.mark.parametrize(
    "engine, gradient",
    [
        pytest.param("ensemble", False, marks=pytest.mark.slow),  # a subprocess, ~15 s
        pytest.param("ensemble", True, marks=pytest.mark.slow),
        pytest.param("diffrax", False, marks=pytest.mark.slow),
    ],
)
def test_a_failing_lane_on_one_of_two_devices_is_its_own_result(engine, gradient):
    # A sharded solve has no collective, so a device whose lane fails leaves no other
    # device waiting: XLA's CPU runtime would abort the process after 40 s (exit 134) if
    # one did. A NaN torque is that lane's result code; a runtime check is one exception.
    env = dict(os.environ, MLVJAX_CPU_DEVICES="2")
    args = [sys.executable, "-c", FAULT_SCRIPT, engine, "gradient" if gradient else "forward"]
    proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["result"][:-1] == [0] * 7 and out["result"][-1] != 0
    assert out["v1"][-1] == np.inf and out["result_jit"] == out["result"]
    np.testing.assert_allclose(out["v1"][:-1], out["v1_alone"], rtol=1e-12)
    assert out["raised"] == ["EquinoxRuntimeError", True]
    if gradient:
        assert out["raised_in_gradient"] == ["EquinoxRuntimeError", True]
