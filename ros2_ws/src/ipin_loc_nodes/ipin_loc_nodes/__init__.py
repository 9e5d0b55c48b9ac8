"""ipin-loc: smartphone indoor localization as a ROS 2 node graph."""

import os

# The networks run in numpy one small window at a time (core.nn_infer): OpenBLAS's threads
# only add overhead there (six times slower on a busy two-core machine), so numpy's BLAS runs
# on one thread unless the user says otherwise. OpenBLAS reads this when numpy loads, so it
# is set here, before any module of the package imports numpy; node processes inherit it.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
