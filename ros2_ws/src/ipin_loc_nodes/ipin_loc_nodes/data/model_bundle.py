"""Model bundle: what `ipin-loc train` writes and every node and the batch path load.

A directory with `manifest.json` (format version, local frame, window config, the JSON metadata
of every component, training logs with their hashes, validation metrics) and one `<name>.pt` file
of tensors per component (a state dict, loaded with `torch.load(weights_only=True)`); the
components that run without torch (arrays, and the networks' weights, run in numpy) also as
`<name>.npz` (read with numpy alone; bundles written before that still load, through torch).
Every failure to load raises `BundleError` naming the file, so a node can stop at start-up
with it.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ipin_loc_msgs_py.frame import LocalFrame

FORMAT_VERSION = 1
MANIFEST = 'manifest.json'


class BundleError(RuntimeError):
    """A model bundle that is missing, unreadable, of another version or of the wrong shape."""


@dataclass
class Component:
    """One trained part: tensors (a state dict) and JSON-able metadata. arrays=True: also
    stored as `<name>.npz` and then read with numpy alone (plain arrays such as the kNN
    fingerprints and the paths, and the weights of a network that runs in numpy,
    core.nn_infer), so no node imports torch."""

    state: dict[str, Any]
    meta: dict[str, Any]
    arrays: bool = False


@dataclass
class Bundle:
    """A bundle's manifest; its components are read from their files on first use
    (`component`), each once, so a node reads only what it runs."""

    path: Path
    manifest: dict[str, Any]
    _loaded: dict[str, Component] = field(default_factory=dict)

    @property
    def frame(self) -> LocalFrame:
        return LocalFrame.from_dict(self.manifest['frame'])

    @property
    def components(self) -> dict[str, Component]:
        """Every component, read now if not yet."""
        return {name: self.component(name) for name in self.manifest['components']}

    def component(self, name: str) -> Component:
        if name not in self.manifest['components']:
            raise BundleError(f'{self.path / MANIFEST}: bundle has no component {name!r} '
                              f'(has {sorted(self.manifest["components"])})')
        if name not in self._loaded:
            self._loaded[name] = _read_component(self.path, self.manifest['components'][name])
        return self._loaded[name]


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(1 << 20), b''):
            h.update(chunk)
    return h.hexdigest()


def _shapes(state: dict[str, Any]) -> dict[str, list[int]]:
    return {k: list(v.shape) for k, v in state.items() if hasattr(v, 'shape')}


# torch is imported where tensors are read or written, on purpose: reading a manifest (a
# datum, a window config) or the arrays of a component must not load it.
def save_bundle(out_dir: str | Path, manifest: dict[str, Any],
                components: dict[str, Component]) -> Path:
    import torch

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = {}
    for name, comp in components.items():
        file = f'{name}.pt'
        tensors = {k: torch.as_tensor(np.asarray(v)) if isinstance(v, np.ndarray) else v
                   for k, v in comp.state.items()}
        torch.save(tensors, out / file)  # read by every ipin-loc, old ones too
        entries[name] = {'file': file, 'shapes': _shapes(comp.state), 'meta': comp.meta}
        if comp.arrays:
            np.savez(out / f'{name}.npz', **{k: _numpy(v) for k, v in comp.state.items()})
            entries[name]['arrays'] = f'{name}.npz'
    full = {
        'format_version': FORMAT_VERSION,
        'created_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        **manifest,
        'components': entries,
    }
    (out / MANIFEST).write_text(json.dumps(full, indent=2, sort_keys=False) + '\n')
    return out


def _numpy(value) -> np.ndarray:
    return value.numpy() if hasattr(value, 'numpy') else np.asarray(value)


def load_bundle(model_dir: str | Path) -> Bundle:
    """The manifest, checked, and every component file present; the files are read on first
    use (Bundle.component), each error naming its file."""
    root = Path(model_dir)
    path = root / MANIFEST
    if not root.is_dir():
        raise BundleError(f'{root}: model directory not found')
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise BundleError(f'{path}: model manifest not found') from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BundleError(f'{path}: unreadable model manifest: {exc}') from None
    if not isinstance(manifest, dict) or manifest.get('format_version') != FORMAT_VERSION:
        version = manifest.get('format_version') if isinstance(manifest, dict) else None
        raise BundleError(f'{path}: format_version {version!r}, this ipin-loc reads '
                          f'{FORMAT_VERSION}')
    for key in ('frame', 'components'):
        if key not in manifest:
            raise BundleError(f'{path}: manifest lacks {key!r}')
    for entry in manifest['components'].values():
        file = root / entry.get('arrays', entry['file'])
        if not file.is_file():
            raise BundleError(f'{file}: model file not found')
    return Bundle(path=root, manifest=manifest)


def _read_component(root: Path, entry: dict[str, Any]) -> Component:
    if 'arrays' in entry:  # numpy alone
        file = root / entry['arrays']
        try:
            with np.load(file, allow_pickle=False) as npz:
                state = {k: npz[k] for k in npz.files}
        except FileNotFoundError:
            raise BundleError(f'{file}: model file not found') from None
        except (OSError, ValueError, EOFError) as exc:
            raise BundleError(f'{file}: cannot load model arrays: {exc}') from None
    else:
        import torch  # deferred on purpose (see save_bundle)

        file = root / entry['file']
        try:
            state = torch.load(file, map_location='cpu', weights_only=True)
        except FileNotFoundError:
            raise BundleError(f'{file}: model file not found') from None
        except Exception as exc:  # torch raises many types for corrupt files
            raise BundleError(f'{file}: cannot load model weights: {exc}') from None
    if not isinstance(state, dict):
        raise BundleError(f'{file}: expected a state dict, got {type(state).__name__}')
    expected = entry.get('shapes', {})
    actual = _shapes(state)
    if expected != actual:
        bad = sorted(k for k in set(expected) | set(actual) if expected.get(k) != actual.get(k))
        raise BundleError(f'{file}: tensor shapes do not match {MANIFEST} for {bad[:5]}')
    return Component(state=state, meta=entry.get('meta', {}), arrays='arrays' in entry)
