"""Initialization-check messages are data, never printf formats.

A message is split at its ``%g`` placeholders when the FMU is generated; the
wrapper prints the numbers between the pieces. A ``%s`` (which used to reach
snprintf as the format and crash fmi2ExitInitializationMode) is refused at
build time, naming the block; ``%%`` is a percent sign.
"""
import casadi as ca
import pytest

from fmi_harness import harness
from fmu.build import build_fmu
from fmu.codegen import message_pieces
from models.block import Block, Check, Variable, make_functions, symbols


def _block(message, name="checked"):
    params = [Variable("a", "a value", "1", 1.0), Variable("b", "another", "1", 2.0)]
    t, x, z, u, p = symbols({"p": 2})
    f = make_functions(t, x, z, u, p, y=p[0] + p[1])
    check = Check(ca.Function("c", [p], [ca.vertcat(p[0] > p[1], p[0], p[1])]), message)
    return Block(name, "a block with a check", params, [], [Variable("y", "sum")], checks=[check], **f)


@pytest.mark.parametrize("message, pieces", [
    ("a=%g is above b=%g", ["a=", " is above b=", ""]),
    ("100%% sure: %g", ["100% sure: ", ""]),
    ("no numbers", ["no numbers"]),
    ("%g%g", ["", "", ""]),
])
def test_messages_split_at_their_placeholders(message, pieces):
    assert message_pieces("blk", message) == pieces


@pytest.mark.parametrize("message, directive", [
    ("crash %s here", "%s"), ("%d items", "%d"), ("%n", "%n"), ("trailing %", "%"), ("%.3g", "%."),
])
def test_other_directives_are_refused_at_build_time(message, directive, tmp_path):
    with pytest.raises(ValueError, match=rf"block checked: check message .* uses {directive}"):
        build_fmu(_block(message), tmp_path)


def test_more_than_four_numbers_are_refused():
    with pytest.raises(ValueError, match="more than 4 %g placeholders"):
        message_pieces("blk", "%g %g %g %g %g")


def test_the_failing_check_prints_its_numbers_between_the_pieces(tmp_path):
    fmu = build_fmu(_block("a=%g must not exceed b=%g (100%% of it)"), tmp_path)
    with harness(fmu) as h:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.set(a=3.5, b=-1e-7)
        msg = h.expect_error(h.fmu.exitInitializationMode)
    # the logger gets a printf format (FMI 2.0 2.1.5), '%' escaped; this harness prints it unformatted
    assert msg.replace("%%", "%") == "fmi2ExitInitializationMode: a=3.5 must not exceed b=-1e-07 (100% of it)"
