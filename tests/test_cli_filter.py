"""`flankcam filter` as a user runs it: outputs, report, one-line errors, no partial files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flankcam.cli import main

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


def test_filter_writes_cloud_and_report(tmp_path, capsys):
    out = tmp_path / "filtered.xyz"
    report = tmp_path / "report.json"
    rc = main(["filter", str(SAMPLES / "twisted_wall.xyz"), "-o", str(out), "--json", str(report)])
    assert rc == 0
    kept = np.loadtxt(out)
    data = json.loads(report.read_text())
    assert data["units"] == "mm"
    assert data["n_input"] == 5059
    assert data["n_kept"] == len(kept)
    assert 0.3 * 5059 < len(kept) < 0.8 * 5059
    assert data["radius_chosen"] is True
    assert len(data["knee"]["radii"]) == len(data["knee"]["remaining"]) >= 2
    text = capsys.readouterr().out
    assert "sphere radius r" in text and f"{data['n_kept']:>10d}" in text
    # the kept points are input points, unchanged
    raw = np.loadtxt(SAMPLES / "twisted_wall.xyz")
    assert set(map(tuple, np.round(kept, 4))) <= set(map(tuple, np.round(raw, 4)))


def test_filter_output_is_deterministic(tmp_path):
    a, b = tmp_path / "a.xyz", tmp_path / "b.xyz"
    for out in (a, b):
        assert main(["filter", str(SAMPLES / "drafted_cone.xyz"), "-o", str(out), "-q"]) == 0
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "empty"),
        ("1 2\n3 4 5\n", "line 1"),
        ("0 0 0\n1 1 nan\n", "line 2"),
    ],
)
def test_bad_input_is_one_line_and_leaves_no_output(tmp_path, capsys, content, message):
    src = tmp_path / "bad.xyz"
    src.write_text(content)
    out = tmp_path / "out.xyz"
    rc = main(["filter", str(src), "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and message in err and "bad.xyz" in err
    assert "Traceback" not in err
    assert not out.exists()
    assert src.read_text() == content


def test_too_few_points_exit_code(tmp_path, capsys):
    src = tmp_path / "few.xyz"
    src.write_text("0 0 0\n1 0 0\n0 1 0\n")
    rc = main(["filter", str(src), "-o", str(tmp_path / "o.xyz")])
    assert rc == 2
    assert "at least 10" in capsys.readouterr().err


def test_output_over_input_is_refused(tmp_path, capsys):
    src = tmp_path / "c.xyz"
    src.write_bytes((SAMPLES / "drafted_cone.xyz").read_bytes())
    before = src.read_bytes()
    assert main(["filter", str(src), "-o", str(src)]) == 2
    assert "overwrite the input" in capsys.readouterr().err
    assert src.read_bytes() == before


def test_unknown_output_extension_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "out.las"
    assert main(["filter", str(SAMPLES / "drafted_cone.xyz"), "-o", str(out), "-q"]) == 2
    assert ".xyz" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_module_entry_point_and_help_mentions_units():
    res = subprocess.run([sys.executable, "-m", "flankcam", "filter", "--help"],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0
    assert "mm" in res.stdout and "--accuracy" in res.stdout
