"""Run the CLI in a folder, as a user would from a shell there (shared by the CLI tests)."""

import os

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
