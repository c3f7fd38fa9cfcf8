#!/usr/bin/env bash
# The suite's GPU run (docs/performance.md, "GPU"), prepared as one command for a machine
# with a GPU, where JAX (with its CUDA plugin), diffrax, equinox, optax, numba and scipy are
# installed and nothing can be fetched; mlvjax is read from this checkout (PYTHONPATH):
#
#     bash benchmarks/gpu_check.sh OUTPUT_FOLDER
#
# It writes versions.txt (the GPU, the packages' versions, the devices JAX sees) and, for the
# suite's parts (a) (the standard batch against numba's loop on the machine's CPU cores, each
# with its error against Dopri8) and (c) (the gradient of 32 rotor coefficients over the
# forward solve, three modes that must agree), suite_a.txt / .json and suite_c.txt / .json.
# Each part runs in its own process under its own time limit (GPU_CHECK_LIMIT_S, default
# 240 s), so a part that runs long loses nothing of the other; the whole run stays under
# 10 minutes. The ratios are measured within the run, against baselines run on the same
# machine; the JAX there need not be the version pinned in pyproject.toml: the versions
# file says which ran.
set -uo pipefail
mkdir -p "${1:?usage: bash benchmarks/gpu_check.sh OUTPUT_FOLDER}" || exit 1
out=$(cd "$1" && pwd)  # before the cd below: a relative folder is the caller's
limit=${GPU_CHECK_LIMIT_S:-240}
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
{
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || echo "no nvidia-smi"
  python3 -c "
import diffrax, equinox, jax, numba, optax, scipy
import mlvjax
print('jax', jax.__version__, 'diffrax', diffrax.__version__, 'equinox', equinox.__version__,
      'optax', optax.__version__, 'numba', numba.__version__, 'scipy', scipy.__version__)
print('devices', jax.devices(), 'default backend', jax.default_backend())
print('a float64 sum on the default device:', float(jax.numpy.arange(3.0).sum()))"
} 2>&1 | tee "$out/versions.txt"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "mlvjax did not start: see $out/versions.txt"; exit 1; }
status=0
for part in a c; do
  timeout "$limit" python3 benchmarks/suite.py --only "$part" --json "$out/suite_$part.json" \
    2>&1 | tee "$out/suite_$part.txt"
  rc=${PIPESTATUS[0]}
  [ "$rc" -eq 124 ] && echo "part ($part) ran past ${limit} s" | tee -a "$out/suite_$part.txt"
  [ "$rc" -eq 0 ] || status=1
done
exit "$status"
