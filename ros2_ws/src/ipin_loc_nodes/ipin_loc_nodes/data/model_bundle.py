"""Model bundle: what `ipin-loc train` writes and every node and the batch path load.

A directory with `manifest.json` (format version, local frame, window config, the JSON metadata
of every component, training logs with their hashes, validation metrics) and one `<name>.pt` file
of tensors per component (a state dict, loaded with `torch.load(weights_only=True)`); the
components that run without torch (arrays, and the networks' weights, run in numpy) also as
`<name>.npz` (read with numpy alone; bundles written before that still load, through torch).
Every failure to load raises `BundleError` naming the file, so a node can stop at start-up
with it: a manifest that is not the JSON object it should be, a component entry that names no
file or a file outside the bundle, a damaged .npz or .pt, tensors of another shape or with
non-finite values. `save_bundle` writes a new directory and swaps it in, so an interrupted
training leaves the old bundle whole.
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

from ipin_loc_nodes.data.files import atomic_directory

FORMAT_VERSION = 1
MANIFEST = 'manifest.json'
MAX_MANIFEST_BYTES = 64 * 1024 * 1024  # a real one is ~130 kB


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
    """Write a bundle into a new directory, swapped in for `out_dir` once complete (an
    interrupted write leaves the old bundle, never new weights beside an old manifest)."""
    import torch

    out = Path(out_dir)
    with atomic_directory(out) as new:
        entries = {}
        for name, comp in components.items():
            file = f'{name}.pt'
            tensors = {k: torch.as_tensor(np.asarray(v)) if isinstance(v, np.ndarray) else v
                       for k, v in comp.state.items()}
            torch.save(tensors, new / file)  # read by every ipin-loc, old ones too
            entries[name] = {'file': file, 'shapes': _shapes(comp.state), 'meta': comp.meta}
            if comp.arrays:
                np.savez(new / f'{name}.npz', **{k: _numpy(v) for k, v in comp.state.items()})
                entries[name]['arrays'] = f'{name}.npz'
        full = {
            'format_version': FORMAT_VERSION,
            'created_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            **manifest,
            'components': entries,
        }
        (new / MANIFEST).write_text(json.dumps(full, indent=2, sort_keys=False) + '\n')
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
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise BundleError(f'{path}: model manifest of {path.stat().st_size} bytes, more '
                              f'than {MAX_MANIFEST_BYTES}')
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise BundleError(f'{path}: model manifest not found') from None
    except (OSError, ValueError) as exc:  # not JSON, not UTF-8, an integer of 5000 digits
        raise BundleError(f'{path}: unreadable model manifest: {_reason(exc)}') from None
    except RecursionError:
        raise BundleError(f'{path}: unreadable model manifest: nested too deeply') from None
    version = manifest.get('format_version') if isinstance(manifest, dict) else None
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise BundleError(f'{path}: format_version {str(version)[:20]}, this ipin-loc reads '
                          f'{FORMAT_VERSION}')
    for key in ('frame', 'components'):
        if key not in manifest:
            raise BundleError(f'{path}: manifest lacks {key!r}')
    if not isinstance(manifest['components'], dict):
        raise BundleError(f'{path}: "components" must be an object (name -> entry)')
    for name, entry in manifest['components'].items():
        _check_entry(root, name, entry)
        file = root / entry.get('arrays', entry['file'])
        if not file.is_file():
            raise BundleError(f'{file}: model file not found')
    return Bundle(path=root, manifest=manifest)


def _check_entry(root: Path, name: str, entry) -> None:
    """A component entry: an object naming its files, each a file inside the bundle."""
    where = f'{root / MANIFEST}: component {name!r}'
    if not isinstance(entry, dict):
        raise BundleError(f'{where}: must be an object with "file"')
    for key in ('file', 'arrays'):
        if key not in entry and key == 'arrays':
            continue
        value = entry.get(key)
        if not isinstance(value, str) or not value:
            raise BundleError(f'{where}: "{key}" must name a file in the bundle')
        inside = (root / value).resolve()
        if Path(value).is_absolute() or root.resolve() not in inside.parents:
            raise BundleError(f'{where}: "{key}" {value!r} is outside the bundle {root}')
    for key in ('shapes', 'meta'):
        if not isinstance(entry.get(key, {}), dict):
            raise BundleError(f'{where}: "{key}" must be an object')


def _read_component(root: Path, entry: dict[str, Any]) -> Component:
    if 'arrays' in entry:  # numpy alone
        file = root / entry['arrays']
        try:
            with np.load(file, allow_pickle=False) as npz:
                state = {k: npz[k] for k in npz.files}
        except FileNotFoundError:
            raise BundleError(f'{file}: model file not found') from None
        except Exception as exc:  # BadZipFile, zlib.error, EOFError, ValueError, OSError...
            raise BundleError(f'{file}: cannot load model arrays: {_reason(exc)}') from None
    else:
        import torch  # deferred on purpose (see save_bundle)

        file = root / entry['file']
        try:
            state = torch.load(file, map_location='cpu', weights_only=True)
        except FileNotFoundError:
            raise BundleError(f'{file}: model file not found') from None
        except Exception as exc:  # torch raises many types for corrupt files
            raise BundleError(f'{file}: cannot load model weights: {_reason(exc)}') from None
    if not isinstance(state, dict):
        raise BundleError(f'{file}: expected a state dict, got {type(state).__name__}')
    expected = entry.get('shapes', {})
    actual = _shapes(state)
    if expected != actual:
        bad = sorted(str(k) for k in set(expected) | set(actual)
                     if expected.get(k) != actual.get(k))
        raise BundleError(f'{file}: tensor shapes do not match {MANIFEST} for {bad[:5]}')
    bad = [k for k, v in state.items() if not _finite(v)]
    if bad:  # NaN weights pass the shape check and give 'valid' fixes at NaN
        raise BundleError(f'{file}: non-finite values in {sorted(map(str, bad))[:5]}')
    return Component(state=state, meta=entry.get('meta', {}), arrays='arrays' in entry)


def _reason(exc: BaseException) -> str:
    """An exception as one short line (torch's messages run over several)."""
    return f'{type(exc).__name__}: {" ".join(str(exc).split())[:200]}'


def _finite(value) -> bool:
    """A tensor or array of numbers holds no NaN or infinity (other values pass)."""
    if hasattr(value, 'is_floating_point'):  # a torch tensor, checked without numpy
        import torch  # deferred on purpose: only a .pt component has tensors

        return not value.is_floating_point() or bool(torch.isfinite(value).all())
    if isinstance(value, np.ndarray) and value.dtype.kind in 'fc':
        return bool(np.isfinite(value).all())
    return True
