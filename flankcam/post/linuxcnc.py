"""LinuxCNC as the reference controller: its standalone interpreter and a headless simulation.

- :func:`run_rs274` runs ``rs274 -i INI -t TBL -g PROG`` on a program with an ini that remaps
  M428/M429 (the TCP switch of the xyzac-trt sample configs) to no-op subroutines and a tool
  table of zero-length tools (the standalone interpreter reads tool lengths as inches), and
  returns the canonical ``STRAIGHT_TRAVERSE`` / ``STRAIGHT_FEED`` moves.
- :func:`run_simulation` runs programs through a real ``linuxcnc`` with xyzac-trt-kins
  (the sample config ``sim/axis/vismach/5axis/table-rotary-tilting/xyzac-trt.ini`` adapted:
  a small Python "display" program drives it through the ``linuxcnc`` module of Debian's
  Python, no GUI/PyVCP/vismach) and collects every error-channel message. It runs in real
  time and must run as a non-root user.

Debian 12: ``apt-get install -y --no-install-recommends linuxcnc-uspace``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from flankcam.errors import MissingDependencyError

SAMPLE_DIR = Path(
    "/usr/share/doc/linuxcnc/examples/sample-configs/sim/axis/vismach/5axis/table-rotary-tilting"
)

_INI = """[RS274NGC]
SUBROUTINE_PATH = {subs}
REMAP = M428 modalgroup=10 ngc=m428
REMAP = M429 modalgroup=10 ngc=m429
[TRAJ]
COORDINATES = XYZAC
LINEAR_UNITS = mm
ANGULAR_UNITS = deg
"""


@dataclass
class CanonMove:
    """One canonical move: ``rapid`` (STRAIGHT_TRAVERSE) or feed; x y z a b c as printed."""

    rapid: bool
    values: tuple
    feed_rate: float
    inverse_time: bool
    line: str


def rs274_available():
    return shutil.which("rs274") is not None


def run_rs274(program_text, workdir=None, timeout=60):
    """Interpret a program with LinuxCNC's standalone ``rs274``.

    Returns
    -------
    returncode : int
    moves : list of CanonMove
    stdout, stderr : str
    """
    exe = shutil.which("rs274")
    if exe is None:
        raise MissingDependencyError(
            "LinuxCNC's rs274 is not installed (apt-get install linuxcnc-uspace)"
        )
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        tmp = Path(tmp)
        subs = tmp / "subs"
        subs.mkdir()
        for code in ("m428", "m429"):
            (subs / f"{code}.ngc").write_text(f"o<{code}> sub\no<{code}> endsub\nM2\n")
        ini = tmp / "rs274.ini"
        ini.write_text(_INI.format(subs=subs))
        tbl = tmp / "tool.tbl"
        tbl.write_text("".join(f"T{t} P{t} Z0 D6\n" for t in range(1, 21)))
        prog = tmp / "prog.ngc"
        prog.write_text(program_text)
        proc = subprocess.run(
            [exe, "-i", str(ini), "-t", str(tbl), "-g", str(prog)],
            capture_output=True,
            text=True,
            timeout=timeout,
            cwd=tmp,
            stdin=subprocess.DEVNULL,
        )
    return proc.returncode, parse_canon(proc.stdout), proc.stdout, proc.stderr


_MOVE = re.compile(r"(STRAIGHT_TRAVERSE|STRAIGHT_FEED)\(([^)]*)\)")


def parse_canon(stdout):
    """Canonical moves from rs274's output (feed rate and mode tracked)."""
    moves = []
    rate = 0.0
    inverse = False
    for line in stdout.splitlines():
        if "feed mode set to inverse time" in line:
            inverse = True
        elif "feed mode set to units per minute" in line:
            inverse = False
        m = re.search(r"SET_FEED_RATE\(([-0-9.]+)\)", line)
        if m:
            rate = float(m.group(1))
        m = _MOVE.search(line)
        if m:
            vals = tuple(float(v) for v in m.group(2).split(","))
            moves.append(CanonMove(m.group(1) == "STRAIGHT_TRAVERSE", vals, rate, inverse, line))
    return moves


# --------------------------------------------------------------------------- simulation

_DISPLAY = r'''#!/usr/bin/python3
"""Headless "display" for flankcam's LinuxCNC simulation test: runs the jobs, records errors."""
import json, os, sys, time
import linuxcnc

jobs = json.load(open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "jobs.json")))
out_path = jobs["result"]
result = {"programs": [], "mdi": [], "fatal": None}
s, c, e = linuxcnc.stat(), linuxcnc.command(), linuxcnc.error_channel()

def errors():
    msgs = []
    while True:
        m = e.poll()
        if not m:
            return msgs
        msgs.append(m[1])

def wait(pred, timeout):
    t0 = time.time()
    while time.time() - t0 < timeout:
        s.poll()
        if pred():
            return True
        time.sleep(0.02)
    return False

try:
    wait(lambda: s.task_state is not None, 10)
    c.state(linuxcnc.STATE_ESTOP_RESET); c.wait_complete(5)
    c.state(linuxcnc.STATE_ON); c.wait_complete(5)
    c.mode(linuxcnc.MODE_MANUAL); c.wait_complete(5)
    c.teleop_enable(0); c.wait_complete(5)
    c.home(-1); c.wait_complete(5)
    if not wait(lambda: all(s.homed[i] for i in range(s.joints)), 20):
        raise RuntimeError("homing did not finish")
    c.teleop_enable(1); c.wait_complete(5)
    startup = errors()
    for prog in jobs["programs"]:
        c.mode(linuxcnc.MODE_AUTO); c.wait_complete(5)
        c.program_open(prog); c.wait_complete(5)
        c.auto(linuxcnc.AUTO_RUN, 0)
        time.sleep(0.3)
        done = wait(lambda: s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0,
                    jobs["timeout"])
        msgs = errors()
        result["programs"].append({"program": prog, "finished": done, "errors": msgs,
                                   "joints": list(s.joint_actual_position[:5])})
        if msgs or not done:
            c.abort(); c.wait_complete(5)
            c.state(linuxcnc.STATE_ESTOP_RESET); c.wait_complete(5)
            c.state(linuxcnc.STATE_ON); c.wait_complete(5)
    for block in jobs["mdi"]:
        c.mode(linuxcnc.MODE_MDI); c.wait_complete(5)
        for cmd in block:
            c.mdi(cmd); c.wait_complete(30)
        wait(lambda: s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0, 30)
        time.sleep(0.2)
        s.poll()
        result["mdi"].append({"commands": block, "errors": errors(),
                              "joints": list(s.joint_actual_position[:5]),
                              "position": list(s.position[:6])})
    result["startup_errors"] = startup
except Exception as exc:  # reported to the test, which fails on it
    result["fatal"] = repr(exc)
json.dump(result, open(out_path, "w"))
c.state(linuxcnc.STATE_ESTOP); time.sleep(0.2)
'''


def simulation_available():
    """(ok, reason): is a headless LinuxCNC simulation possible here?"""
    if shutil.which("linuxcnc") is None:
        return False, "linuxcnc is not installed (apt-get install linuxcnc-uspace)"
    if not (SAMPLE_DIR / "xyzac-trt.ini").is_file():
        return False, f"sample config missing: {SAMPLE_DIR}/xyzac-trt.ini"
    if not Path("/usr/bin/python3").is_file():
        return False, "/usr/bin/python3 (Debian's Python with the linuxcnc module) is missing"
    if os.geteuid() == 0 and _sim_user() is None:
        return False, (
            "running as root and no non-root user for LinuxCNC "
            "(create one: .ci/linuxcnc-setup.sh, or set FLANKCAM_LINUXCNC_USER)"
        )
    return True, ""


def _sim_user():
    import pwd

    name = os.environ.get("FLANKCAM_LINUXCNC_USER", "flankcam-sim")
    try:
        return pwd.getpwnam(name)
    except KeyError:
        return None


def _adapt_ini(text, speed=10.0):
    """The sample ini without GUI/vismach, driven by ./flankcam_display.py, faster axes."""
    out = []
    section = ""
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            section = stripped
        key = stripped.split("=", 1)[0].strip()
        if section == "[APPLICATIONS]":
            continue
        if section == "[DISPLAY]" and key in (
            "PYVCP",
            "OPEN_FILE",
            "DISPLAY",
            "TKPKG",
            "NGCGUI_FONT",
            "NGCGUI_SUBFILE",
        ):
            if key == "DISPLAY":
                out.append("DISPLAY = ./flankcam_display.py")
            continue
        if section == "[HAL]" and (
            "loadusr" in stripped or key == "POSTGUI_HALFILE" or key == "HALUI"
        ):
            continue
        if section == "[HAL]" and "xyzac-trt-gui." in stripped:
            line = re.sub(r"\s+xyzac-trt-gui\.\S+", "", line)
        if section == "[HAL]" and key == "HALFILE":
            out.append("HALFILE = LIB:basic_sim.tcl -no_use_hal_manualtoolchange")
            continue
        if section == "[HALUI]":
            continue
        if section.startswith("[AXIS_") and key in ("MIN_LIMIT", "MAX_LIMIT"):
            # world (tool-tip) limits wide: the joint limits are what the machine has
            out.append(f"{key} = {'-' if key == 'MIN_LIMIT' else ''}99999")
            continue
        if key in (
            "MAX_VELOCITY",
            "MAX_LINEAR_VELOCITY",
            "MAX_ANGULAR_VELOCITY",
            "DEFAULT_LINEAR_VELOCITY",
            "MAX_ACCELERATION",
            "MAX_LINEAR_ACCELERATION",
            "DEFAULT_LINEAR_ACCELERATION",
        ):
            value = float(stripped.split("=", 1)[1])
            out.append(f"{key} = {value * speed:g}")
            continue
        out.append(line)
    return "\n".join(out) + "\n"


def run_simulation(programs, mdi=(), timeout=40.0, workdir=None, speed=10.0):
    """Run programs (texts) and MDI blocks through a headless xyzac-trt LinuxCNC.

    Parameters
    ----------
    programs : list of str
        Program texts, run one after the other.
    mdi : list of list of str
        MDI command blocks run afterwards; the joint positions after each are recorded.
    speed : float
        Factor on the sample config's velocities and accelerations (real time!).

    Returns
    -------
    dict
        ``programs``: per program ``finished``, ``errors`` (error-channel messages),
        ``joints``; ``mdi``: per block ``errors``, ``joints``, ``position``; ``fatal``;
        ``returncode``; ``log`` (LinuxCNC's print file on failure).
    """
    ok, reason = simulation_available()
    if not ok:
        raise MissingDependencyError(reason)
    base = tempfile.mkdtemp(prefix="flankcam-lcnc-", dir=workdir)
    cfg = Path(base) / "xyzac"
    shutil.copytree(SAMPLE_DIR, cfg)
    ini_text = _adapt_ini((SAMPLE_DIR / "xyzac-trt.ini").read_text(), speed)
    (cfg / "xyzac-trt.ini").write_text(ini_text)
    # tool 1: the 46 mm gauge length of the tests (the simulation reads mm); tool 2: zero
    (cfg / "xyzac-trt.tbl").write_text("T1 P1 Z46 D6 ;flankcam\nT2 P2 Z0 D6\n")
    (cfg / "flankcam_display.py").write_text(_DISPLAY)
    os.chmod(cfg / "flankcam_display.py", 0o755)
    paths = []
    for k, text in enumerate(programs):
        p = cfg / f"prog{k}.ngc"
        p.write_text(text)
        paths.append(str(p))
    result_path = cfg / "result.json"
    (cfg / "jobs.json").write_text(
        json.dumps(
            {
                "programs": paths,
                "mdi": [list(b) for b in mdi],
                "timeout": timeout,
                "result": str(result_path),
            }
        )
    )
    cmd = ["linuxcnc", str(cfg / "xyzac-trt.ini")]
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    preexec = None
    if os.geteuid() == 0:
        user = _sim_user()
        for root, dirs, files in os.walk(base):
            for name in dirs + files:
                os.chown(os.path.join(root, name), user.pw_uid, user.pw_gid)
        os.chown(base, user.pw_uid, user.pw_gid)
        cmd = [
            "runuser",
            "-u",
            user.pw_name,
            "--",
            "env",
            f"HOME={user.pw_dir}",
            "PATH=/usr/bin:/bin",
        ] + cmd
    else:
        env["PATH"] = "/usr/bin:/bin:" + env.get("PATH", "")
    total = timeout * (len(programs) + 1) + 30 * len(mdi) + 60
    proc = subprocess.run(
        cmd,
        cwd=cfg,
        capture_output=True,
        text=True,
        timeout=total,
        env=env,
        stdin=subprocess.DEVNULL,
        preexec_fn=preexec,
    )
    if result_path.is_file():
        result = json.loads(result_path.read_text())
    else:
        result = {"programs": [], "mdi": [], "fatal": "the display program wrote no result"}
    result["returncode"] = proc.returncode
    result["log"] = (proc.stdout[-3000:] + proc.stderr[-3000:]) if result.get("fatal") else ""
    if not os.environ.get("FLANKCAM_KEEP_SIM"):
        shutil.rmtree(base, ignore_errors=True)
    return result
