"""JAX configuration the package needs: float64, and one JAX device per CPU core.

Imported first by ``mlvjax/__init__.py``, before anything that could start a JAX backend.
"""

import os
import warnings

import jax

# Every computation in mlvjax is float64: the paper's claims are checked to 1e-9 and better.
jax.config.update("jax_enable_x64", True)

CPU_DEVICES_ENV = "MLVJAX_CPU_DEVICES"


def set_cpu_devices(n: int) -> bool:
    """Ask JAX for ``n`` host (CPU) devices, so that batched solves run on ``n`` cores.

    One CPU device does not spread a vmapped adaptive solve over cores; ``simulate`` maps
    chunks of a batch over all devices instead. This only works before JAX has started its
    backends (before the first JAX computation). Returns whether the setting took effect.
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"set_cpu_devices: n must be an integer >= 1, got {n!r}")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        return False
    return True


def _default_cpu_devices() -> None:
    """At import: one CPU device per core, unless the user chose otherwise.

    ``MLVJAX_CPU_DEVICES=K`` picks K (``1`` turns this off); an XLA_FLAGS value with
    ``--xla_force_host_platform_device_count`` is left alone.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    requested = os.environ.get(CPU_DEVICES_ENV)
    if requested is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        n = max(1, n or 1)
    else:
        try:
            n = int(requested)
        except ValueError:
            raise ValueError(
                f"{CPU_DEVICES_ENV} must be an integer >= 1, got {requested!r}"
            ) from None
    if not set_cpu_devices(n) and requested is not None:
        warnings.warn(
            f"{CPU_DEVICES_ENV}={requested} ignored: JAX had already started before mlvjax "
            "was imported; import mlvjax first or set XLA_FLAGS.",
            stacklevel=3,
        )


_default_cpu_devices()
