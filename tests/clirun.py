"""Run the CLI in a folder, as a user would from a shell there (shared by the CLI tests)."""

import contextlib
import os
import subprocess

from flankcam.cli import main


def run_in(folder, argv, capsys):
    """main(argv) with the working directory in ``folder``; (code, stdout, stderr)."""
    old = os.getcwd()
    os.chdir(folder)
    try:
        code = main(argv)
    finally:
        os.chdir(old)
    out = capsys.readouterr()
    return code, out.out, out.err


@contextlib.contextmanager
def immutable_folder(parent):
    """A folder nobody may write in, root included (`chattr +i`); skips where unavailable."""
    import pytest

    ro = parent / "ro"
    ro.mkdir()
    if subprocess.run(["chattr", "+i", str(ro)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here")
    try:
        yield ro
    finally:
        subprocess.run(["chattr", "-i", str(ro)], check=True)
