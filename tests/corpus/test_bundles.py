"""Damaged model bundles: every way of reading one (Model.load and every stage's part) gives a
BundleError naming a file of the bundle, nothing else (issue 19: BadZipFile, AttributeError,
KeyError, a file outside the bundle loaded, NaN weights giving 'valid' fixes at NaN)."""

from __future__ import annotations

import json
import shutil

import pytest
from corpus.badfiles import bad_bundles
from fuzz.hostile import both, damaged
from hypothesis import strategies as st

from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import MANIFEST, BundleError
from ipin_loc_nodes.data.model_bundle import load_bundle as load_bundle_files

BUNDLE_LONG_EXAMPLES = 300  # each example reads a whole bundle (~0.3 s)


def load_everything(path) -> None:
    """What the nodes and the batch path read of a bundle, all of it."""
    model = Model.load(path)
    model.path_projector()
    model.knn_locator()
    model.vae_locator()
    model.deep_pdr()
    model.weinberg_config()
    for pdr in ('deep', 'weinberg'):
        model.heading_map(pdr)
        model.pdr_stepper(pdr)


@pytest.fixture(scope='module')
def corpus(tiny_bundle, tmp_path_factory):
    return bad_bundles(tmp_path_factory.mktemp('bad_bundles'), tiny_bundle)


def test_the_good_bundle_loads(tiny_bundle):
    load_everything(tiny_bundle)


def test_every_damaged_bundle_is_one_bundle_error_naming_it(corpus):
    for name, path in corpus.items():
        with pytest.raises(BundleError) as err:
            load_everything(path)
        assert str(path) in str(err.value), (name, err.value)
        assert '\n' not in str(err.value) and len(str(err.value)) < 400, name


def test_nothing_outside_the_bundle_is_read(corpus):
    with pytest.raises(BundleError, match='outside the bundle'):
        load_bundle_files(corpus['entry_outside'])


def _manifest_mutations():
    keys = st.sampled_from(['frame', 'window', 'fusion', 'components', 'pdr_integrator',
                            'default_pdr', 'format_version'])
    values = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.text(max_size=4),
                       st.lists(st.integers(), max_size=2), st.just({}),
                       st.just({'file': '/etc/hostname'}), st.just(float('nan')))
    return st.lists(st.tuples(keys, values), min_size=1, max_size=3)


def _mutated_manifest_is_bundle_error(tiny_bundle, tmp_path_factory, edits) -> None:
    path = tmp_path_factory.mktemp('mutated') / 'bundle'
    shutil.copytree(tiny_bundle, path)
    manifest = json.loads((path / MANIFEST).read_text())
    for key, value in edits:
        manifest[key] = value
    (path / MANIFEST).write_text(json.dumps(manifest))
    try:
        load_everything(path)
    except BundleError:
        pass


def _manifest_fuzz(tiny_bundle, tmp_path_factory, which: int) -> None:
    both(lambda edits: _mutated_manifest_is_bundle_error(tiny_bundle, tmp_path_factory, edits),
         _manifest_mutations(), long_examples=BUNDLE_LONG_EXAMPLES)[which]()


def test_fuzzed_manifests_are_bundle_errors(tiny_bundle, tmp_path_factory):
    _manifest_fuzz(tiny_bundle, tmp_path_factory, 0)


@pytest.mark.fuzz
def test_fuzzed_manifests_are_bundle_errors_long(tiny_bundle, tmp_path_factory):
    _manifest_fuzz(tiny_bundle, tmp_path_factory, 1)


def _damaged_file_is_bundle_error(tiny_bundle, tmp_path_factory, name, data) -> None:
    path = tmp_path_factory.mktemp('damaged') / 'bundle'
    shutil.copytree(tiny_bundle, path)
    (path / name).write_bytes(data)
    try:
        load_everything(path)
    except BundleError as exc:
        assert str(path) in str(exc)


COMPONENT_FILES = ['knn.npz', 'paths.npz', 'wifi.npz', 'pdr.npz']  # what each is read from


def _component_fuzz(tiny_bundle, tmp_path_factory, name, which: int) -> None:
    data = (tiny_bundle / name).read_bytes()
    both(lambda d: _damaged_file_is_bundle_error(tiny_bundle, tmp_path_factory, name, d),
         damaged(data), long_examples=BUNDLE_LONG_EXAMPLES)[which]()


@pytest.mark.parametrize('name', COMPONENT_FILES)
def test_fuzzed_component_files_are_bundle_errors(tiny_bundle, tmp_path_factory, name):
    _component_fuzz(tiny_bundle, tmp_path_factory, name, 0)


@pytest.mark.fuzz
@pytest.mark.parametrize('name', COMPONENT_FILES)
def test_fuzzed_component_files_are_bundle_errors_long(tiny_bundle, tmp_path_factory, name):
    _component_fuzz(tiny_bundle, tmp_path_factory, name, 1)
