"""Where a scan's chunks run: a Dask distributed cluster on this machine.

``local_client(K)`` starts a ``distributed.LocalCluster`` of K worker processes, one thread
each, and gives each worker its share of the cores as JAX CPU devices (cores // K, at least
one), so the workers together never oversubscribe the machine. Any other cluster (a
scheduler address, dask-jobqueue on SLURM, dask-cuda on GPUs) is used through its own
``distributed.Client``; see docs/scans.md.
"""

import logging
import os

from .._jax_setup import CPU_DEVICES_ENV


def local_client(n_workers: int, cores: int | None = None):
    """A ``distributed.Client`` of a new ``LocalCluster``; close it (``with`` or
    ``.close()``) to stop it.

    Parameters
    ----------
    n_workers
        the worker processes.
    cores
        the cores they share (default: this machine's).

    Returns
    -------
    distributed.Client
    """
    from distributed import Client, LocalCluster

    if not (isinstance(n_workers, int) and n_workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {n_workers!r}")
    cores = cores or os.cpu_count() or 1
    share = max(1, cores // n_workers)
    env = {
        CPU_DEVICES_ENV: str(share),
        "OMP_NUM_THREADS": "1",
        "XLA_FLAGS": f"--xla_force_host_platform_device_count={share}",
    }
    cluster = LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        memory_limit=0,
        # no dashboard, and the scheduler's own HTTP routes on a free port: a taken 8787
        # (another cluster's dashboard) is then no warning, nor an error under -W error
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": ":0"},
        env=env,
        silence_logs=logging.CRITICAL,  # a failed chunk is reported by the client
    )
    return Client(cluster)
