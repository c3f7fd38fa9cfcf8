import pytest


@pytest.fixture
def fig7():
    from mlvjax.model.presets import fig7_initial, fig7_rotor, fig7_vehicle

    return fig7_vehicle(), fig7_rotor(), fig7_initial()
