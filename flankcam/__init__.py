"""flankcam — 5-axis flank (swarf) milling of ruled surfaces recognised in scanned point clouds.

Units are millimetres (and mm/min) everywhere; angles are radians inside, degrees only in
program text and reports.
"""

__version__ = "0.1.0"

# flankcam's dense linear algebra is small (normal equations of a few dozen unknowns over a few
# thousand rows): a threaded BLAS only adds thread hand-offs, and on a loaded 2-core machine it
# thrashes. One BLAS thread unless the user says otherwise; numba's kernels do the parallel work.
# (Effective only when flankcam is imported before numpy, as the command line does.)
import os as _os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")
del _os, _name
