"""A trained model bundle resolved, once and at the edge, into the typed parts the stages use.

Every node, the streaming runner and the batch path load a `Model` and take from it what their
stage needs (the window config, a PDR, a WiFi locator, the fusion config, the training paths),
instead of each asking the raw bundle for its own piece. Every failure names the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.floor import FloorConfig
from ipin_loc_nodes.core.pdr.integrator import PdrIntegrator
from ipin_loc_nodes.core.windows import WindowConfig
from ipin_loc_nodes.data.model_bundle import MANIFEST, Bundle, BundleError, load_bundle

# Every node imports this module: the parts that need scipy (cKDTree, scipy.signal) or a
# network are imported where a stage is built, so a node loads only what it runs.
if TYPE_CHECKING:
    from ipin_loc_nodes.core.fusion.heading_map import HeadingMap
    from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdrConfig
    from ipin_loc_nodes.core.projection import PathProjector
    from ipin_loc_nodes.core.wifi.knn import KnnLocator
    from ipin_loc_nodes.core.wifi.novelty import NoveltyConfig

DEFAULT_INTEGRATOR_COV_GROWTH = 0.02
_SHARED: dict[tuple[Path, int], Model] = {}  # Model.shared


@dataclass(frozen=True, eq=False)
class Model:
    """The parts of one trained bundle. Networks are built on first use (`deep_pdr`,
    `vae_locator`); `path_projector` and `integrator` give fresh per-log state each call."""

    bundle: Bundle
    frame: LocalFrame
    window: WindowConfig
    fusion: FusionConfig
    integrator_cov_growth: float

    @property
    def path(self) -> Path:
        return self.bundle.path

    @classmethod
    def load(cls, model_dir: str | Path) -> Model:
        """Load and check a bundle; BundleError (naming the file) on any problem."""
        bundle = load_bundle(model_dir)
        manifest = bundle.manifest
        try:
            return cls(bundle=bundle, frame=bundle.frame,
                       window=WindowConfig(**manifest['window']),
                       fusion=fusion_config(manifest.get('fusion', {})),
                       integrator_cov_growth=float(manifest.get('pdr_integrator', {}).get(
                           'cov_growth', DEFAULT_INTEGRATOR_COV_GROWTH)))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise BundleError(f'{bundle.path / MANIFEST}: invalid settings: {exc}') from None

    @classmethod
    def shared(cls, model_dir: str | Path) -> Model:
        """Model.load, once per bundle and process: the nodes of a single-process graph (and
        of several phones) share one bundle, read once."""
        path = Path(model_dir).resolve()
        key = (path, (path / MANIFEST).stat().st_mtime_ns if (path / MANIFEST).is_file() else 0)
        if key not in _SHARED:
            _SHARED[key] = cls.load(path)
        return _SHARED[key]

    def integrator(self) -> PdrIntegrator:
        return PdrIntegrator(cov_growth=self.integrator_cov_growth)

    def path_projector(self) -> PathProjector:
        from ipin_loc_nodes.core.projection import PathProjector  # on purpose (scipy)

        return self._build('paths', lambda comp: PathProjector.from_arrays(
            _arrays(comp), **comp.meta.get('config', {})))

    def deep_pdr(self):
        """The deep PDR's predictor (stateless: one instance serves every log), its network
        run in numpy (core.nn_infer)."""
        from ipin_loc_nodes.core.pdr.predictor import PdrPredictor, load_pdr  # on purpose

        return self._build('pdr', lambda comp: PdrPredictor(load_pdr(comp.state, comp.meta)))

    @property
    def default_pdr(self) -> str:
        """The PDR the graph and the batch path run unless told otherwise: 'deep' or
        'weinberg' (the better one on the validation split, chosen at training)."""
        return str(self.bundle.manifest.get('default_pdr', 'deep'))

    def pdr_stepper(self, kind: str | None = None):
        """A fresh per-stream PDR, `step(window: ImuWindow) -> PdrStep` (its heading tracker
        follows the stream's windows): kind 'deep' or 'weinberg', default `default_pdr`."""
        kind = kind or self.default_pdr
        if kind == 'deep':
            from ipin_loc_nodes.core.pdr.predictor import StreamingDeepPdr  # on purpose

            return StreamingDeepPdr(self._shared_deep_pdr)
        if kind == 'weinberg':
            from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr  # on purpose (scipy)

            return WeinbergPdr(self.weinberg_config())
        raise ValueError(f"unknown PDR kind {kind!r} (choose from 'deep', 'weinberg')")

    @cached_property
    def _shared_deep_pdr(self):
        """One predictor (stateless) for every stream of this model."""
        return self.deep_pdr()

    def heading_map(self, pdr: str | None = None) -> HeadingMap | None:
        """The heading map of the 'deep' or the 'weinberg' PDR (default `default_pdr`; None:
        the bundle has none)."""
        pdr = pdr or self.default_pdr
        name = {'deep': 'pdr', 'weinberg': 'classic_pdr'}[pdr]
        if name not in self.bundle.manifest.get('components', {}):
            return None

        from ipin_loc_nodes.core.fusion.heading_map import HeadingMap  # on purpose (scipy)

        def build(comp):
            d = comp.meta.get('heading_map') if pdr == 'deep' else comp.meta['config'].get(
                'heading_map')
            return HeadingMap.from_dict(d) if d else None
        return self._build(name, build)

    def weinberg_config(self) -> WeinbergPdrConfig:
        from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdrConfig  # on purpose (scipy)

        return self._build('classic_pdr',
                           lambda comp: WeinbergPdrConfig.from_dict(comp.meta['config']))

    def vae_locator(self, novelty: NoveltyConfig | None = None):
        """The VAE locator, its network run in numpy (core.nn_infer) from the bundle's .npz
        (a bundle before it: its .pt, read through torch); `novelty` sets how the scan
        novelty score (when the bundle has one) inflates or rejects fixes (default
        NoveltyConfig())."""
        from ipin_loc_nodes.core.wifi.novelty import NoveltyConfig  # on purpose (scipy)
        from ipin_loc_nodes.core.wifi.vae import VaeLocator, load_wifi  # on purpose (scipy)

        novelty = NoveltyConfig() if novelty is None else novelty
        return self._build('wifi', lambda comp: VaeLocator(load_wifi(comp.state, comp.meta),
                                                           novelty))

    def knn_locator(self) -> KnnLocator:
        from ipin_loc_nodes.core.wifi.knn import KnnLocator  # on purpose (scipy)

        return self._build('knn', lambda comp: KnnLocator.from_arrays(_arrays(comp), comp.meta))

    def _build(self, name: str, build):
        """build(component) -> a stage's object; a bad component is a BundleError naming its
        file."""
        comp = self.bundle.component(name)
        try:
            return build(comp)
        except (ValueError, RuntimeError, KeyError, TypeError, AttributeError,
                IndexError) as exc:  # a manifest entry of the wrong shape, bad weights
            file = self.bundle.manifest['components'][name].get('file', MANIFEST)
            raise BundleError(f'{self.path / file}: {" ".join(str(exc).split())[:200]}') \
                from None


def _arrays(component) -> dict:
    """A component's arrays as numpy (from its .npz, or the tensors of an older bundle)."""
    return {k: v.numpy() if hasattr(v, 'numpy') else v for k, v in component.state.items()}


def fusion_config(d: dict) -> FusionConfig:
    """FusionConfig from its manifest entry (`dataclasses.asdict` of one, JSON keys)."""
    d = dict(d)
    floor = dict(d.pop('floor', {}))
    if 'floor_height_m' in floor:  # bundles written before the field was renamed
        floor['storey_height_m'] = floor.pop('floor_height_m')
    if 'floor_z' in floor:
        floor['floor_z'] = {int(k): float(v) for k, v in floor['floor_z'].items()}
    return FusionConfig(**d, floor=FloorConfig(**floor))
