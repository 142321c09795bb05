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
import sys as _sys

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")


def numba_cache_dir():
    """Where numba caches flankcam's compiled kernels unless ``NUMBA_CACHE_DIR`` says otherwise:
    ``$XDG_CACHE_HOME/flankcam/numba``, else ``~/.cache/flankcam/numba``; None without a home.

    Not numba's default (``__pycache__`` beside the sources): inside an installed package those
    folders outlive ``pip uninstall`` and shadow the subpackages of the next (editable) install
    as namespace packages.
    """
    import os

    base = os.environ.get("XDG_CACHE_HOME", "")
    if not os.path.isabs(base):  # the XDG spec: a relative value is ignored
        home = os.path.expanduser("~")
        if not os.path.isabs(home):
            return None
        base = os.path.join(home, ".cache")
    return os.path.join(base, "flankcam", "numba")


# Set before the first kernel is compiled (numba picks a function's cache folder when it is
# decorated, at the import of the module holding it); an empty value is numba's "unset".
_dir = None if _os.environ.get("NUMBA_CACHE_DIR") else numba_cache_dir()
if _dir is not None:
    _os.environ["NUMBA_CACHE_DIR"] = _dir
    if "numba.core.config" in _sys.modules:  # numba imported first: have it read the variable
        _sys.modules["numba.core.config"].reload_config()
del _os, _sys, _name, _dir
