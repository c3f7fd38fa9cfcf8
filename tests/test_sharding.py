"""Chunked and sharded solves (4 simulated CPU devices, in a subprocess) equal unsharded ones."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import jax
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
        "one_device": mlvjax.BatchSettings(devices=jax.devices()[:1], chunk_size=n),
        "sharded_chunk4": mlvjax.BatchSettings(chunk_size=4),
        "sharded_chunk3_calls": mlvjax.BatchSettings(chunk_size=3, max_batch_per_call=10),
    }.items():
        sol = mlvjax.simulate(fig7_vehicle(), fig7_rotor(), y0, 60.0, saveat=ts, settings=settings,
                              batch=batch)
        out[name] = {"ys": np.asarray(sol.ys).tolist(), "steps": np.asarray(sol.num_steps).tolist(),
                     "ok": bool(np.all(sol.success))}
    json.dump(out, sys.stdout)
    """
)


def test_sharded_and_chunked_equal_unsharded():
    env = dict(os.environ, MLVJAX_CPU_DEVICES="4")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                          timeout=600)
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


COLLECTIVE = textwrap.dedent(
    """
    import os, sys, time
    import numpy as np
    import jax, jax.numpy as jnp
    import mlvjax
    from jax.sharding import Mesh, PartitionSpec as P

    def slow(s):
        time.sleep(float(s[0]))
        return s

    def work(s):  # device i sleeps s[i] seconds, then both meet at a psum
        s = jax.pure_callback(slow, jax.ShapeDtypeStruct(s.shape, s.dtype), s)
        return jax.lax.psum(s, "d")

    mesh = Mesh(jax.devices()[:2], ("d",))
    f = jax.jit(jax.shard_map(work, mesh=mesh, in_specs=P("d"), out_specs=P("d")))
    print(np.asarray(f(jnp.array([0.0, 3.0]))).tolist(), os.environ["XLA_FLAGS"])
    """
)


def test_a_device_waiting_at_a_collective_is_not_killed():
    """XLA's CPU runtime kills the process when one device waits at a collective past its
    timeouts (20 s + 40 s by default; a sharded gradient's devices can differ by minutes):
    mlvjax raises them at import and keeps a user's own. Short user timeouts show the
    mechanism: the same 3 s imbalance aborts the process under them."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["MLVJAX_CPU_DEVICES"] = "2"
    run = lambda env: subprocess.run([sys.executable, "-c", COLLECTIVE], capture_output=True,  # noqa: E731
                                     text=True, env=env, timeout=300)
    ok = run(env)
    assert ok.returncode == 0, ok.stderr[-3000:]
    assert ok.stdout.startswith("[3.0, 3.0]")
    from mlvjax._jax_setup import COLLECTIVE_TIMEOUT_S
    assert ok.stdout.count(f"_seconds={COLLECTIVE_TIMEOUT_S}") == 3
    short = dict(env, XLA_FLAGS="--xla_cpu_collective_call_warn_stuck_timeout_seconds=1 "
                                "--xla_cpu_collective_call_terminate_timeout_seconds=1")
    killed = run(short)
    assert killed.returncode != 0 and "Termination timeout" in killed.stderr
