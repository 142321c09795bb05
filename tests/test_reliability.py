"""Bad input for `filter`, `recognize` and `posts`: one test per row of docs/reliability.md.

Every failing row: the documented exit code, exactly one line on stderr naming the problem,
no traceback, no output file (nor temporary file) left behind, the input byte-for-byte
untouched. Rows that are not errors (a plane, far coordinates, a cloud in metres, two faces)
check what the command does instead. Then Ctrl-C (SIGINT) and SIGKILL on a running `filter`.
"""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from clirun import immutable_folder

from flankcam.cli import main

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

from make_samples import profile_scan, twisted_wall  # noqa: E402

POST = ROOT / "postprocessors" / "linuxcnc-xyzac-trt.toml"
VIEW = "60,-100,20"  # a point on the tool side of the twisted wall


def wall(n_profiles=21, per_profile=60, seed=5):
    """A small scan of the sample twisted wall (120 × 40 mm), 1260 points."""
    pts, _, _ = profile_scan(twisted_wall, n_profiles, per_profile, 0.02,
                             np.random.default_rng(seed))
    return pts


def save(path, points, fmt="%.6f"):
    np.savetxt(path, points, fmt=fmt)
    return path


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused(capsys, args, code, message, inputs, outputs):
    """Run, then check the five promises of a refused input."""
    before = {p: digest(p) for p in inputs}
    rc, out, err = run(capsys, *args, "-q")
    assert rc == code, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert message in lines[0], lines[0]
    for p in outputs:
        assert not Path(p).exists(), p
        assert not list(Path(p).parent.glob(f".{Path(p).name}.*.tmp"))
    for p in inputs:
        assert digest(p) == before[p]
    return lines[0]


# --------------------------------------------------------------------------- cloud inputs

BAD_CLOUDS = {
    "empty": (b"", 2, "empty file"),
    "binary": (bytes(range(256)) * 8, 2, "binary data (NUL byte) in a text point file"),
    "prose": (b"Scan of bracket 12-A, Monday.\nThe operator noted glare on the left.\n", 2,
              "no numeric rows (only comments or header lines)"),
    "columns-2": (b"1 2 3\n4 5\n6 7 8\n", 2, "line 2: 2 numbers, expected at least 3 (x y z)"),
    "columns-1": (b"1.5\n1 2 3\n", 2, "line 1: 1 number, expected at least 3 (x y z)"),
    "columns-4": (b"1 2 3 4\n5 6 7\n", 2,
                  "line 2: 3 numbers, but the first data row (line 1) has 4"),
    "nan": (b"1 2 3\n4 nan 6\n7 8 9\n", 2, "line 2: NaN value 'nan'"),
    "inf": (b"1 2 3\n4 5 -inf\n7 8 9\n", 2, "line 2: Inf value '-inf'"),
    "duplicates": (b"1 2 3\n" * 200, 2, "all 200 points are the same point (1, 2, 3) mm"),
    "few": (b"0 0 0\n1 0 0\n0 1 0\n1 1 0\n0 0 1\n", 2,
            "5 points; the filter needs at least 10"),
    "collinear": (b"".join(b"%g %g %g\n" % (t, 2 * t, -t) for t in np.linspace(0, 100, 500)),
                  2, "all points lie on one line"),
}


@pytest.mark.parametrize("case", sorted(BAD_CLOUDS))
def test_filter_bad_cloud(tmp_path, capsys, case):
    data, code, message = BAD_CLOUDS[case]
    src = tmp_path / "scan.xyz"
    src.write_bytes(data)
    out, report = tmp_path / "out.xyz", tmp_path / "report.json"
    assert_refused(capsys, ["filter", src, "-o", out, "--json", report], code, message, [src],
                   [out, report])


@pytest.mark.parametrize("case", sorted(BAD_CLOUDS))
def test_recognize_bad_cloud(tmp_path, capsys, case):
    data, code, message = BAD_CLOUDS[case]
    src = tmp_path / "scan.xyz"
    src.write_bytes(data)
    js, mesh = tmp_path / "out.json", tmp_path / "out.stl"
    assert_refused(capsys, ["recognize", src, "--json", js, "--mesh", mesh], code, message,
                   [src], [js, mesh])


def test_recognize_collinear_without_filter(tmp_path, capsys):
    """The filter would not catch it here: recognition itself must not see a line."""
    src = tmp_path / "line.xyz"
    src.write_bytes(BAD_CLOUDS["collinear"][0])
    js = tmp_path / "out.json"
    assert_refused(capsys, ["recognize", src, "--no-filter", "--json", js], 2,
                   "all points lie on one line", [src], [js])


# --------------------------------------------------------------------------- unusual but valid


def test_filter_coplanar_is_a_valid_face(tmp_path, capsys):
    g = np.mgrid[0:60:0.5, 0:40:0.5].reshape(2, -1).T
    src = save(tmp_path / "plane.xyz", np.c_[g, np.zeros(len(g))])
    out = tmp_path / "out.xyz"
    rc, _, err = run(capsys, "filter", src, "-o", out, "-q")
    assert rc == 0 and err == ""
    kept = np.loadtxt(out)
    assert 100 < len(kept) < len(g) and np.all(kept[:, 2] == 0.0)


def test_recognize_coplanar_is_ruled_and_developable(tmp_path, capsys):
    g = np.mgrid[0:60:2.0, 0:40:2.0].reshape(2, -1).T
    src = save(tmp_path / "plane.xyz", np.c_[g, np.zeros(len(g))])
    js = tmp_path / "out.json"
    rc, _, err = run(capsys, "recognize", src, "--no-filter", "--json", js, "-q")
    assert rc == 0 and err == ""
    from flankcam.recognize.output import read_patch

    patch = read_patch(js)
    assert patch.ruled and patch.developable
    assert np.abs(patch.point(np.linspace(0, 1, 5), np.full(5, 0.5))[:, 2]).max() < 1e-6


def test_filter_coordinates_of_1e9(tmp_path, capsys):
    """Survey-size coordinates: the same points are kept as at the origin (centred inside)."""
    pts = wall(41, 121)
    near, far = save(tmp_path / "near.xyz", pts), save(tmp_path / "far.xyz", pts + 1e9)
    kept = []
    for src in (near, far):
        out = tmp_path / f"{src.stem}-out.xyz"
        rc, _, err = run(capsys, "filter", src, "-o", out, "-q")
        assert rc == 0 and err == ""
        kept.append(np.loadtxt(out))
    # float64 resolves 1.2e-7 mm at 1e9: a tie or two may go the other way, no more
    assert abs(len(kept[1]) - len(kept[0])) <= 0.002 * len(kept[0])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(kept[1] - 1e9).query(kept[0])
    assert np.mean(d < 1e-5) > 0.99


def test_recognize_coordinates_of_1e9(tmp_path, capsys):
    src = save(tmp_path / "far.xyz", wall() + 1e9)
    js = tmp_path / "out.json"
    rc, _, err = run(capsys, "recognize", src, "--json", js, "--viewpoint", VIEW, "-q")
    assert rc == 0 and err == ""
    from flankcam.recognize.output import read_patch

    patch = read_patch(js)
    ends = np.vstack(patch.rule(np.array([0.0, 1.0]))) - 1e9
    # rails run along the 120 mm wall, 40 mm high (trimmed to the points' extent)
    assert 100 < np.ptp(ends[:, 0]) < 130 and 35 < np.ptp(ends[:, 2]) < 45


@pytest.mark.parametrize("command", ["filter", "recognize"])
def test_cloud_in_metres_warns_once(tmp_path, capsys, command):
    src = save(tmp_path / "metres.xyz", wall() / 1000.0, fmt="%.8f")
    out = tmp_path / ("out.xyz" if command == "filter" else "out.json")
    extra = ["-o", out] if command == "filter" else ["--json", out, "--viewpoint",
                                                      "0.06,-0.1,0.02"]
    rc, _, err = run(capsys, command, src, *extra, "-q")
    assert rc == 0
    lines = err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"flankcam {command}: warning: {src}: the part is only 0.12 mm "
                               "across")
    assert lines[0].endswith("if the file is in metres, scale it by 1000")
    assert out.exists()


def test_metres_warning_from_point_spacing():
    """A big part in metres (2 m across) is caught by its micrometre spacing instead."""
    from flankcam.model import Cloud
    from flankcam.plausibility import scale_warning

    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 2.0, 2_000_000), rng.uniform(0, 0.5, 2_000_000), np.zeros(2_000_000)]
    text = scale_warning(Cloud(pts, source="hall.xyz"))
    assert text.startswith("hall.xyz: 2000000 points 2 × 0.5 mm apart are spaced about 0.71 µm")
    assert scale_warning(Cloud(pts * 1000.0)) is None  # the same part in millimetres


@pytest.mark.parametrize("command", ["filter", "recognize"])
def test_two_separate_faces_keeps_the_largest_and_says_so(tmp_path, capsys, command):
    pts = wall()
    src = save(tmp_path / "two.xyz", np.vstack([pts, pts + [0.0, 200.0, 0.0]]))
    out = tmp_path / "out.xyz"
    extra = ["-o", out] if command == "filter" else ["--viewpoint", VIEW]
    rc, _, err = run(capsys, command, src, *extra, "-q")
    assert rc == 0
    lines = err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"flankcam {command}: warning: the cloud has 2 separate pieces; "
                               "kept the largest (")
    assert "run each face on its own" in lines[0]
    if command == "filter":
        y = np.loadtxt(out)[:, 1]
        assert np.all(y < 100.0) or np.all(y > 100.0)  # one face only


# --------------------------------------------------------------------------- output paths


@pytest.fixture
def scan(tmp_path):
    return save(tmp_path / "wall.xyz", wall())


@pytest.mark.parametrize("command", ["filter", "recognize"])
def test_output_folder_is_a_file(tmp_path, capsys, scan, command):
    """Running as root, no folder is unwritable: a path under a regular file stands in."""
    (tmp_path / "file.txt").write_text("x")
    out = tmp_path / "file.txt" / ("out.xyz" if command == "filter" else "out.json")
    args = [command, scan, "-o" if command == "filter" else "--json", out]
    assert_refused(capsys, args, 2, f"{out}: output folder {out.parent} does not exist", [scan],
                   [tmp_path / "file.txt" / "out.xyz"])
    assert (tmp_path / "file.txt").read_text() == "x"


@pytest.mark.parametrize("command", ["filter", "recognize"])
def test_output_folder_immutable(tmp_path, capsys, scan, command):
    """A folder nobody may write in, root included: `chattr +i` (where the filesystem has it)."""
    with immutable_folder(tmp_path) as ro:
        out = ro / ("out.xyz" if command == "filter" else "out.json")
        args = [command, scan, "-o" if command == "filter" else "--json", out]
        assert_refused(capsys, args, 2, f"{out}: output folder {ro} is not writable", [scan],
                       [out])
        assert list(ro.iterdir()) == []


def test_output_folder_not_writable(tmp_path, capsys, scan, monkeypatch):
    """What a non-root user gets for a read-only folder (os.access simulated)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == ro else real(p, m))
    out = ro / "out.xyz"
    assert_refused(capsys, ["filter", scan, "-o", out], 2,
                   f"{out}: output folder {ro} is not writable", [scan], [out])


def test_output_folder_refuses_the_temporary_file(tmp_path, capsys, scan, monkeypatch):
    """The folder looks writable but creating the temporary file fails (e.g. a full disk)."""
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    out = tmp_path / "out.xyz"
    assert_refused(capsys, ["filter", scan, "-o", out], 2,
                   f"{out}: cannot write in {tmp_path}: Permission denied", [scan], [out])


@pytest.mark.parametrize("spelling", ["same", "dot", "symlink"])
def test_filter_output_equal_to_input(tmp_path, capsys, scan, monkeypatch, spelling):
    monkeypatch.chdir(tmp_path)
    out = {"same": scan, "dot": Path(".") / "." / scan.name, "symlink": tmp_path / "link.xyz"}
    if spelling == "symlink":
        out["symlink"].symlink_to(scan)
    target = out[spelling]
    assert_refused(capsys, ["filter", scan, "-o", target], 2,
                   "output would overwrite the input file", [scan], [])


@pytest.mark.parametrize("option", ["--json", "--mesh"])
def test_recognize_output_equal_to_input(tmp_path, capsys, option):
    src = save(tmp_path / ("wall.json" if option == "--json" else "wall.stl"), wall())
    assert_refused(capsys, ["recognize", src, option, src], 2,
                   "output would overwrite the input file", [src], [])


def test_filter_report_equal_to_input(tmp_path, capsys, scan):
    out = tmp_path / "out.xyz"
    assert_refused(capsys, ["filter", scan, "-o", out, "--json", scan], 2,
                   "output would overwrite the input file", [scan], [out])


# --------------------------------------------------------------------------- posts


def post_with(old, new):
    text = POST.read_text()
    assert old in text
    return text.replace(old, new, 1)


BAD_POSTS = {
    "missing-key": (lambda: post_with('name = "linuxcnc-xyzac-trt"\n', ""),
                    "key `post.name`: expected a string (missing)"),
    "wrong-type": (lambda: post_with("singular_cone = 0.5", 'singular_cone = "half"'),
                   "key `machine.singular_cone`: expected a number in [0.0, 10.0], got 'half'"),
    "out-of-range": (lambda: post_with("singular_cone = 0.5", "singular_cone = 45.0"),
                     "key `machine.singular_cone`: expected a number in [0.0, 10.0], got 45.0"),
    "limits-crossed": (lambda: post_with("max = 50.0", "max = -150.0"),
                       "key `axes.A.max`: expected a number > min (-100.0), got -150.0"),
    "unknown-key": (lambda: post_with("[feeds]\n", "[feeds]\nspeed = 3\n"),
                    "key `feeds.speed`: expected no such key"),
    "not-toml": (lambda: "[post\nname = 1\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_POSTS))
def test_posts_check_malformed(tmp_path, capsys, case):
    make, message = BAD_POSTS[case]
    path = tmp_path / "mine.toml"
    path.write_text(make())
    line = assert_refused(capsys, ["posts", "--check", path], 2, message, [path], [])
    assert line.startswith(f"flankcam posts: error: {path}: ")


@pytest.mark.parametrize("case", sorted(BAD_POSTS))
def test_posts_sign_check_malformed_writes_nothing(tmp_path, capsys, case):
    make, message = BAD_POSTS[case]
    path = tmp_path / "mine.toml"
    path.write_text(make())
    out = tmp_path / "sign.ngc"
    assert_refused(capsys, ["posts", "--sign-check", path, "-o", out], 2, message, [path],
                   [out])


def test_posts_not_utf8(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_bytes(b"\xff\xfe[post]\n")
    assert_refused(capsys, ["posts", "--check", path], 2, "not UTF-8 text", [path], [])


@pytest.mark.parametrize("how", ["--show", "--sign-check", "--check"])
def test_posts_unknown_post(tmp_path, capsys, how):
    name = "nosuch-post" if how != "--check" else str(tmp_path / "nosuch.toml")
    out = tmp_path / "sign.ngc"
    args = ["posts", how, name] + (["-o", out] if how == "--sign-check" else [])
    message = ("post file not found" if how == "--check" else
               "unknown post 'nosuch-post'; shipped posts: apt-cl, ")
    assert_refused(capsys, args, 2, message, [], [out])


def test_posts_sign_check_output_under_a_file(tmp_path, capsys):
    (tmp_path / "file.txt").write_text("x")
    out = tmp_path / "file.txt" / "sign.ngc"
    assert_refused(capsys, ["posts", "--sign-check", "linuxcnc-xyzac-trt", "-o", out], 2,
                   "does not exist", [], [out])


def test_posts_sign_check_output_equal_to_post_file(tmp_path, capsys):
    """It used to write the program over the post file it was reading."""
    path = tmp_path / "mine.toml"
    path.write_text(POST.read_text())
    assert_refused(capsys, ["posts", "--sign-check", path, "-o", path], 2,
                   "output would overwrite the input file", [path], [])


# --------------------------------------------------------------------------- as a process


def flankcam(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "flankcam", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=kwargs.get("cwd"))


def test_process_bad_input_one_line_no_traceback(tmp_path):
    src = tmp_path / "junk.xyz"
    src.write_bytes(bytes(range(256)))
    p = flankcam("filter", src, "-o", tmp_path / "out.xyz")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 2
    assert err == f"flankcam filter: error: {src}, line 1: binary data (NUL byte) in a text " \
                  "point file\n"
    assert out == "" and not (tmp_path / "out.xyz").exists()


@pytest.fixture(scope="module")
def big_scan(tmp_path_factory):
    """1.2M points (about 5 s of `filter` here): long enough to interrupt."""
    from flankcam.io import write_cloud
    from flankcam.model import Cloud

    pts, _, _ = profile_scan(twisted_wall, 300, 4000, 0.01, np.random.default_rng(2))
    path = tmp_path_factory.mktemp("big") / "big.xyz"
    write_cloud(Cloud(pts), path)
    return path


def has_read(pid, path):
    """True once the process has the whole file: read (``rchar`` of /proc/PID/io) or
    memory-mapped (the text reader maps large files; the mapping is in /proc/PID/maps)."""
    try:
        for line in Path(f"/proc/{pid}/io").read_text().splitlines():
            if line.startswith("rchar:") and int(line.split()[1]) >= path.stat().st_size:
                return True
        return str(path.resolve()) in Path(f"/proc/{pid}/maps").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False


def kill_at(p, delay, total, folder, name):
    """SIGKILL the process ``p`` after ``delay`` × ``total`` seconds, or with ``delay`` =
    "writing" the moment a temporary file of output ``name`` appears in ``folder``."""
    t0 = time.monotonic()
    if delay == "writing":
        while not leftovers(folder, name) and p.poll() is None:
            time.sleep(0.002)
    else:
        while time.monotonic() - t0 < delay * total and p.poll() is None:
            time.sleep(0.01)
    p.kill()
    p.communicate(timeout=60)


def leftovers(folder, name):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith(f".{name}."))


def test_ctrl_c_exit_130_one_line_nothing_written(big_scan, tmp_path):
    before = digest(big_scan)
    out = tmp_path / "out.xyz"
    p = flankcam("filter", big_scan, "-o", out, "--json", tmp_path / "r.json", "-q")
    # wait until it has read the cloud (past the imports, into the filter), then Ctrl-C
    t0 = time.monotonic()
    while not has_read(p.pid, big_scan) and p.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.01)
    assert p.poll() is None, "filter finished before it could be interrupted"
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130
    assert stderr == "flankcam: interrupted\n"
    assert stdout == ""
    assert not out.exists() and not (tmp_path / "r.json").exists()
    assert leftovers(tmp_path, "out.xyz") == []
    assert digest(big_scan) == before


def test_sigkill_never_leaves_a_partial_output(big_scan, tmp_path):
    """Killed at several delays, and once while the output's temporary file is being written:
    the output name holds nothing or the complete file, never a part of it."""
    ref = tmp_path / "ref.xyz"
    t0 = time.monotonic()
    p = flankcam("filter", big_scan, "-o", ref, "-q")
    p.communicate(timeout=300)
    assert p.returncode == 0
    total = time.monotonic() - t0
    full = ref.read_bytes()
    outcomes = []
    # a loaded machine may let a write finish before the kill lands: up to 3 writing tries
    for k, delay in enumerate([0.3, 0.6, 0.85, "writing", "writing", "writing"]):
        if k > 3 and outcomes[-1][1:] == (False, 1):
            break
        folder = tmp_path / f"k{k}"
        folder.mkdir()
        out = folder / "out.xyz"
        kill_at(flankcam("filter", big_scan, "-o", out, "-q"), delay, total, folder, "out.xyz")
        assert not out.exists() or out.read_bytes() == full
        left = leftovers(folder, "out.xyz")
        assert all(n.endswith(".tmp") for n in left)  # SIGKILL cannot clean up its temp file
        outcomes.append((delay, out.exists(), len(left)))
    # a kill in the writing phase did hit the write: a temporary file, no output
    assert outcomes[-1][1:] == (False, 1), outcomes
    print("kills (delay as fraction of a full run, output exists, temporary files left):",
          outcomes)
