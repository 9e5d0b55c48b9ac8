#!/usr/bin/env python3
"""GetSensorData logfile -> rosbag2-style MCAP: `python tools/logfile_to_mcap.py LOG OUT
--model MODEL_DIR` (or --datum LAT,LON, or --log-frame).

The same command as `ipin-loc convert` (its options, checks and messages).
"""

import sys

from ipin_loc_nodes.cli import main

if __name__ == '__main__':
    sys.exit(main(['convert', *sys.argv[1:]]))
