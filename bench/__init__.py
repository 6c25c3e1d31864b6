"""Running the protocol, storing results, tables, figures and the performance harness.

Our matrices are tiny (12x12 at most on the hot paths): BLAS threads only contend with
Taichi's and Open3D's for the machine's cores, so the benchmark runs BLAS on one thread
unless the user has set ``OPENBLAS_NUM_THREADS`` (this must happen before NumPy loads).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
