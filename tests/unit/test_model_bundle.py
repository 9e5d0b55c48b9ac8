"""Model bundle: round trip, and every broken bundle fails with the file named."""

import json

import pytest
import torch

from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.data.model_bundle import (
    FORMAT_VERSION,
    BundleError,
    Component,
    load_bundle,
    save_bundle,
)


def _save(tmp_path):
    state = {'w': torch.arange(6, dtype=torch.float32).reshape(2, 3), 'b': torch.zeros(2)}
    manifest = {'frame': LocalFrame(49.46, 11.11).to_dict(), 'training_logs': []}
    return save_bundle(tmp_path / 'm', manifest, {'pdr': Component(state, {'arch': 'cnn'})})


def test_round_trip(tmp_path):
    out = _save(tmp_path)
    b = load_bundle(out)
    assert b.manifest['format_version'] == FORMAT_VERSION
    assert b.frame == LocalFrame(49.46, 11.11)
    comp = b.component('pdr')
    assert comp.meta == {'arch': 'cnn'}
    assert torch.equal(comp.state['w'], torch.arange(6, dtype=torch.float32).reshape(2, 3))
    with pytest.raises(BundleError, match='no component'):
        b.component('wifi')


def test_missing_directory_and_manifest(tmp_path):
    with pytest.raises(BundleError, match='model directory not found'):
        load_bundle(tmp_path / 'nope')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BundleError, match='manifest.json: model manifest not found'):
        load_bundle(tmp_path / 'empty')


def test_wrong_version_and_bad_json(tmp_path):
    out = _save(tmp_path)
    m = json.loads((out / 'manifest.json').read_text())
    m['format_version'] = 99
    (out / 'manifest.json').write_text(json.dumps(m))
    with pytest.raises(BundleError, match='format_version 99'):
        load_bundle(out)
    (out / 'manifest.json').write_text('{not json')
    with pytest.raises(BundleError, match='unreadable model manifest'):
        load_bundle(out)


def test_missing_weights_and_shape_mismatch(tmp_path):
    out = _save(tmp_path)
    torch.save({'w': torch.zeros(3, 3), 'b': torch.zeros(2)}, out / 'pdr.pt')
    with pytest.raises(BundleError, match=r'pdr\.pt: tensor shapes do not match .*w'):
        load_bundle(out).component('pdr')
    (out / 'pdr.pt').unlink()
    with pytest.raises(BundleError, match=r'pdr\.pt: model file not found'):
        load_bundle(out)  # a missing file: at once, not on first use
    (out / 'pdr.pt').write_bytes(b'garbage')
    with pytest.raises(BundleError, match=r'pdr\.pt: cannot load model weights'):
        load_bundle(out).component('pdr')


def test_array_components_load_without_torch_and_old_bundles_still_load(tmp_path):
    """A component of plain arrays is also written as .npz and read with numpy alone (a node
    without a network never imports torch); a bundle without the .npz reads its .pt."""
    import subprocess
    import sys

    import numpy as np

    arrays = {'xy': np.arange(6, dtype=np.float64).reshape(3, 2)}
    manifest = {'frame': LocalFrame(49.46, 11.11).to_dict()}
    out = save_bundle(tmp_path / 'm', manifest, {'paths': Component(arrays, {'k': 1}, True)})
    assert (out / 'paths.npz').is_file() and (out / 'paths.pt').is_file()
    code = ('import sys; from ipin_loc_nodes.data.model_bundle import load_bundle; '
            f'c = load_bundle({str(out)!r}).component("paths"); '
            'print(c.state["xy"].sum(), "torch" in sys.modules)')
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.split() == ['15.0', 'False']
    m = json.loads((out / 'manifest.json').read_text())
    del m['components']['paths']['arrays']  # as written before the .npz
    (out / 'manifest.json').write_text(json.dumps(m))
    old = load_bundle(out).component('paths')
    assert np.array_equal(old.state['xy'].numpy(), arrays['xy']) and not old.arrays
