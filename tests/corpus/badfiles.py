"""A corpus of broken and hostile input files, generated small and the same on every run.

Every entry point is run against it (tests/corpus/test_entry_points.py, tests/nodes/
test_hostile_messages.py): each file must give a one-line error or counted skips, never a
traceback. Kinds:
  bad_logs      GetSensorData files with nothing usable (LogfileError everywhere)
  damaged_logs  usable logs with hostile lines (glitched stamps, separators, huge numbers,
                a huge line): counted skips, and the good lines give the same result
  bad_mcaps     MCAP files cut short, with flipped bits, a foreign schema, no summary
  bad_bundles   model bundles with damaged .npz/.pt files, lying or hostile manifests
Nothing here is committed: the files are written into a test's temporary folder.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from collections.abc import Iterable
from pathlib import Path

MOTION_CYCLE = ('ACCE', 'GYRO', 'MAGN', 'AHRS', 'PRES')
HEADER = ['% LogFile created by the GetSensorData App (corpus)', '% Version 2.21 (corpus)']


def sensor_line(tag: str, t: float, i: int = 0) -> str:
    if tag in ('ACCE', 'GYRO', 'MAGN'):
        return f'{tag};{t:.4f};{t + 9000:.4f};{0.1 * (i % 7):.3f};0.2;9.8;3'
    if tag == 'AHRS':
        return f'AHRS;{t:.4f};{t + 9000:.4f};1.0;2.0;{i % 360}.0;0.1;0.2;0.3;3'
    if tag == 'PRES':
        return f'PRES;{t:.4f};{t + 9000:.4f};976.{i % 10};3'
    raise ValueError(tag)


def imu_lines(t0: float, n: int, tags: tuple[str, ...] = MOTION_CYCLE,
              dt: float = 0.01) -> list[str]:
    """n valid sensor lines from t0, one every dt, tags in turn."""
    return [sensor_line(tags[i % len(tags)], t0 + i * dt, i) for i in range(n)]


def glitched(line: str, t: float) -> str:
    """The line with its AppTimestamp replaced."""
    fields = line.split(';')
    fields[1] = repr(float(t))
    return ';'.join(fields)


def write_log(path: Path, lines: Iterable[str], header: bool = True) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('\n'.join([*(HEADER if header else []), *lines]) + '\n', encoding='utf-8')
    return path


def walk_lines(t0: float = 10.0, seconds: float = 60.0) -> list[str]:
    """A short walk a model can localize: sensors at 50 Hz each, WiFi every 2 s, landmarks
    (the simulated building's datum) every 20 s."""
    lines, i, t = [], 0, t0
    while t < t0 + seconds:
        lines += [sensor_line(tag, t + k * 0.001, i) for k, tag in enumerate(MOTION_CYCLE)]
        if i % 100 == 0:
            lines.append(f'WIFI;{t + 0.006:.4f};{t + 9000:.4f};net;aa:bb:cc:00:00:01;2437;-60')
        if i % 1000 == 0:
            lines.append(f'POSI;{t + 0.007:.4f};{i // 1000 + 1};38.196882787529;16.55194335257;'
                         '0;100')
        i, t = i + 1, t0 + (i + 1) * 0.02
    return lines


def bad_logs(folder: Path) -> dict[str, Path]:
    """Logs with nothing usable: every entry point must say so in one line."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = random.Random(19)
    out = {
        'empty': write_log(folder / 'empty.txt', [], header=False),
        'headers_only': write_log(folder / 'headers_only.txt', ['% a', '%'] * 10),
        'unknown_tags': write_log(folder / 'unknown_tags.txt', ['FOO;1;2', 'acce;1;2;3;4;5'] * 10),
        'huge_numbers': write_log(folder / 'huge_numbers.txt', [
            'ACCE;' + '9' * 5000 + ';1;2;3;4;3', 'ACCE;1e400;1;2;3;4;3', 'GYRO;nan;1;2;3;4;3',
            'WIFI;' + '9' * 400 + ';1;s;aa;2437;-60', 'MAGN;1e12;1;2;3;4;3', 'PRES;-5;1;900;3']),
        'one_huge_line': write_log(folder / 'one_huge_line.txt', ['BLUE;1;' + 'x' * 200_000]),
        'posi_wifi_only': write_log(folder / 'posi_wifi_only.txt', [
            'POSI;1.0;1;38.196882787529;16.55194335257;0;100',
            'WIFI;2.0;1;net;aa:bb:cc:00:00:01;2437;-60',
            'POSI;9.0;2;38.196882787529;16.55194335257;0;100']),
    }
    path = folder / 'binary.txt'
    path.write_bytes(bytes(rng.randrange(256) for _ in range(8192)))
    out['binary'] = path
    path = folder / 'utf16.txt'
    path.write_text('\n'.join(imu_lines(1.0, 50)), encoding='utf-16')
    out['utf16'] = path
    path = folder / 'folder.txt'
    path.mkdir(exist_ok=True)
    out['folder'] = path
    return out


# What a log with no usable line may not be: `run --batch` and `run` refuse these too.
NOT_LOCALIZABLE = ('posi_wifi_only',)


def damaged_logs(folder: Path, base: list[str]) -> dict[str, Path]:
    """A usable log (`base`, its lines) and the same with hostile lines spread through it
    (after its first landmark): these are counted skips, so both give the same estimates."""
    folder = Path(folder)
    start = next(i for i, line in enumerate(base) if line.startswith('POSI;')) + 1
    n = len(base) - start
    stamp = float(base[start + n // 5].split(';')[1])
    walk = list(base)
    ssid = 'caf\u2028e\x1c\x85'  # str.splitlines breaks a line at each of these
    walk.insert(start + n // 5, f'WIFI;{stamp:.4f};1;{ssid};aa:bb:cc:dd:ee:ff;2437;-60')
    hostile = [glitched(walk[start + n // 3], 1e12), glitched(walk[start + n // 2], 1e9),
               glitched(walk[start + n // 2 + 7], 0.5),
               'ACCE;' + '9' * 400 + ';1;2;3;4;3', 'WIFI;30.1;1;s;aa:bb;' + '9' * 5000 + ';-60',
               'PRES;1e10;1;900;3', 'BLUE;30.2;' + 'ab;' * 40_000, 'ACCE;nan;1;2;3;4;3',
               '\x00\x00\x00', 'POSI;1;1;95.0;16.5;0;100']
    lines = list(walk)
    for k, line in enumerate(reversed(hostile)):
        lines.insert(start + n // 4 + (len(hostile) - k) * (n // 40), line)
    return {'walk': write_log(folder / 'walk.txt', walk, header=False),
            'hostile_walk': write_log(folder / 'hostile_walk.txt', lines, header=False)}


# The skips hostile_walk has beyond walk's, by reason.
HOSTILE_WALK_SKIPS = {'stamp out of range': 2, 'glitched timestamp': 1,
                      'non-monotonic timestamp': 1, 'non-finite field': 3, 'line too long': 1,
                      'unknown tag': 1, 'value out of range': 1}


# ----------------------------------------------------------------------------- MCAP


def bad_mcaps(folder: Path, good: Path) -> dict[str, Path]:
    """Damaged copies of a good MCAP (and files that are none)."""
    from mcap.writer import IndexType, Writer

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = Path(good).read_bytes()
    rng = random.Random(19)
    out = {}

    def put(name: str, content: bytes) -> None:
        path = folder / f'{name}.mcap'
        path.write_bytes(content)
        out[name] = path

    put('empty', b'')
    put('text', b'ACCE;1;2;3\n' * 100)
    put('truncated_half', data[:len(data) // 2])
    put('truncated_footer', data[:-20])
    put('magic_only', data[:8])
    flipped = bytearray(data)
    for i in rng.sample(range(200, len(data) // 2), 16):  # inside the first chunk
        flipped[i] ^= 0x55
    put('flipped_chunk', bytes(flipped))
    zeroed = bytearray(data)
    zeroed[len(data) - 600:len(data) - 100] = bytes(500)  # the summary section
    put('zeroed_summary', bytes(zeroed))

    def written(name: str, profile: str, schema: str, encoding: str = 'cdr',
                summary: bool = True) -> None:
        path = folder / f'{name}.mcap'
        with open(path, 'wb') as f:
            writer = Writer(f, use_summary_offsets=summary, use_statistics=summary,
                            index_types=IndexType.ALL if summary else IndexType.NONE)
            writer.start(profile=profile, library='corpus')
            sid = writer.register_schema(name=schema, encoding='ros2msg', data=b'string data')
            cid = writer.register_channel(topic='/x', message_encoding=encoding, schema_id=sid)
            writer.add_message(channel_id=cid, log_time=1, publish_time=1, data=b'\0\1\0\0')
            writer.finish()
        out[name] = path

    written('foreign_schema', 'ros2', 'this/msg/X')  # `import this` prints the Zen of Python
    written('module_schema', 'ros2', 'os/msg/path')
    written('bad_type_name', 'ros2', '../../x')
    written('not_ros2_profile', 'x', 'std_msgs/msg/String')
    written('not_cdr', 'ros2', 'std_msgs/msg/String', encoding='json')
    written('no_statistics', 'ros2', 'std_msgs/msg/String', summary=False)
    return out


def lying_bag_dir(folder: Path, good: Path) -> Path:
    """A rosbag2 directory whose metadata.yaml names the MCAP but lies about its counts."""
    import yaml

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(good, folder / 'data_0.mcap')
    from mcap.reader import make_reader

    with open(good, 'rb') as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    meta = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    meta['relative_file_paths'] = ['data_0.mcap']
    meta['files'] = [{'path': 'data_0.mcap', 'starting_time': meta['starting_time'],
                      'duration': meta['duration'], 'message_count': meta['message_count']}]
    for entry in meta['topics_with_message_count']:
        entry['message_count'] = 0  # the lie
    meta['message_count'] = 0
    (folder / 'metadata.yaml').write_text(yaml.safe_dump(
        {'rosbag2_bagfile_information': meta}, sort_keys=False))
    return folder


# ----------------------------------------------------------------------------- bundles


def bad_bundles(folder: Path, good: Path) -> dict[str, Path]:
    """Damaged copies of a good model bundle (each a folder)."""
    import numpy as np
    import torch

    folder = Path(folder)
    out = {}

    def copy(name: str) -> Path:
        path = folder / name
        shutil.copytree(good, path)
        out[name] = path
        return path

    def manifest(path: Path) -> dict:
        return json.loads((path / 'manifest.json').read_text())

    def rewrite(path: Path, text: str) -> None:
        (path / 'manifest.json').write_text(text)

    entries = manifest(Path(good))['components']
    for comp in ('paths', 'knn', 'pdr', 'wifi'):  # the file each is read from: .npz or .pt
        path = copy(f'truncated_{comp}')
        read = path / entries[comp].get('arrays', entries[comp]['file'])
        data = read.read_bytes()
        read.write_bytes(data[:len(data) // 3])
    path = copy('flipped_wifi')
    read = path / entries['wifi'].get('arrays', entries['wifi']['file'])
    data = bytearray(read.read_bytes())
    for i in range(100, len(data), len(data) // 40):
        data[i] ^= 0xFF
    read.write_bytes(bytes(data))
    path = copy('components_list')
    m = manifest(path)
    m['components'] = list(m['components'])
    rewrite(path, json.dumps(m))
    path = copy('entry_without_file')
    m = manifest(path)
    for entry in m['components'].values():
        entry.pop('file')
    rewrite(path, json.dumps(m))
    path = copy('entry_outside')
    m = manifest(path)
    m['components']['pdr']['file'] = str(Path(good).resolve() / 'pdr.pt')  # absolute
    m['components']['paths']['arrays'] = os.path.relpath(Path(good) / 'paths.npz', path)
    rewrite(path, json.dumps(m))
    path = copy('entry_not_object')
    m = manifest(path)
    m['components']['pdr'] = 'pdr.pt'
    rewrite(path, json.dumps(m))
    path = copy('manifest_not_json')
    rewrite(path, '{"format_version": 1, "frame": ')
    path = copy('manifest_deep')
    rewrite(path, '[' * 100_000)
    path = copy('manifest_huge_int')
    m = manifest(path)
    rewrite(path, json.dumps(m).replace('"format_version": 1', '"format_version": ' + '9' * 5000))
    path = copy('manifest_bad_window')
    m = manifest(path)
    m['window'] = {'rate_hz': 'fast'}
    rewrite(path, json.dumps(m))
    def poison(path: Path, comp: str, value: float) -> None:
        """The first float array of the file `comp` is read from, all `value`."""
        read = path / entries[comp].get('arrays', entries[comp]['file'])
        if read.suffix == '.pt':
            state = torch.load(read, weights_only=True)
            key = next(k for k, v in state.items()
                       if hasattr(v, 'dtype') and v.dtype.is_floating_point)
            state[key] = torch.full_like(state[key], value)
            torch.save(state, read)
            return
        with np.load(read) as npz:
            arrays = {k: npz[k] for k in npz.files}
        key = next(k for k, v in arrays.items() if v.dtype.kind == 'f')
        arrays[key] = np.full_like(arrays[key], value)
        with read.open('wb') as f:  # np.savez would append .npz to another suffix
            np.savez(f, **arrays)

    path = copy('nan_weights')
    poison(path, 'pdr', float('nan'))
    poison(path, 'wifi', float('inf'))
    path = copy('nan_arrays')
    poison(path, 'knn', float('nan'))
    return out


# ----------------------------------------------------------------------------- HTTP


class ScriptedServer:
    """A hostile EvaalAPI server: `answer(handler)` writes every reply by hand."""

    def __init__(self, answer) -> None:
        import threading
        from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

        class Handler(BaseHTTPRequestHandler):
            protocol_version = 'HTTP/1.1'

            def log_message(self, *args) -> None:
                pass

            def do_GET(self) -> None:
                answer(self)

            do_POST = do_GET

        self.httpd = ThreadingHTTPServer(('127.0.0.1', 0), Handler)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    @property
    def base_url(self) -> str:
        return f'http://127.0.0.1:{self.httpd.server_address[1]}/evaalapi/'

    def __enter__(self) -> ScriptedServer:
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def reply(handler, code: int, body: bytes, headers: dict | None = None) -> None:
    handler.send_response(code)
    for k, v in (headers or {'Content-Length': str(len(body))}).items():
        handler.send_header(k, v)
    handler.end_headers()
    handler.wfile.write(body)


NOT_STARTED = b'0.000,-1.000,3.000,15.000,0.000,0.000,0.000,'
# Hostile answers to the first call of `ipin-loc evaal` (state), each a one-line error.
HOSTILE_STATES = {
    'inf_floor': lambda h: reply(h, 200, NOT_STARTED + b'16.55,38.19,inf'),
    'nan_position': lambda h: reply(h, 200, NOT_STARTED + b'nan,38.19,0'),
    'inf_number': lambda h: reply(h, 200, b'0.000,inf,3.000,15.000,0,0,0,16.55,38.19,0'),
    'garbage': lambda h: reply(h, 200, bytes(range(256))),
    'huge_number': lambda h: reply(h, 200, b'9' * 5000 + b',-1,3,15,0,0,0,16.55,38.19,0'),
    'server_error': lambda h: reply(h, 500, b'Internal Server Error'),
    'not_found': lambda h: reply(h, 404, b'No such trial'),
    'too_fast': lambda h: reply(h, 423, b'Too fast'),
    'redirect_loop': lambda h: reply(h, 302, b'', {'Location': h.path, 'Content-Length': '0'}),
    'cut_short': lambda h: (reply(h, 200, b'5\r\nab', {'Transfer-Encoding': 'chunked'}),
                            setattr(h, 'close_connection', True)),
}
