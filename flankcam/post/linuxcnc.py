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
- :func:`record_motion` (``run_simulation(..., record=True)``) records the motion every
  servo period while a program runs: HAL ``sampler`` in the servo thread (``HALCMD`` lines
  appended to the adapted ini, see :func:`_recorder_hal`), drained by ``halsampler``, which
  the display program starts before and stops after each program.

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

import numpy as np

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
import json, os, subprocess, sys, time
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

def halcmd(*args):
    proc = subprocess.run(["halcmd", *args], capture_output=True, text=True, timeout=20)
    if proc.returncode:
        raise RuntimeError("halcmd %s: %s" % (" ".join(args), proc.stderr.strip()))
    return proc.stdout.strip()

def record_start(path):
    """halsampler drains sampler.0's FIFO into path while the program runs (-t: numbered)."""
    err = open(path + ".err", "w")
    proc = subprocess.Popen(["halsampler", "-t", "-c", "0", path], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=err)
    overruns = int(halcmd("getp", "sampler.0.overruns"))
    halcmd("setp", "sampler.0.enable", "1")
    return {"proc": proc, "path": path, "err": err, "overruns": overruns}

def record_stop(rec):
    """Sampling off, wait until halsampler has emptied the FIFO, then stop it (SIGTERM:
    it leaves its loop and flushes its output)."""
    halcmd("setp", "sampler.0.enable", "0")
    proc, t0, drained = rec["proc"], time.time(), False
    while time.time() - t0 < 30 and proc.poll() is None:
        if int(halcmd("getp", "sampler.0.curr-depth")) == 0:
            drained = True
            break
        time.sleep(0.05)
    time.sleep(0.1)
    alive = proc.poll() is None
    if alive:
        proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill(); proc.wait(5)
    rec["err"].close()
    return {"path": rec["path"], "drained": drained, "alive_at_end": alive,
            "returncode": proc.returncode,
            "overruns": int(halcmd("getp", "sampler.0.overruns")) - rec["overruns"],
            "stderr": open(rec["path"] + ".err").read()[-2000:]}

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
        rec = record_start(prog + ".rec") if jobs["record"] else None
        c.mode(linuxcnc.MODE_AUTO); c.wait_complete(5)
        c.program_open(prog); c.wait_complete(5)
        c.auto(linuxcnc.AUTO_RUN, 0)
        time.sleep(0.3)
        done = wait(lambda: s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0,
                    jobs["timeout"])
        msgs = errors()
        result["programs"].append({"program": prog, "finished": done, "errors": msgs,
                                   "joints": list(s.joint_actual_position[:5])})
        if rec is not None:
            time.sleep(jobs["record_tail"])  # the machine at rest after the last block
            result["programs"][-1]["record"] = record_stop(rec)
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


def _adapt_ini(text, speed=10.0, extra_hal=()):
    """The sample ini without GUI/vismach, driven by ./flankcam_display.py, faster axes;
    ``extra_hal`` (halcmd command lines) appended to the ``[HAL]`` section as ``HALCMD``."""
    out = []
    section = ""
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            if section == "[HAL]":
                out.extend(f"HALCMD = {cmd}" for cmd in extra_hal)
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
    if section == "[HAL]":
        out.extend(f"HALCMD = {cmd}" for cmd in extra_hal)
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- recording

#: What the recorder samples every servo period: (HAL pin, sampler type, scaled).
#: ``halsampler`` prints floats with ``%f`` (6 decimals); the scaled ones go through a
#: ``mult2`` by REC_SCALE = 2**20 first (exact in binary), which leaves ~5e-13 mm.
REC_PINS = (
    tuple((f"joint.{j}.pos-cmd", "f", True) for j in range(5))
    + tuple((f"joint.{j}.coarse-pos-cmd", "f", True) for j in range(5))
    + tuple((f"axis.{a}.pos-cmd", "f", True) for a in "xyzac")
    + (
        ("motion.program-line", "s", False),
        ("motion.motion-type", "s", False),
        ("motion.current-vel", "f", True),
        ("motion.in-position", "b", False),
        ("motion.tooloffset.z", "f", True),
    )
)
REC_SCALE = 2.0**20


def _signals_of(ini_text):
    """pin -> signal for the ``HALCMD = net SIG pins...`` lines of an ini (a pin already on
    a signal must be sampled through that signal)."""
    out = {}
    for line in ini_text.splitlines():
        m = re.match(r"\s*HALCMD\s*=\s*net\s+(\S+)\s+(.*)", line)
        if m:
            for pin in m.group(2).replace("<=", " ").replace("=>", " ").split():
                out[pin] = m.group(1)
    return out


def _recorder_hal(depth, linked):
    """halcmd lines: one ``mult2`` per scaled pin and a ``sampler`` FIFO of all REC_PINS,
    appended to the servo thread after motion (so a sample is that period's command);
    sampling starts disabled (the display program turns it on around each program)."""
    scaled = [k for k, (_pin, _t, sc) in enumerate(REC_PINS) if sc]
    names = ",".join(f"fcrec-mult{k}" for k in scaled)
    cfg = "".join(t for _pin, t, _sc in REC_PINS)
    lines = [
        f"loadrt mult2 names={names}",
        f"loadrt sampler depth={int(depth)} cfg={cfg}",
        "setp sampler.0.enable 0",
    ]
    lines += [f"addf fcrec-mult{k} servo-thread" for k in scaled]
    lines.append("addf sampler.0 servo-thread")
    for k, (pin, _t, sc) in enumerate(REC_PINS):
        sig = linked.get(pin, f"fcrec-sig{k}")
        src = "" if pin in linked else f" {pin}"
        if sc:
            lines.append(f"setp fcrec-mult{k}.in1 {REC_SCALE:.0f}")
            lines.append(f"net {sig}{src} fcrec-mult{k}.in0")
            lines.append(f"net fcrec-scaled{k} fcrec-mult{k}.out sampler.0.pin.{k}")
        else:
            lines.append(f"net {sig}{src} sampler.0.pin.{k}")
    return lines


def _servo_period(ini_text):
    m = re.search(r"^\s*SERVO_PERIOD\s*=\s*(\d+)", ini_text, re.M)
    return int(m.group(1)) * 1e-9 if m else 1e-3


def parse_halsampler(text, period):
    """Arrays from ``halsampler -t`` output of REC_PINS (one line per sample: sample number,
    then the pins; ``overrun`` lines mark gaps). ``gaps`` counts the missing sample numbers
    between the first and the last sample. (In LinuxCNC 2.9 a sample the full FIFO refuses
    takes no number, so losses show only in the sampler's ``overruns``.)"""
    rows = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line == "overrun":  # gaps are read off the sample numbers
            continue
        rows.append(line.split())
    n = len(REC_PINS) + 1
    if any(len(r) != n for r in rows):
        raise ValueError(f"halsampler line with other than {n} fields")
    if not rows:
        data = np.zeros((0, n))
    else:
        data = np.array(rows, dtype=float)
    sample = data[:, 0].astype(np.int64)
    vals = data[:, 1:]
    scale = np.array([REC_SCALE if sc else 1.0 for _p, _t, sc in REC_PINS])
    vals = vals / scale
    col = {pin: k for k, (pin, _t, _sc) in enumerate(REC_PINS)}
    gaps = int(sample[-1] - sample[0] + 1 - len(sample)) if len(sample) else 0
    world = vals[:, [col[f"axis.{a}.pos-cmd"] for a in "xyzac"]]
    tool_offset = vals[:, col["motion.tooloffset.z"]]
    tip = world.copy()
    tip[:, 2] -= tool_offset
    line = vals[:, col["motion.program-line"]].astype(np.int64)
    return {
        "t": (sample - sample[0]) * period if len(sample) else np.zeros(0),
        "sample": sample,
        "joints": vals[:, [col[f"joint.{j}.pos-cmd"] for j in range(5)]],
        "joints_coarse": vals[:, [col[f"joint.{j}.coarse-pos-cmd"] for j in range(5)]],
        "world": world,
        "tip": tip,
        "line": line,
        "block": np.r_[line[1:], line[-1:]],
        "motion_type": vals[:, col["motion.motion-type"]].astype(np.int64),
        "current_vel": vals[:, col["motion.current-vel"]],
        "in_position": vals[:, col["motion.in-position"]].astype(bool),
        "tool_offset": tool_offset,
        "period": period,
        "gaps": gaps,
    }


def run_simulation(
    programs,
    mdi=(),
    timeout=40.0,
    workdir=None,
    speed=10.0,
    record=False,
    record_depth=20000,
    record_tail=0.2,
):
    """Run programs (texts) and MDI blocks through a headless xyzac-trt LinuxCNC.

    Parameters
    ----------
    programs : list of str
        Program texts, run one after the other.
    mdi : list of list of str
        MDI command blocks run afterwards; the joint positions after each are recorded.
    speed : float
        Factor on the sample config's velocities and accelerations (real time!).
    record : bool
        Record every servo period of each program (see :func:`record_motion`): per
        program a ``record`` dict of arrays.
    record_depth : int
        Depth (samples) of the sampler FIFO that ``halsampler`` drains while the program
        runs; it only has to absorb the time halsampler is not scheduled.
    record_tail : float
        Seconds recorded after the program has finished (the machine at rest).

    Returns
    -------
    dict
        ``programs``: per program ``finished``, ``errors`` (error-channel messages),
        ``joints`` (and ``record``); ``mdi``: per block ``errors``, ``joints``,
        ``position``; ``fatal``; ``returncode``; ``log`` (LinuxCNC's print file on failure).
    """
    ok, reason = simulation_available()
    if not ok:
        raise MissingDependencyError(reason)
    base = tempfile.mkdtemp(prefix="flankcam-lcnc-", dir=workdir)
    cfg = Path(base) / "xyzac"
    shutil.copytree(SAMPLE_DIR, cfg)
    sample_ini = (SAMPLE_DIR / "xyzac-trt.ini").read_text()
    ini_text = _adapt_ini(sample_ini, speed)
    if record:
        hal = _recorder_hal(record_depth, _signals_of(ini_text))
        ini_text = _adapt_ini(sample_ini, speed, extra_hal=hal)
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
                "record": bool(record),
                "record_tail": float(record_tail),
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
    period = _servo_period(ini_text)
    for run in result["programs"]:
        rec = run.get("record")
        if rec is None:
            continue
        path = Path(rec.pop("path"))
        arrays = parse_halsampler(path.read_text() if path.is_file() else "", period)
        run["record"] = {**arrays, **rec}
        run["record"]["dropped"] = max(rec["overruns"], arrays["gaps"])
    if not os.environ.get("FLANKCAM_KEEP_SIM"):
        shutil.rmtree(base, ignore_errors=True)
    return result


def record_motion(program_text, timeout=40.0, workdir=None, speed=10.0, depth=20000, tail=0.2):
    """Run one program in the headless xyzac-trt simulation and record its motion at servo
    rate (HAL ``sampler`` in the servo thread, drained continuously by ``halsampler``).

    Sampling is switched on just before the program starts and off ``tail`` seconds after
    it has finished; halsampler is stopped only once the FIFO is empty, so every sample of
    that span is returned unless the FIFO overflowed because halsampler was not scheduled
    for ``depth`` periods (20 s by default). ``dropped`` says how many samples were lost
    then (the sampler's ``overruns``): the remaining samples are numbered without gaps, so
    with ``dropped > 0`` the time axis ``t`` is wrong from the first loss on. Check
    ``dropped == 0``; raise ``depth`` otherwise. Measured here: 0 dropped with the default
    depth on a 4 s program; 399 of 668 with ``depth=5``.

    Returns
    -------
    dict
        Per sample (m samples, one per servo period ``period``, 1 ms in this config):

        - ``t`` (m,) seconds since the first sample (sample number × ``period``);
          ``sample`` (m,) halsampler's sample numbers;
        - ``joints`` (m, 5) ``joint.0..4.pos-cmd``: X Y Z A C joints (mm, degrees), what the
          servos are given. They come out of LinuxCNC's cubic joint interpolator:
          ``joints[k]`` is ``joints_coarse[k - 2]`` smoothed (by up to ~5e-4 mm or degrees
          where the acceleration jumps, at speed 10), equal at rest;
        - ``joints_coarse`` (m, 5) ``joint.0..4.coarse-pos-cmd``: the inverse kinematics of
          ``world`` in the same period;
        - ``world`` (m, 5) ``axis.{x,y,z,a,c}.pos-cmd``: the commanded world position in
          machine coordinates (no G5x/G92 offsets); with TCP on (M428) it is the tool tip
          shifted by the tool length in Z; ``tip`` (m, 5) = ``world`` with
          ``tool_offset`` taken off Z: the programmed X Y Z A C (zero work offsets);
        - ``line`` (m,) ``motion.program-line``, the line of the executing block (0 idle); it
          changes one period after the position has left the previous block's end, so
          ``block`` (m,) = ``line`` one sample later is the block each position belongs to;
        - ``motion_type`` (m,) ``motion.motion-type`` (0 idle, 1 traverse, 2 feed, 3 arc, ...;
          lags like ``line``); ``current_vel`` (m,) ``motion.current-vel``; ``in_position``
          (m,) ``motion.in-position``; ``tool_offset`` (m,) ``motion.tooloffset.z``.

        And ``period`` (s); ``dropped`` (samples lost: the sampler's ``overruns`` over the
        run, or the gaps in the sample numbers, ``gaps``, if more); ``drained``,
        ``alive_at_end``, ``returncode``, ``stderr`` (halsampler's state when it was
        stopped); of the run: ``finished``, ``errors`` (error-channel messages), ``fatal``,
        ``log``.
    """
    result = run_simulation(
        [program_text],
        timeout=timeout,
        workdir=workdir,
        speed=speed,
        record=True,
        record_depth=depth,
        record_tail=tail,
    )
    out = {"fatal": result.get("fatal"), "log": result.get("log", "")}
    if result["programs"]:
        run = result["programs"][0]
        out.update(run.get("record") or {})
        out["finished"] = run["finished"]
        out["errors"] = run["errors"]
    else:
        out.update(finished=False, errors=[])
    return out
