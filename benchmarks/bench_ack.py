#!/usr/bin/env python3
"""How long the player waits for its acknowledgements after the last message, with Fast DDS's
default heartbeat period (3 s) and with the project's profile (config/fastdds_profile.xml,
100 ms): `ipin-loc play --max` of a simulated log to a counting subscriber, N runs each.

    python benchmarks/bench_ack.py [--runs 3]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.reader import read_summary
from ipin_loc_nodes.runtime.dds_profile import ENV, profile_path
from ipin_loc_nodes.runtime.domain_lease import lease_domain
from ipin_loc_nodes.sim import simulate

REPO = Path(__file__).resolve().parents[1]
SUBSCRIBER = REPO / 'tests' / 'ros_count_subscriber.py'
# Fast DDS's own default, spelled out (an empty profiles file is an error)
DEFAULT = ('<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">'
           '<data_writer profile_name="default" is_default_profile="true"><times>'
           '<heartbeatPeriod><sec>3</sec><nanosec>0</nanosec></heartbeatPeriod>'
           '</times></data_writer></profiles>\n')


def once(bag: Path, profile: Path, domain: int) -> float:
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE':
           'LOCALHOST', ENV: str(profile)}
    sub = subprocess.Popen([sys.executable, str(SUBSCRIBER), str(bag), '20'], env=env,
                           stdout=subprocess.PIPE, text=True)
    try:
        assert sub.stdout.readline().strip() == 'READY'
        topics = list(read_summary(bag).topics)
        res = subprocess.run([sys.executable, '-m', 'ipin_loc_nodes.cli', 'play', str(bag),
                              '--max', '--wait-for-subscribers', *topics], env=env,
                             capture_output=True, text=True, timeout=300)
        found = re.search(r'acknowledged ([0-9.]+) s after', res.stdout)
        if res.returncode or not found:
            raise SystemExit(f'play failed:\n{res.stdout}\n{res.stderr}')
        return float(found[1])
    finally:
        sub.kill()
        sub.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=3)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='ipin-ack-'))
    log = simulate(tmp / 'sim', seed=7, n_train=1, n_test=0, duration_s=100.0)[0]
    bag = tmp / 'log.mcap'
    convert(log, bag)
    empty = tmp / 'default.xml'
    empty.write_text(DEFAULT)
    with lease_domain() as lease:
        for name, profile in (('Fast DDS default (3 s heartbeat)', empty),
                              ('ipin-loc profile (100 ms heartbeat)', profile_path())):
            waits = [once(bag, profile, lease.id) for _ in range(args.runs)]
            print(f'{name}: acknowledged {", ".join(f"{w:.2f}" for w in waits)} s after the '
                  'last message', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
