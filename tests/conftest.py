import atexit
import os
import shutil
import tempfile

import pytest

# The CLI's persistent compilation cache (MLVJAX_CACHE_DIR, default ~/.cache/mlvjax/jax) in
# a folder of this test run's own: the tests neither write into the user's cache nor run
# faster for what an earlier run left there (pytest-xdist's workers inherit the folder
# from the process that starts them, which removes it at its exit).
if "MLVJAX_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="mlvjax-test-cache-")
    os.environ["MLVJAX_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)


@pytest.fixture
def fig7():
    from mlvjax.model.presets import fig7_initial, fig7_rotor, fig7_vehicle

    return fig7_vehicle(), fig7_rotor(), fig7_initial()
