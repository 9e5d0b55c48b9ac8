"""A node imports only what it runs: no torch at run time (the networks run in numpy), no
scipy.stats or filterpy outside kalman_fusion, no scipy at all in imu_windower; every module
of the project is precompiled by `make setup`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ('torch', 'scipy.stats', 'filterpy', 'scipy.signal', 'scipy.spatial', 'scipy')
# What each node module may bring in when imported (its stages' libraries load when built).
ALLOWED = {
    'imu_windower': (),
    'deep_pdr': (),
    'wifi_locator': ('scipy', 'scipy.spatial'),  # the novelty score's cKDTree
    'kalman_fusion': ('scipy', 'scipy.spatial', 'scipy.stats', 'filterpy'),  # the filter
    'projection': (),
}


def _loaded(code: str) -> list[str]:
    out = subprocess.run([sys.executable, '-c', code + '\nimport sys, json\n'
                          f'print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))'],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize('node', sorted(ALLOWED))
def test_a_node_module_imports_only_what_it_runs(node):
    loaded = _loaded(f'import ipin_loc_nodes.{node}')
    assert set(loaded) <= set(ALLOWED[node]), f'{node} imports {loaded}'
    assert 'torch' not in loaded


def test_the_deep_pdr_and_the_runner_load_no_torch(tiny_bundle):
    loaded = _loaded('from ipin_loc_nodes.data.model import Model\n'
                     f'model = Model.load({str(tiny_bundle)!r})\n'
                     "step = model.pdr_stepper('deep')\n"
                     'import ipin_loc_nodes.runtime.runner, ipin_loc_nodes.commands.run')
    assert 'torch' not in loaded and 'filterpy' not in loaded


def test_a_bundle_carries_the_deep_pdr_weights_for_numpy(tiny_bundle):
    manifest = json.loads((Path(tiny_bundle) / 'manifest.json').read_text())
    assert manifest['components']['pdr']['arrays'] == 'pdr.npz'
    assert (Path(tiny_bundle) / 'pdr.npz').is_file()


def test_the_wifi_vae_locates_without_torch(tiny_bundle):
    """The WiFi locator's VAE runs as its numpy twin from the bundle's wifi.npz."""
    loaded = _loaded('from ipin_loc_nodes.data.model import Model\n'
                     f'model = Model.load({str(tiny_bundle)!r})\n'
                     'loc = model.vae_locator()\n'
                     'import ipin_loc_nodes.wifi_locator')
    assert 'torch' not in loaded
    manifest = json.loads((Path(tiny_bundle) / 'manifest.json').read_text())
    assert manifest['components']['wifi']['arrays'] == 'wifi.npz'
