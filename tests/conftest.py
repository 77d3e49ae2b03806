"""Fixtures shared by the test modules.

``model`` has module scope: a module may change its model (a plant given a model owns it), so
each module gets its own. ``allocator`` has function scope: an allocator warm-starts its QPs
from its last active set and remembers its last saturated answer, so every test gets a fresh
one and no solver state is carried from one test to the next."""

from __future__ import annotations

import mujoco
import pytest

from tiltquad.allocation import Allocator
from tiltquad.model import load_model


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    """The package's compiled vehicle model (models/tiltquad.xml)."""
    return load_model()


@pytest.fixture()
def allocator(model: mujoco.MjModel) -> Allocator:
    """A fresh default allocator of that model (no solver history)."""
    return Allocator(model)
