"""JAX configuration the package needs: float64, one JAX device per CPU core, and two XLA CPU
options (the CPU's widest vectors, the memory-optimized scheduler).

Imported first by ``mlvjax/__init__.py``, before anything that could start a JAX backend.
It does not import JAX itself: where JAX is not imported yet (``mlvjax --help``, or mlvjax
imported first) the settings go into the environment variables JAX reads when it is
imported (``JAX_ENABLE_X64``, ``JAX_NUM_CPU_DEVICES``, ``XLA_FLAGS``); where it is, into
``jax.config``.
"""

import os
import sys
import warnings


def _set(option: str, value) -> None:
    """A JAX config option: in jax.config when JAX is imported, else in the environment."""
    if "jax" in sys.modules:
        sys.modules["jax"].config.update(option, value)
    else:
        os.environ[option.upper()] = str(value)


# Every computation in mlvjax is float64: the paper's claims are checked to 1e-9 and better.
_set("jax_enable_x64", True)

CPU_DEVICES_ENV = "MLVJAX_CPU_DEVICES"


def set_cpu_devices(n: int) -> bool:
    """Ask JAX for ``n`` host (CPU) devices, so that batched solves run on ``n`` cores.

    One CPU device does not spread a vmapped adaptive solve over cores; ``simulate`` maps
    chunks of a batch over all devices instead. This only works before JAX has started its
    backends (before the first JAX computation).

    Parameters
    ----------
    n
        the number of CPU devices (an integer >= 1).

    Returns
    -------
    bool
        whether the setting took effect.
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"set_cpu_devices: n must be an integer >= 1, got {n!r}")
    try:
        _set("jax_num_cpu_devices", n)
    except RuntimeError:
        return False
    return True


def _default_cpu_devices() -> None:
    """At import: one CPU device per core, unless the user chose otherwise.

    ``MLVJAX_CPU_DEVICES=K`` picks K (``1`` turns this off; a value that is not an integer
    >= 1 is ignored with a warning); an XLA_FLAGS value with
    ``--xla_force_host_platform_device_count`` is left alone, and wins over a
    ``JAX_NUM_CPU_DEVICES`` inherited from a parent process. When JAX had already started
    (some JAX code ran before mlvjax was imported) the request cannot take effect: one
    warning says so, with the device count in force.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        if "jax" not in sys.modules:  # JAX would read this first; XLA_FLAGS' count wins
            os.environ.pop("JAX_NUM_CPU_DEVICES", None)
        return
    n = max(
        1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    )
    requested = os.environ.get(CPU_DEVICES_ENV)
    if requested is not None:
        try:
            n = int(requested)
            if n < 1:
                raise ValueError
        except ValueError:
            warnings.warn(
                f"{CPU_DEVICES_ENV}={requested!r} ignored: it must be an integer >= 1; "
                f"using one CPU device per core ({n})",
                stacklevel=3,
            )
    if set_cpu_devices(n):
        return
    have = len(sys.modules["jax"].devices("cpu"))  # JAX had started: set_cpu_devices used it
    if have != n:
        warnings.warn(
            f"mlvjax asked JAX for {n} CPU devices but JAX had already started with {have}: "
            "batches run on those. Import mlvjax before running any JAX code, or set "
            f"{CPU_DEVICES_ENV} / XLA_FLAGS=--xla_force_host_platform_device_count.",
            stacklevel=3,
        )


# XLA CPU options mlvjax sets unless XLA_FLAGS sets them (docs/sharp-bits.md):
# - 512-bit vectors: XLA's code generator (LLVM) prefers 256-bit ones even where the CPU has
#   AVX-512, and the ensemble engine's kernels, long elementwise loops over a chunk's lanes,
#   run faster with the widest (the results the same bits); on CPUs without AVX-512 LLVM
#   uses the widest vectors they have.
# - the memory-optimized HLO scheduler: XLA's default schedule lets its thunk executor run
#   the ensemble's backward loop body as concurrent tasks, which on kernels this small costs
#   more than it gains.
CPU_FLAGS = (
    ("xla_cpu_prefer_vector_width", "--xla_cpu_prefer_vector_width=512"),
    ("xla_cpu_scheduler_type", "--xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED"),
)


def _default_cpu_flags() -> None:
    """At import: add each flag of ``CPU_FLAGS`` to XLA_FLAGS (read when JAX starts its CPU
    backend, so they take effect when mlvjax is imported before any JAX computation), unless
    XLA_FLAGS already sets that option (``--xla_cpu_prefer_vector_width=256`` keeps XLA's
    default vectors, ``--xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_DEFAULT`` its schedule)."""
    for option, flag in CPU_FLAGS:
        flags = os.environ.get("XLA_FLAGS", "")
        if option not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} {flag}".strip()


_default_cpu_devices()
_default_cpu_flags()
