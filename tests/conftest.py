import dataclasses

import pytest

from workbench.model.plant import load_plant


@pytest.fixture(scope="session")
def plant():
    """The default plant (paper module, paper converter, 445 ohm)."""
    return load_plant()


@pytest.fixture(scope="session")
def ideal_plant(plant):
    """The default plant without any converter parasitic."""
    return dataclasses.replace(plant, converter=plant.converter.ideal(), name="ideal")
