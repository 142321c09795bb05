"""`verify` of a program planned with a tapered ball-end cutter reads the cutter from the
program's header: its shape, radius, taper, flute and gauge, not a cylinder of that radius."""

import json
from pathlib import Path

import pytest

from flankcam.plan import plan, verify
from flankcam.post import program_header
from flankcam.recognize.output import recognition_to_dict

ROOT = Path(__file__).resolve().parents[1]


def test_a_tapered_program_is_verified_with_its_own_cutter(tmp_path):
    result = plan(ROOT / "samples" / "drafted_cone.xyz", tool_radius=3.0, cutter="taper-ball",
                  taper_deg=5.0, compare=False)
    program = tmp_path / "cone.ngc"
    program.write_text(result.program)
    surface = tmp_path / "cone.surface.json"
    surface.write_text(json.dumps(recognition_to_dict(result.recognition)))
    said = program_header(result.program)["tool"]
    c = result.toolpath.cutter
    assert said["shape"] == "taper-ball" and said["taper_deg"] == pytest.approx(5.0)
    assert said["radius"] == pytest.approx(3.0)
    assert said["flute"] == pytest.approx(c.flute_length, abs=1e-4)
    assert said["gauge"] == pytest.approx(c.gauge_length, abs=1e-4)
    checked = verify(program, "linuxcnc-xyzac-trt", surface)
    tool = checked.report["tool"]
    assert tool["shape"] == "taper-ball" and tool["taper_deg"] == pytest.approx(5.0)
    assert any("cutter taper-ball, taper 5° from the program header" in n
               for n in checked.report["notes"])
    # the same program and surface: the verdict of the plan (a cylinder of radius 3 would
    # cut into the drafted wall above the ball, and fail)
    assert checked.report["max_overcut_mm"] == pytest.approx(result.report["max_overcut_mm"],
                                                             abs=1e-6)
    assert checked.exit_code == result.exit_code


def test_a_flat_end_mill_header_reads_as_before():
    text = ("(tool T1: flat end mill D12.0000 flute 30.6000 gauge 60.0000 mm, S8000)\n")
    said = program_header(text)["tool"]
    assert said == {"number": 1, "radius": 6.0, "flute": 30.6, "gauge": 60.0,
                    "shape": "flat", "taper_deg": 0.0}
