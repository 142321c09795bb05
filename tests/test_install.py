"""What an installed flankcam leaves where: numba's compiled kernels go to a per-user cache
folder, never into the package (whose leftover __pycache__ folders would shadow the
subpackages of the next install)."""

import os
import subprocess
import sys
from pathlib import Path

import flankcam

PACKAGE = Path(flankcam.__file__).parent


def _python(code, env):
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


def _env(**values):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "HOME")}
    env.update({k: str(v) for k, v in values.items()})
    return env


SHOW = "import os, flankcam, numba; print(os.environ['NUMBA_CACHE_DIR'], numba.config.CACHE_DIR)"


def test_the_cache_folder_is_per_user(tmp_path):
    home = tmp_path / "home"
    expected = home / ".cache" / "flankcam" / "numba"
    assert _python(SHOW, _env(HOME=home)) == f"{expected} {expected}"
    xdg = tmp_path / "xdg"
    expected = xdg / "flankcam" / "numba"
    assert _python(SHOW, _env(HOME=home, XDG_CACHE_HOME=xdg)) == f"{expected} {expected}"
    # the XDG spec: a relative XDG_CACHE_HOME is ignored
    expected = home / ".cache" / "flankcam" / "numba"
    assert _python(SHOW, _env(HOME=home, XDG_CACHE_HOME="rel")) == f"{expected} {expected}"


def test_a_cache_folder_the_user_chose_is_kept(tmp_path):
    mine = tmp_path / "mine"
    env = _env(HOME=tmp_path / "home", NUMBA_CACHE_DIR=mine)
    assert _python(SHOW, env) == f"{mine} {mine}"
    # numba imported before flankcam still caches flankcam's kernels in flankcam's folder
    code = "import numba, os, flankcam; print(numba.config.CACHE_DIR)"
    assert _python(code, _env(HOME=tmp_path / "h2")) == str(
        tmp_path / "h2" / ".cache" / "flankcam" / "numba")


def test_a_compiled_kernel_is_cached_outside_the_package(tmp_path):
    before = {p: p.stat().st_mtime_ns for p in PACKAGE.rglob("*.nb[ic]")}
    code = ("import numpy as np; from flankcam.filter.grid import descents; "
            "print(descents(np.array([3, 1, 2, 0])))")
    assert _python(code, _env(HOME=tmp_path, XDG_CACHE_HOME=tmp_path / "cache")) == "2"
    cached = sorted(p.name for p in (tmp_path / "cache" / "flankcam" / "numba").rglob("*"))
    assert any(n.startswith("grid.descents-") and n.endswith(".nbi") for n in cached)
    assert any(n.startswith("grid.descents-") and n.endswith(".nbc") for n in cached)
    after = {p: p.stat().st_mtime_ns for p in PACKAGE.rglob("*.nb[ic]")}
    assert after == before
