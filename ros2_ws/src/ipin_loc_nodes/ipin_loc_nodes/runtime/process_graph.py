"""Run the five ipin-loc nodes as separate OS processes, without `ros2 launch`.

Each node's output lines come out prefixed with its name; `stop()` (also on Ctrl-C or SIGTERM
in the `ipin-loc graph` command) sends SIGINT to every node, waits, then SIGKILLs stragglers.
Children get PR_SET_PDEATHSIG, so even a SIGKILLed runner leaves no orphan nodes behind.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TextIO

from ipin_loc_msgs_py.topics import NODES

STOP_TIMEOUT_S = 5.0
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass  # not Linux: stop() still cleans up


def node_command(name: str, model_dir: str | Path | None = None, params_file: str | Path | None
                 = None, namespace: str | None = None,
                 overrides: Mapping[str, object] | None = None) -> list[str]:
    """argv that starts one node in this interpreter, with its ROS arguments."""
    argv = [sys.executable, '-m', f'ipin_loc_nodes.{name}', '--ros-args']
    if namespace:
        argv += ['-r', f'__ns:=/{namespace.strip("/")}']
    if params_file:
        argv += ['--params-file', str(params_file)]
    if model_dir is not None:
        argv += ['-p', f'model_dir:={Path(model_dir).resolve()}']
    for key, value in (overrides or {}).items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        argv += ['-p', f'{key}:={text}']
    return argv


class NodeProcess:
    """One node process and the thread that copies its output, line by line, prefixed."""

    def __init__(self, name: str, argv: list[str], env: Mapping[str, str], out: TextIO,
                 lock: threading.Lock) -> None:
        self.name = name
        self.argv = argv
        self.lines: list[str] = []
        self.proc = subprocess.Popen(argv, env=dict(env), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     bufsize=1, preexec_fn=_die_with_parent)
        self._thread = threading.Thread(target=self._pump, args=(out, lock), daemon=True,
                                        name=f'log-{name}')
        self._thread.start()

    def _pump(self, out: TextIO, lock: threading.Lock) -> None:
        for line in self.proc.stdout:
            line = line.rstrip('\n')
            self.lines.append(line)
            with lock:
                out.write(f'[{self.name}] {line}\n')
                out.flush()

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def join_output(self, timeout: float = 2.0) -> None:
        self._thread.join(timeout)


class ProcessGraph:
    """The five nodes of ipin-loc, one process each."""

    def __init__(self, model_dir: str | Path, params_file: str | Path | None = None,
                 namespace: str | None = None, env: Mapping[str, str] | None = None,
                 overrides: Mapping[str, Mapping[str, object]] | None = None,
                 out: TextIO | None = None, nodes: tuple[str, ...] = NODES,
                 qos_mode: str | None = None) -> None:
        self.model_dir = model_dir
        self.params_file = params_file
        self.namespace = namespace
        self.env = {**(env if env is not None else os.environ), 'PYTHONUNBUFFERED': '1',
                    'RCUTILS_COLORIZED_OUTPUT': '0'}
        self.overrides = {name: dict((overrides or {}).get(name, {})) for name in nodes}
        if qos_mode is not None:  # every node's `qos` parameter (ipin_loc_msgs_py.qos)
            for name in nodes:
                self.overrides[name]['qos'] = qos_mode
        self.out = out or sys.stdout
        self.node_names = nodes
        self.nodes: dict[str, NodeProcess] = {}
        self._lock = threading.Lock()

    def start_node(self, name: str) -> NodeProcess:
        argv = node_command(name, self.model_dir, self.params_file, self.namespace,
                            self.overrides.get(name))
        self.nodes[name] = NodeProcess(name, argv, self.env, self.out, self._lock)
        return self.nodes[name]

    def start(self) -> ProcessGraph:
        for name in self.node_names:
            self.start_node(name)
        return self

    def dead(self) -> dict[str, int]:
        """Nodes that have exited, with their exit status."""
        return {n: p.returncode for n, p in self.nodes.items() if p.returncode is not None}

    def stop_node(self, name: str, timeout: float = STOP_TIMEOUT_S,
                  sig: int = signal.SIGINT) -> int:
        proc = self.nodes[name]
        proc.signal(sig)
        try:
            rc = proc.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.signal(signal.SIGKILL)
            rc = proc.proc.wait()
        proc.join_output()
        return rc

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> dict[str, int]:
        """SIGINT every node, wait up to `timeout` in all, SIGKILL the rest; exit statuses."""
        for proc in self.nodes.values():
            proc.signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes = {}
        for name, proc in self.nodes.items():
            try:
                codes[name] = proc.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.signal(signal.SIGKILL)
                codes[name] = proc.proc.wait()
            proc.join_output()
        return codes

    def __enter__(self) -> ProcessGraph:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
