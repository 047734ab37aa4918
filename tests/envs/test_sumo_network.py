"""The committed SUMO network: tiled into disjoint copies, and what netconvert makes of its sources."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from torchrl_htse.envs._sumo_network import DEFAULT_NET_FILE, DEFAULT_ROUTE_FILE, IntersectionTemplate

pytestmark = pytest.mark.usefixtures("sumo_is_released")


def test_tiled_network_has_disjoint_copies():
    template = IntersectionTemplate.read(DEFAULT_NET_FILE, DEFAULT_ROUTE_FILE)
    net_xml, routes_xml, offsets = template.tile(5)
    assert net_xml.count('type="priority"') == 5 and routes_xml.count("<route ") == 15
    x0, y0, x1, y1 = template.bounds
    gaps = np.abs(offsets[:, None] - offsets[None]) + np.eye(5)[..., None] * 1e9
    assert ((gaps[..., 0] > x1 - x0) | (gaps[..., 1] > y1 - y0)).all(), "copies must not overlap"


@pytest.mark.skipif(
    importlib.util.find_spec("sumo") is None, reason="netconvert needs the eclipse-sumo dev extra"
)
def test_committed_network_is_what_netconvert_makes():
    result = subprocess.run(
        [sys.executable, "-m", "torchrl_htse.envs.sumo.regenerate", "--check"], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr
