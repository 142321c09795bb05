"""APT CLDATA writer and reader."""

import numpy as np
import pytest
import shapes

from flankcam.errors import InputError
from flankcam.model import Cutter, ToolPath
from flankcam.toolpath.apt import format_apt, parse_apt, read_apt, write_apt
from flankcam.toolpath.path import plan_toolpath


def test_golden_text_of_a_small_path():
    cut = Cutter(5.0, 25.0, 60.0, number=3)
    tp = ToolPath([[0, 0, 50], [0, 0, 5], [1.5, -2.25, 0.0]],
                  [[0, 0, 1], [0, 0, 1], [0.6, 0.0, 0.8]],
                  ["rapid", "approach", "cut"], [0, 250, 900], cut, rpm=8000, strategy="spo")
    assert format_apt(tp, "WALL 1") == (
        "PARTNO/WALL 1\n"
        "$$ FLANKCAM STRATEGY=spo\n"
        "UNITS/MM\n"
        "MULTAX/ON\n"
        "CUTTER/10.000000,0.000000,5.000000,0.000000,0.000000,0.000000,25.000000\n"
        "$$ FLANKCAM GAUGE_LENGTH=60.000000\n"
        "LOADTL/3\n"
        "SPINDL/RPM,8000.000000,CLW\n"
        "RAPID\n"
        "GOTO/0.000000,0.000000,50.000000,0.000000000,0.000000000,1.000000000\n"
        "$$ FLANKCAM MOVE=APPROACH\n"
        "FEDRAT/MMPM,250.000000\n"
        "GOTO/0.000000,0.000000,5.000000,0.000000000,0.000000000,1.000000000\n"
        "$$ FLANKCAM MOVE=CUT\n"
        "FEDRAT/MMPM,900.000000\n"
        "GOTO/1.500000,-2.250000,0.000000,0.600000000,0.000000000,0.800000000\n"
        "FINI\n"
    )


def test_round_trip_of_a_planned_path(tmp_path):
    tp, _ = plan_toolpath(shapes.cubic_blade(), Cutter(6.0, 50.0), "optimized", stock=0.6,
                          passes=2)
    path = tmp_path / "blade.apt"
    write_apt(path, tp)
    back = read_apt(path)
    assert len(back) == len(tp)
    assert np.max(np.abs(back.tips - tp.tips)) <= 5e-7
    assert np.max(np.abs(back.axes - tp.axes)) <= 1e-8
    assert back.kinds == tp.kinds
    assert np.array_equal(back.feeds, tp.feeds)
    assert back.cutter == tp.cutter and back.rpm == tp.rpm and back.strategy == "optimized"
    # write → read → write: the same records; GOTO numbers agree to the last printed digit
    # (the reader re-normalises the axis, which may move the 9th decimal by one unit).
    first, second = path.read_text().splitlines(), format_apt(back).splitlines()
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        if a.startswith("GOTO/"):
            va = np.array(a[5:].split(","), dtype=float)
            vb = np.array(b[5:].split(","), dtype=float)
            assert np.all(np.abs(va - vb) <= [1e-6] * 3 + [1e-9 + 1e-12] * 3)
        else:
            assert a == b


def test_reader_accepts_common_variants():
    text = (
        "PARTNO / OTHER CAM\n"
        "UNITS / MM\n"
        "MULTAX / ON\n"
        "CUTTER / 12.0, 0.0, 6.0, 0, 0, 0, 40.0\n"
        "LOADTL / 7\n"
        "SPINDL / 9000.0, RPM, CLW\n"
        "FEDRAT / 1200.0, MMPM\n"
        "GOTO / 1.0, 2.0, 3.0, $\n"
        "   0.0, 0.0, 1.0  $$ continued\n"
        "COOLNT / ON\n"
        "RAPID\n"
        "GOTO / 1.0, 2.0, 80.0, 0.0, 0.0, 1.0\n"
        "FINI\n"
    )
    tp = parse_apt(text)
    assert tp.kinds == ("cut", "rapid")
    assert tp.feeds.tolist() == [1200.0, 0.0]
    assert tp.tips[0].tolist() == [1.0, 2.0, 3.0]
    assert tp.cutter.radius == 6.0 and tp.cutter.flute_length == 40.0
    assert tp.cutter.number == 7 and tp.rpm == 9000.0


@pytest.mark.parametrize(
    ("body", "pattern"),
    [
        ("GOTO/0,0,0,0,0,2\n", r"line 5: tool axis \[0.0, 0.0, 2.0\] is not a unit vector"),
        ("GOTO/0,0,zz,0,0,1\n", r"line 5: expected numbers"),
        ("GOTO/0,0\n", r"line 5: GOTO needs x,y,z or x,y,z,i,j,k, got 2"),
        ("FEDRAT/10,IPM\n", r"line 5: only MMPM feeds"),
    ],
)
def test_reader_errors_name_the_line(body, pattern):
    text = "PARTNO/X\nUNITS/MM\nMULTAX/ON\nCUTTER/12,0,6,0,0,0,40\n" + body + "FINI\n"
    with pytest.raises(InputError, match=pattern):
        parse_apt(text, "prog.apt")


def test_reader_needs_units_and_cutter():
    with pytest.raises(InputError, match="no UNITS/MM"):
        parse_apt("MULTAX/ON\nCUTTER/12\nGOTO/0,0,0,0,0,1\n")
    with pytest.raises(InputError, match="no CUTTER"):
        parse_apt("UNITS/MM\nMULTAX/ON\nGOTO/0,0,0,0,0,1\n")
