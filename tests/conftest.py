import pytest


@pytest.fixture
def fig9():
    from mlvjax.model.presets import fig9_initial, fig9_rotor, fig9_vehicle

    return fig9_vehicle(), fig9_rotor(), fig9_initial()
