"""Helpers shared by the tests."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import mujoco


@contextlib.contextmanager
def mujoco_warnings() -> Iterator[list[str]]:
    """Collect every message MuJoCo sends to mju_warning while the block runs (instead of
    printing it and writing MUJOCO_LOG.TXT)."""
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)
