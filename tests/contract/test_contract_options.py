"""Class 4 and 6 of the error contract: every option is range-checked by the parser.

Generated from the parser itself, so an option added later is covered too: no
option may take a bare ``float``/``int``; every converter refuses NaN, infinities
and absurd magnitudes; a bounded converter accepts exactly the finite values in
its range (hypothesis); and ``uscal <command> ... --option <absurd>`` ends with one
line ``uscal: error: <command>: argument --option: ...``, exit 2, no file.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest
from contract_helpers import BASE, Workspace, assert_contract, run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from uscal.cli import build_parser

ABSURD = ("nan", "inf", "-inf", "1e300", "-1e300", "9" * 30, "-" + "9" * 30, "")


def _subparsers(parser: argparse.ArgumentParser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name), sub
                yield from _subparsers(sub, (*prefix, name))


def _typed_actions():
    """(command words, action) for every argument with a type converter."""
    for words, sub in _subparsers(build_parser()):
        for action in sub._actions:
            if action.type is not None and action.type not in (str, Path):
                yield words, action


TYPED = list(_typed_actions())


def _id(words, action) -> str:
    name = action.option_strings[-1] if action.option_strings else action.dest
    return f"{' '.join(words)}:{name}"


def test_no_option_takes_a_bare_number():
    bare = [_id(w, a) for w, a in TYPED if a.type in (float, int)]
    assert bare == [], f"options without a range (use uscal._commands._types): {bare}"


@pytest.mark.parametrize(("words", "action"), TYPED, ids=[_id(w, a) for w, a in TYPED])
def test_every_converter_refuses_absurd_values(words, action):
    for text in ABSURD:
        with pytest.raises((argparse.ArgumentTypeError, ValueError)):
            action.type(text)


BOUNDED = [(w, a) for w, a in TYPED if hasattr(a.type, "bounds")]


def test_most_options_are_bounded_numbers():
    assert len(BOUNDED) >= 50


@pytest.mark.parametrize(("words", "action"), BOUNDED, ids=[_id(w, a) for w, a in BOUNDED])
@settings(max_examples=40, deadline=None)
@given(value=st.one_of(st.floats(), st.integers(-(10**20), 10**20)))
def test_a_bounded_converter_accepts_exactly_its_range(words, action, value):
    low, high, low_open = action.type.bounds
    integer = isinstance(low, int) and isinstance(high, int) and not isinstance(low, bool)
    text = str(value) if isinstance(value, int) else repr(value)
    inside = math.isfinite(value) and low <= value <= high and not (low_open and value == low)
    if integer and not isinstance(value, int):
        inside = False  # "2.0" is not a whole number for argparse's int
    try:
        parsed = action.type(text)
    except (argparse.ArgumentTypeError, ValueError):
        assert not inside, (text, action.type.bounds)
    else:
        assert inside, (text, action.type.bounds)
        assert parsed == value


def _cli_cases():
    for words, action in TYPED:
        key = " ".join(words[:2]) if " ".join(words[:2]) in BASE else words[0]
        if not action.option_strings or key not in BASE:
            continue
        if words == ("simulate",):  # the kind's options belong to "simulate nwire"
            continue
        yield pytest.param(key, action.option_strings[-1], action.nargs, id=_id(words, action))


@pytest.mark.parametrize(("command", "option", "nargs"), list(_cli_cases()))
def test_an_absurd_option_value_is_one_usage_line(command, option, nargs, work: Workspace,
                                                  capsys):
    count = nargs if isinstance(nargs, int) else 1
    argv = [*work.argv(BASE[command]), option, *(["1e300"] * count)]
    before = work.snapshot()
    name = "simulate nwire" if command == "simulate" else command
    pattern = rf"^uscal: error: {name}.*: argument {option}"
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


NAMED = [  # the audit's cases, refused by the parser or before the work
    ("simulate", ["--seed", "-1"], r"argument --seed: need at least 0"),
    ("demo", ["--seed", "-1"], r"argument --seed: need at least 0"),
    ("temporal", ["--seed", "-1"], r"argument --seed: need at least 0"),
    ("shape", ["--seed", "-1"], r"argument --seed: need at least 0"),
    ("info", ["--sep", ""], r"argument --sep: expected one delimiter character"),
    ("shape", ["--open-radius-px", "100000000"], r"argument --open-radius-px: at most 50 px"),
    ("shape", ["--open-radius-px", "1e8"], r"argument --open-radius-px: expected a radius"),
    ("shape", ["--diameter-mm", "1e300"], r"argument --diameter-mm: must be within 0.05..50"),
    ("phantom", ["--tolerance", "1e-9"], r"argument --tolerance: must be within 0.005..1 mm"),
    ("nwire", ["--bootstrap", "100000"], r"argument --bootstrap: at most 2000 resamples"),
    ("nwire", ["--method", "linear", "--bootstrap", "50"],
     r"--bootstrap re-fits the nonlinear method only, not --method linear"),
    ("nwire", ["--tracker-lag", "1e6"], r"argument --tracker-lag: must be within -5..5 s"),
    ("simulate", ["--dropout-probability", "5"], r"argument --dropout-probability: must be"),
    ("simulate", ["--frames", "100000000"], r"100000000 frames of 400x300 px would need about"),
    ("simulate", ["--frames", "1000000", "--image-size", "100000", "100000"],
     r"1000000 frames of 100000x100000 px would need about 30 PB of memory"),
    ("export", ["--frame", "99999999999"], r"argument --frame: at most 10000000"),
    ("export", ["--transform", "Nope"], r"result\.json \(uscal\.nwire/1\) has no transform Nope"),
    ("export", ["--transform", "ImageToReference"], r"needs --capture and --frame"),
    ("nwire", ["--no-such-option"], r"^uscal: error: nwire: unrecognized arguments"),
    ("nwire", ["--method", "magic"], r"argument --method: invalid choice: 'magic'"),
]


@pytest.mark.parametrize(("command", "extra", "pattern"), NAMED,
                         ids=[f"{c}{' '.join(e)}" for c, e, _ in NAMED])
def test_named_option_cases(command, extra, pattern, work: Workspace, capsys):
    argv = [*work.argv(BASE[command]), *extra]
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


def test_a_missing_required_option_is_one_line(capsys):
    outcome = run_main(["nwire", "capture.igs.mha"], capsys)
    assert outcome.code == 2
    assert outcome.err == (
        "uscal: error: nwire: the following arguments are required: --config, -o/--output "
        "(see uscal nwire --help)\n"
    )
    outcome = run_main(["simulate"], capsys)
    assert (outcome.code, outcome.err.count("\n")) == (2, 1)
    assert outcome.err.startswith("uscal: error: simulate: choose what to simulate")
    outcome = run_main(["no-such-command"], capsys)
    assert (outcome.code, outcome.err.count("\n")) == (2, 1)
    assert outcome.err.startswith("uscal: error: argument COMMAND: invalid choice")


def test_help_still_shows_the_usage(capsys):
    outcome = run_main(["nwire", "--help"], capsys)
    assert outcome.code == 0 and outcome.out.startswith("usage: uscal nwire")
