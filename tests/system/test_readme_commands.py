"""Every shell command the README shows runs as written, and the Foxglove layout it names fits
a recording.

Each ```bash block of README.md runs as one bash script (`set -euo pipefail`) in a scratch
workspace laid out like the README assumes: this repository's `.venv`, `examples`, `ros2_ws`
and `docs`, a model in `model/` (the tests' tiny bundle) and, in `../shared/data/ipin2023/
logfiles/`, a short simulated walk of the model's building under the name of the README's
validation log. Lines are skipped or handled by the README's own marks, never by a list here:
- `# takes minutes` (longer than a minute) and `# needs ...` (a full ROS 2 install, the
  competition's server): not run;
- `# runs until Ctrl-C`: started alone, it must log `ready`, then gets SIGINT and must exit 0.
Two values are replaced so that parallel test runs cannot meet: `ROS_DOMAIN_ID=42` by this
test's leased domain and the EvaalAPI port 5000 by a free port.
"""

from __future__ import annotations

import json
import os
import re
import select
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from conftest import REPO

from ipin_loc_nodes.bag.reader import read_summary
from ipin_loc_nodes.sim import simulate

README = REPO / 'README.md'
VALIDATION_LOG = 'IPIN2023_T3_TrainingTrial01_repetition03.txt'
SKIP = re.compile(r'#\s*(takes minutes|needs )')
UNTIL_CTRL_C = re.compile(r'#\s*runs until Ctrl-C\s*$')
LINKED = ('.venv', 'examples', 'ros2_ws', 'docs')
READY_S, BLOCK_S = 120.0, 600.0


def bash_blocks(text: str) -> list[str]:
    return re.findall(r'^```bash\n(.*?)^```', text, flags=re.S | re.M)


BLOCKS = bash_blocks(README.read_text())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.fixture(scope='module')
def workspace(tmp_path_factory, sim_dir, tiny_bundle) -> Path:
    root = tmp_path_factory.mktemp('readme')
    repo = root / 'repo'
    repo.mkdir()
    for name in LINKED:
        (repo / name).symlink_to(REPO / name)
    (repo / 'model').symlink_to(tiny_bundle)
    logs = root / 'shared' / 'data' / 'ipin2023' / 'logfiles'
    # the building of sim_dir (seed 3; the building is the seed's first stream), a short walk
    walk = simulate(root / 'sim', seed=3, n_train=0, n_test=1, duration_s=120.0)[0]
    logs.mkdir(parents=True)
    (logs / VALIDATION_LOG).write_bytes(walk.read_bytes())
    return repo


_done: dict[int, subprocess.CompletedProcess] = {}


def run_block(index: int, workspace: Path, env: dict) -> subprocess.CompletedProcess:
    """Run README block `index` once per module (a later test may use what it wrote)."""
    if index in _done:
        return _done[index]
    lines = [ln for ln in BLOCKS[index].splitlines() if not SKIP.search(ln)]
    script = '\n'.join(lines)
    script = script.replace('ROS_DOMAIN_ID=42', f'ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}')
    port = str(_free_port())
    script = re.sub(r'(--port |127\.0\.0\.1:)5000\b', rf'\g<1>{port}', script)
    proc = subprocess.run(['bash', '-c', 'set -euo pipefail\n' + script], cwd=workspace,
                          env=env, capture_output=True, text=True, timeout=BLOCK_S)
    _done[index] = proc
    return proc


def run_until_ready(command: str, workspace: Path, env: dict) -> str:
    """Start a `# runs until Ctrl-C` command, wait for its 'ready', Ctrl-C it; its output."""
    proc = subprocess.Popen(['bash', '-c', f'exec {command}'], cwd=workspace, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    out, deadline = [], time.monotonic() + READY_S
    try:
        while not any(line.rstrip().endswith(': ready') for line in out):
            assert proc.poll() is None, f'exited {proc.returncode} before ready:\n{"".join(out)}'
            assert time.monotonic() < deadline, f'no ready in {READY_S:g} s:\n{"".join(out)}'
            if select.select([proc.stdout], [], [], 1.0)[0]:
                out.append(proc.stdout.readline())
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = ''.join(out) + rest
    assert proc.returncode == 0, text
    return text


def test_the_readme_has_commands_and_marks_the_long_ones():
    assert len(BLOCKS) >= 8
    # the standalone nodes, with model_dir before and after the parameter file
    standalone = [ln for b in BLOCKS for ln in b.splitlines() if UNTIL_CTRL_C.search(ln)]
    assert any(ln.index('--params-file') < ln.index('model_dir:=') for ln in standalone)
    assert any(ln.index('--params-file') > ln.index('model_dir:=') for ln in standalone)
    commands = [ln for b in BLOCKS for ln in b.splitlines() if ln and not ln.startswith('#')]
    skipped = [ln for ln in commands if SKIP.search(ln)]
    assert 'make demo' in ' '.join(skipped) and 'make test' in ' '.join(skipped)
    assert len(skipped) < len(commands) / 3, 'most commands must run in the tests'


@pytest.mark.parametrize('index', range(len(BLOCKS)))
def test_readme_block_runs(index, workspace, ros_env):
    lines = [ln for ln in BLOCKS[index].splitlines() if ln.strip() and not SKIP.search(ln)]
    if not [ln for ln in lines if not ln.startswith('#')]:
        pytest.skip('every command of this block is marked long or needs what is not here')
    until = [ln for ln in lines if UNTIL_CTRL_C.search(ln)]
    if until:
        assert len(until) == len([ln for ln in lines if not ln.startswith('#')]), \
            'a block with a command that runs until Ctrl-C holds only such commands'
        for line in until:
            out = run_until_ready(UNTIL_CTRL_C.sub('', line).strip(), workspace, ros_env)
            assert 'cannot start' not in out, out
        return
    proc = run_block(index, workspace, ros_env)
    assert proc.returncode == 0, f'{BLOCKS[index]}\n--- stdout\n{proc.stdout[-4000:]}\n' \
                                 f'--- stderr\n{proc.stderr[-4000:]}'


def _layout_topics(layout: dict) -> dict[str, set[str]]:
    """Panel -> the topics it shows (Map: followed and coloured, 3D: its topics, Plot and
    RawMessages: the topic of each message path)."""
    out = {}
    for panel, config in layout['configById'].items():
        kind = panel.split('!')[0]
        paths = [p['value'] for p in config.get('paths', [])] + \
            ([config['topicPath']] if 'topicPath' in config else [])
        topics = {re.match(r'(/[^.{\[]+)', p).group(1) for p in paths}
        if kind == 'Map':
            topics |= {config['followTopic'], *config['topicColors']}
        if kind == '3D':
            topics |= set(config['topics'])
        out[panel] = topics
    return out


def test_foxglove_layout_shows_topics_of_a_recording(workspace, ros_env):
    layout = json.loads((REPO / 'docs' / 'foxglove_layout.json').read_text())
    shown = _layout_topics(layout)
    assert '/projected_pose/fix' in shown['Map!ipinloc']
    assert {'/tf', '/pdr/pose', '/wifi/pose', '/fused_pose', '/projected_pose'} <= \
        shown['3D!ipinloc']
    assert '/projected_pose' in shown['Plot!covariance']
    assert shown['Plot!diagnostics'] == {'/diagnostics'}

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node['first']) + \
            leaves(node['second'])
    assert sorted(leaves(layout['layout'])) == sorted(layout['configById'])

    index = next(i for i, b in enumerate(BLOCKS) if '--record poses.mcap' in b)
    proc = run_block(index, workspace, ros_env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    recorded = read_summary(workspace / 'poses.mcap').topics
    for panel, topics in shown.items():
        missing = topics - set(recorded)
        assert not missing, f'{panel} shows {sorted(missing)}, not in a --record file'
    # the Path goes out every path_period_s of wall time: a short run may end before one
    assert all(recorded[t].message_count > 0 for t in
               ('/projected_pose/fix', '/projected_pose', '/tf', '/diagnostics'))
