"""The command line's parsing: points X,Y,Z whose first coordinate is negative."""

import re

import pytest

from flankcam.cli import COMMANDS, VECTOR_OPTIONS, attach_negative_vectors, build_parser, main

# the least each command needs besides the option under test
REQUIRED = {
    "recognize": ["scan.xyz"],
    "plan": ["scan.xyz", "--tool-radius", "6"],
    "verify": ["p.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "s.json"],
}


@pytest.fixture
def helps(capsys):
    out = {}
    for name, _add, _run in COMMANDS:
        with pytest.raises(SystemExit):
            build_parser().parse_args([name, "--help"])
        out[name] = capsys.readouterr().out
    return out


def test_every_vector_option_is_known(helps):
    found = {(name, opt) for name, text in helps.items()
             for opt in re.findall(r"(--[a-z-]+) X,Y,Z", text)}
    assert found == {("recognize", "--viewpoint"), ("plan", "--viewpoint"),
                     ("segment", "--viewpoint"), ("plan", "--origin"), ("verify", "--origin")}
    assert {opt for _name, opt in found} == set(VECTOR_OPTIONS)


@pytest.mark.parametrize("command, option", [
    ("recognize", "--viewpoint"), ("plan", "--viewpoint"), ("plan", "--origin"),
    ("verify", "--origin")])
@pytest.mark.parametrize("spelling", ["apart", "equals", "abbreviated"])
def test_a_negative_first_coordinate_is_a_value(command, option, spelling):
    value = "-100,0,50"
    if spelling == "apart":
        words = [option, value]
    elif spelling == "equals":
        words = [f"{option}={value}"]
    else:
        words = [option[:5], value]  # --vie / --ori: argparse's unique prefixes
    args = build_parser().parse_args(attach_negative_vectors([command, *REQUIRED[command],
                                                              *words]))
    assert getattr(args, option[2:]) == [-100.0, 0.0, 50.0]


def test_negative_coordinates_anywhere_and_other_values_untouched():
    argv = ["plan", "scan.xyz", "--tool-radius", "6", "--origin", "-.5,-2,-3e1",
            "--viewpoint", "-1e3, -2, 0", "--overcut-tol", "-1", "--", "--origin", "-1,2,3"]
    assert attach_negative_vectors(argv) == [
        "plan", "scan.xyz", "--tool-radius", "6", "--origin=-.5,-2,-3e1",
        "--viewpoint=-1e3, -2, 0", "--overcut-tol", "-1", "--", "--origin", "-1,2,3"]
    # an option that is not a point keeps argparse's own handling of a leading minus
    assert attach_negative_vectors(["plan", "--stock", "-1,2"]) == ["plan", "--stock", "-1,2"]


def test_a_bad_negative_point_is_still_one_clear_error(capsys):
    assert main(["plan", "scan.xyz", "--tool-radius", "6", "--viewpoint", "-100,0"]) == 2
    err = capsys.readouterr().err
    assert err == ("flankcam plan: error: argument --viewpoint: --viewpoint must be three "
                   "numbers X,Y,Z (mm), got '-100,0'\n")
    assert main(["verify", "p.ngc", "--post", "x", "--surface", "s.json", "--origin",
                 "-1,a,2"]) == 2
    assert capsys.readouterr().err == ("flankcam verify: error: argument --origin: --origin "
                                       "must be three numbers X,Y,Z (mm), got '-1,a,2'\n")
