#!/usr/bin/env python3
"""The README's pictures, made from the code: docs/node_graph.png (the five nodes and the
topics between them, as the nodes themselves subscribe and publish: tools/node_reference.py)
and docs/trajectory.png (`ipin-loc plot --model` of a validation log: landmarks, every stage).

    .venv/bin/python docs/make_figures.py [--model MODEL_DIR] [--log LOG.txt]

Without --model, a model is trained on the validation split's training logs of the IPIN 2023
data (`ipin-loc train --exclude repetition03`, a few minutes) into out/figures/model; without
the real logs, on simulated walks.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402 (after the backend)
from matplotlib.patches import FancyBboxPatch  # noqa: E402

from ipin_loc_msgs_py import topics  # noqa: E402
from ipin_loc_msgs_py.topics import NODES  # noqa: E402

from ipin_loc_nodes.cli import main as ipin_loc  # noqa: E402
from ipin_loc_nodes.sim import simulate  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / 'docs'
DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'
LOG = 'IPIN2023_T3_TrainingTrial01_repetition03.txt'
# Topics that are plumbing, not data flow: drawn in the legend line, not as arrows.
PLUMBING = {topics.DIAGNOSTICS, topics.STREAM_MARKS, topics.TF, topics.END_OF_LOG}
SOURCE, SINK = 'ipin-loc play\nor sensor drivers', 'your node,\nFoxglove, EST.csv'
PLACE = {SOURCE: (0.0, 2.0), 'imu_windower': (3.4, 3.4), 'deep_pdr': (6.6, 3.4),
         'wifi_locator': (4.9, 0.6), 'kalman_fusion': (9.6, 2.0), 'projection': (12.6, 2.0),
         SINK: (16.9, 2.0)}
HALF_W, HALF_H = 0.9, 0.42  # box size


def _reference():
    spec = importlib.util.spec_from_file_location('node_reference',
                                                  REPO / 'tools' / 'node_reference.py')
    module = sys.modules['node_reference'] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def edges(refs) -> dict[tuple[str, str], list[str]]:
    """(from, to) -> topics, from what each node subscribes and publishes."""
    published = {e.topic: r.name for r in refs for e in r.publishes}
    subscribed = {}
    for r in refs:
        for e in r.subscribes:
            subscribed.setdefault(e.topic, set()).add(r.name)
    out: dict[tuple[str, str], list[str]] = {}
    for topic, readers in subscribed.items():
        if topic in PLUMBING:
            continue
        for reader in sorted(readers):
            out.setdefault((published.get(topic, SOURCE), reader), []).append(topic)
    projection = next(r for r in refs if r.name == 'projection')
    out[('projection', SINK)] = [e.topic for e in projection.publishes
                                 if e.topic not in PLUMBING]
    return out


def draw_node_graph(refs, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(17, 5.6))
    for name, (x, y) in PLACE.items():
        outside = name in (SOURCE, SINK)
        ax.add_patch(FancyBboxPatch((x - HALF_W, y - HALF_H), 2 * HALF_W, 2 * HALF_H,
                                    boxstyle='round,pad=0.05', lw=1.4,
                                    fc='#f2f2f2' if outside else '#dbe9f7',
                                    ec='#777777' if outside else '#1f4e79'))
        ax.text(x, y, name, ha='center', va='center', fontsize=11,
                family='monospace' if not outside else None,
                weight='normal' if outside else 'bold')
    for (a, b), names in edges(refs).items():
        (x0, y0), (x1, y1) = PLACE[a], PLACE[b]
        ax.annotate('', xy=(x1 - HALF_W - 0.05, y1), xytext=(x0 + HALF_W + 0.05, y0),
                    arrowprops=dict(arrowstyle='-|>', lw=1.3, color='#444444',
                                    shrinkA=0, shrinkB=0))
        below = b == SINK  # its three topics would cover the boxes above the arrow
        ax.text((x0 + x1) / 2, (y0 + y1) / 2 + (-0.12 if below else 0.12),
                '\n'.join(sorted(names)), ha='center', va='top' if below else 'bottom',
                fontsize=8.5, family='monospace', color='#1a1a1a',
                bbox=dict(fc='white', ec='none', alpha=0.85, pad=1.0))
    ax.text(8.4, -0.45, 'every node also publishes /diagnostics and /stream_marks; '
            'deep_pdr and kalman_fusion the odom and map transforms (/pdr/odom, /map_to_odom, '
            '/tf)', ha='center', fontsize=9, color='#555555')
    ax.set_xlim(-1.1, 18.0)
    ax.set_ylim(-0.75, 4.1)
    ax.axis('off')
    ax.set_title('ipin-loc: the ROS 2 node graph (topics as the nodes declare them)',
                 fontsize=13)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def model_for_figures(work: Path) -> tuple[Path, Path]:
    """(model, log): the validation split of the real logs, or simulated walks."""
    model = REPO / 'out' / 'figures' / 'model'
    if DATA.is_dir() and (DATA / LOG).is_file():
        if not (model / 'manifest.json').is_file():
            ipin_loc(['train', '--logs', str(DATA), '--exclude', 'repetition03', '--out',
                      str(model)])
        return model, DATA / LOG
    sim = simulate(work / 'sim', seed=0, n_train=8, n_test=1, route_repeats=4)
    ipin_loc(['train', '--logs', *[str(p) for p in sim if 'train' in p.name], '--out',
              str(work / 'model')])
    return work / 'model', next(p for p in sim if 'test' in p.name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', type=Path, help='model for the trajectory (default: train)')
    parser.add_argument('--log', type=Path, help=f'log to draw (default: {LOG})')
    args = parser.parse_args(argv)
    reference = _reference()
    with tempfile.TemporaryDirectory(prefix='figures-') as tmp:
        tiny = reference.tiny_model(Path(tmp) / 'tiny')
        print(draw_node_graph([reference.describe(n, tiny) for n in NODES],
                              DOCS / 'node_graph.png'))
        model, log = (args.model, args.log) if args.model else model_for_figures(Path(tmp))
        log = args.log or log or DATA / LOG
        return ipin_loc(['plot', '--log', str(log), '--model', str(model), '--out',
                         str(DOCS / 'trajectory.png')])


if __name__ == '__main__':
    sys.exit(main())
