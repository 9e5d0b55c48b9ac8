"""The Fast DDS profile of ipin-loc (config/fastdds_profile.xml: a 100 ms heartbeat period).

Fast DDS reads FASTRTPS_DEFAULT_PROFILES_FILE once per process, when its first participant is
made, so `use_profile` runs before any rclpy context of the process, and node processes inherit
it from the environment. A profile the user set already is kept.
"""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping
from pathlib import Path

ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
_HERE = Path(__file__).resolve()
# The source tree (editable install) or, after colcon, share/ipin_loc_nodes/config.
CANDIDATES = (_HERE.parents[2] / 'config' / 'fastdds_profile.xml',
              Path(sys.prefix) / 'share' / 'ipin_loc_nodes' / 'config' / 'fastdds_profile.xml')


def profile_path() -> Path | None:
    return next((p for p in CANDIDATES if p.is_file()), None)


def use_profile(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Point `env` (default: this process's environment) at the profile unless one is set."""
    env = os.environ if env is None else env
    path = profile_path()
    if path is not None:
        env.setdefault(ENV, str(path))
    return env
