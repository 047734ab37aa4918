"""Shared test set-up."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported: without a screen, render offscreen (videos in tests)
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    """Run torch on one thread: the physics and vmapped populations slow down several-fold otherwise on few cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def sumo_is_released():
    """The test must leave the process without a running SUMO simulation (libsumo allows one per process)."""
    import libsumo

    assert not libsumo.isLoaded(), "a previous test left SUMO running"
    yield
    loaded = libsumo.isLoaded()
    if loaded:
        libsumo.close()
    assert not loaded, "the test left SUMO running"
