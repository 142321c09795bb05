"""Progress bars: drawn on a terminal, nothing in a file, a pipe or a log."""

import io

import numpy as np
import pytest
import synthetic as S

from flankcam.cli import main
from flankcam.filter import filtering
from flankcam.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_bar_is_drawn_on_a_terminal_once_per_step_and_ends_its_line():
    tty = Terminal()
    bar = Progress("filter", 4, stream=tty, min_interval=0.0)
    bar.update(2)
    bar.update(4)
    bar.close()  # already drawn full: not drawn again
    text = tty.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n")
    first, second = text[1:-1].split("\r")
    assert first.startswith("filter         [###############               ]  50.0%")
    assert second.startswith("filter         [##############################] 100.0%")
    assert first.endswith(" s") and second.endswith(" s")


def test_a_bar_closed_before_it_is_full_is_drawn_full():
    tty = Terminal()
    bar = Progress("post", 1, stream=tty)
    bar.update(0)
    bar.close()
    parts = tty.getvalue().split("\r")[1:]
    assert len(parts) == 2 and "  0.0%" in parts[0] and parts[1].endswith(" s\n")
    assert "100.0%" in parts[1]


@pytest.mark.parametrize("kind", ["string", "file"])
def test_nothing_is_written_where_stderr_is_not_a_terminal(tmp_path, kind):
    log = tmp_path / "job.log"
    stream = io.StringIO() if kind == "string" else log.open("w")
    bar = Progress("filter", 3, stream=stream, min_interval=0.0)
    bar.update(1)
    bar.update(3)
    bar.close()
    if kind == "string":
        assert stream.getvalue() == ""
    stream.close()
    if kind == "file":
        assert log.read_bytes() == b""
    # a closed stream is not a terminal either
    assert Progress("x", 1, stream=stream).enabled is False


def _scan(tmp_path):
    cloud = S.sample_unorganised(S.twisted_wall(), 3000, 0.01, np.random.default_rng(4))
    src = tmp_path / "scan.xyz"
    np.savetxt(src, cloud.points, fmt="%.5f")
    return src


def test_filter_writes_no_bar_into_a_log(tmp_path, capsys, monkeypatch):
    """stderr redirected (capsys is not a terminal): the run writes nothing there; on a
    terminal the same run draws its bar."""
    monkeypatch.setattr(filtering, "PROGRESS_LIMIT", 100)  # a bar for this small cloud
    src = _scan(tmp_path)
    assert main(["filter", str(src), "-o", str(tmp_path / "out.xyz")]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out.startswith(f"filtered {src} -> ")
    tty = Terminal()
    monkeypatch.setattr("sys.stderr", tty)
    assert main(["filter", str(src), "-o", str(tmp_path / "out.xyz")]) == 0
    text = tty.getvalue()
    assert text.startswith("\rfilter         [") and text.endswith(" s\n")
    assert text.count("100.0%") == 1
