"""Fixtures shared by the test modules. Module scope: a module may change its model (a plant
given a model owns it), so each module gets its own."""

from __future__ import annotations

import mujoco
import pytest

from tiltquad.allocation import Allocator
from tiltquad.model import load_model


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    """The package's compiled vehicle model (models/tiltquad.xml)."""
    return load_model()


@pytest.fixture(scope="module")
def allocator(model: mujoco.MjModel) -> Allocator:
    """The default allocator of that model."""
    return Allocator(model)
