"""A CLI that explains itself: every sub-command has a description, every option a help line that gives its
default, and every example printed under a command's help parses as that command."""

from __future__ import annotations

import argparse
import shlex

import pytest

from benchmark.cli.app import EXAMPLES, _every_parser, build_parser


def test_every_command_and_option_explains_itself():
    for p in _every_parser(build_parser()):
        assert p.description, p.prog
        for a in p._actions:
            if isinstance(a, (argparse._SubParsersAction, argparse._HelpAction)):
                continue
            assert a.help, f"{p.prog} {a.option_strings or a.dest}: no help"
        line = p.formatter_class(p.prog)._get_help_string
        for a in p._actions:  # an option with a default says it in its own line
            if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and a.help:
                assert "default" in line(a), f"{p.prog} {a.option_strings[0]}"


def test_run_help_shows_the_default_model():
    run = next(p for p in _every_parser(build_parser()) if p.prog == "forscene-bench run")
    assert "(default: resnet_depth)" in " ".join(run.format_help().split())


@pytest.mark.parametrize("command", sorted(EXAMPLES))
def test_every_example_parses(command):
    parser = build_parser()
    args = parser.parse_args([*command.split(), *shlex.split(EXAMPLES[command].replace("<id>", "abc"))])
    assert callable(args.func)


@pytest.mark.parametrize("argv", [["sweep", "--data", "D", "--runs-dir", "R", "held-out", "--model", "alexnet"],
                                  ["sweep", "held-out", "--model", "alexnet", "--data", "D", "--runs-dir", "R"],
                                  ["sweep", "--data", "D", "--runs-dir", "R", "grid", "--models", "alexnet"],
                                  ["sweep", "--models", "alexnet", "--data", "D", "--runs-dir", "R"]])
def test_sweep_options_count_before_or_after_the_sub_command(argv):
    args = build_parser().parse_args(argv)
    assert (args.data, args.runs_dir, args.seeds, args.profile) == ("D", "R", "0,1,2", "quick")


PROGRESS_COMMANDS = ["data build", "run", "sweep", "sweep grid", "sweep held-out", "depth train"]  # they show progress
WAS_NO_PROGRESS = ["run", "sweep", "sweep grid", "sweep held-out", "depth train"]  # had --no-progress before --quiet
REQUIRED = {"sweep held-out": ["--model", "alexnet"]}


def _leaf(command: str) -> argparse.ArgumentParser:
    from benchmark.cli.app import _find

    return _find(build_parser(), command.split())


@pytest.mark.parametrize("command", PROGRESS_COMMANDS)
def test_quiet_is_the_one_name_for_no_progress(command):
    help_text = _leaf(command).format_help()
    assert "--quiet" in help_text and "no-progress" not in help_text  # the old name is not advertised
    parse = build_parser().parse_args
    assert parse([*command.split(), *REQUIRED.get(command, []), "--quiet"]).quiet is True
    assert parse([*command.split(), *REQUIRED.get(command, [])]).quiet is False


@pytest.mark.parametrize("command", WAS_NO_PROGRESS)
def test_no_progress_still_works_where_scripts_used_it(command):
    args = build_parser().parse_args([*command.split(), *REQUIRED.get(command, []), "--no-progress"])
    assert args.quiet is True and not hasattr(args, "no_progress")


def test_quiet_given_before_a_sweep_sub_command_is_kept():
    assert build_parser().parse_args(["sweep", "--quiet", "grid", "--models", "alexnet"]).quiet is True


def test_every_command_that_drives_progress_takes_quiet():
    """A command whose function hands a ``progress`` switch to the library has ``--quiet``."""
    import inspect

    for p in _every_parser(build_parser()):
        func = p.get_default("func")
        if func is not None and "progress=" in inspect.getsource(func):
            assert "quiet" in {a.dest for a in p._actions}, p.prog
