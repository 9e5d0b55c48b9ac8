"""The main job and the ablation, end to end on simulated data (tiny epochs): what `make demo`
and `ipin-loc ablate` print is what the repository's own run and eval paths compute."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

STAGES = ('deep PDR alone', 'WiFi VAE alone', 'Kalman fusion', 'KF + projection (batch)',
          'ROS 2 graph output (EST.csv)')


def _png_is_a_picture(path) -> None:
    from matplotlib.image import imread

    img = imread(path)
    assert img.ndim == 3 and img.shape[1] > img.shape[0] > 300, img.shape
    assert float(np.std(img[..., :3])) > 0.05  # not a blank canvas


# `make demo` with less data so that it stays a test: 8 training walks of 150 s (two routes, four
# walkers each), 10 deep PDR epochs, two test walks repeating those routes.
SMALL_DEMO = ['--train-walks', '8', '--route-repeats', '4', '--walk-duration', '150',
              '--test-walks', '2', '--epochs', '10']


def _rows(text: str) -> dict[str, tuple[float, ...]]:
    """The demo's table: stage -> (n, mean, median, p75, p90)."""
    rows = {}
    for label in STAGES:
        m = re.search(re.escape(label) + r'\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)',
                      text)
        assert m, f'no row {label!r} in:\n{text}'
        rows[label] = tuple(float(v) for v in m.groups())
    return rows


def test_demo_streams_the_test_walks_and_every_stage_does_its_job(ros_env, tmp_path):
    from ipin_loc_nodes.data.estimates import read_est_csv

    out = tmp_path / 'demo'
    proc = subprocess.run([sys.executable, '-m', 'ipin_loc_nodes.cli', 'demo', *SMALL_DEMO,
                           '--out', str(out)], env=ros_env, capture_output=True, text=True,
                          timeout=1800)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout
    for n in range(1, 6):
        assert f'=== [{n}/5]' in text
    assert '8 training logs, 2 test logs' in text
    assert text.count('real-time factor') == 2  # each test walk streamed, not --batch
    rows = _rows(text)
    pdr, wifi, kf, projected, graph = (rows[label] for label in STAGES)
    assert graph[0] > 15 and all(r[0] == graph[0] for r in rows.values())
    # the streamed EST.csv scores exactly like the batch replay of the same core objects
    assert graph == projected
    assert 'streaming vs batch: max position difference 0.00e+00 m' in text
    # every stage does its job (p75, metres; a wrong floor alone would cost 15 m):
    assert wifi[3] < 6.0  # the VAE places scans without drift
    assert kf[3] < 0.8 * pdr[3]  # WiFi corrects the drift of the dead reckoning
    assert kf[3] < 2.0 * wifi[3]  # the fusion stays near WiFi's noise: it adds no drift
    assert graph[3] <= 1.05 * kf[3]  # projecting onto the training paths does not hurt
    assert graph[3] < 5.0  # 3.85 m measured; PDR alone 12.2 m, a wrong floor 15 m
    for name in ('sim_test_01', 'sim_test_02'):
        est = read_est_csv(out / 'est' / f'{name}.csv')
        assert len(est) > 100 and np.allclose(np.diff(est.t), 0.5, atol=1e-6)
        _png_is_a_picture(out / 'trajectories' / f'{name}.png')


def test_ablation_rows_are_what_run_and_eval_give(sim_dir, tmp_path, capsys):
    from ipin_loc_nodes.cli import main
    from ipin_loc_nodes.data.estimates import read_est_csv
    from ipin_loc_nodes.data.getsensordata import parse_logfile
    from ipin_loc_nodes.offline.evaluation import score_log

    out = tmp_path / 'ablation'
    assert main(['ablate', '--data', str(sim_dir), '--val-pattern', 'test', '--epochs', '1',
                 '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    rows = json.loads((out / 'ablation.json').read_text())
    table = (out / 'ablation.md').read_text()
    from ipin_loc_nodes.offline.ablation import VARIANTS

    assert len(rows) == 20 + 2 * len(VARIANTS)  # every stage and setting, two rows a variant
    assert {r['group'] for r in rows} == {'classic', 'deep', 'mixed', 'variant'}
    log = sim_dir / 'sim_test_01.txt'
    n_scored = len(parse_logfile(log).posi) - 1
    for r in rows:
        assert r['n'] == n_scored, r
        assert 0.0 <= r['median'] <= r['p75'] <= r['p90'] and np.isfinite(r['mean']), r
        assert f"| {r['group']} | {r['name']} | {r['n']} | {r['mean']:.2f} |" in table, r
    assert table.split('\n\nValidation:')[0].strip() in printed
    # the row of the trained model's default configuration (its default PDR + the VAE)
    from ipin_loc_nodes.data.model import Model
    default = {'deep': ': full system', 'weinberg': 'full system with Weinberg instead of the '
               'deep PDR'}[Model.load(out / 'model_base').default_pdr]
    full = next(r for r in rows if r['name'].endswith(default))
    est = tmp_path / 'EST.csv'
    assert main(['run', '--batch', '--model', str(out / 'model_base'), '--log', str(log),
                 '--out', str(est)]) == 0
    errors = score_log(parse_logfile(log), read_est_csv(est)).errors  # via EST.csv: to ~1e-6 m
    assert full['mean'] == pytest.approx(float(np.mean(errors)), abs=1e-5)
    assert full['p75'] == pytest.approx(float(np.percentile(errors, 75)), abs=1e-5)
    _png_is_a_picture(out / 'trajectories' / 'sim_test_01.png')
