"""The ``forscene-bench`` command line. Sub-commands live beside the code they drive; this file wires them.

Every user error (bad scene JSON, unknown model, a dataset of another format, ...) prints one line naming
the file, field or value and exits with code 2; SIGTERM and SIGINT end it with 143 and 130
(``benchmark.signals``). Heavy backends are imported only inside the commands.
"""

from __future__ import annotations

import argparse
import sys

from benchmark import __version__
from benchmark.cli import data as cli_data
from benchmark.cli import depth as cli_depth
from benchmark.cli import results as cli_results
from benchmark.cli import train as cli_train
from benchmark.errors import ForSceneError
from benchmark.signals import Interrupted, handle_signals

EXIT_USAGE = 2


class DefaultsFormatter(argparse.HelpFormatter):
    """Every option's default in its help line, unless the line already says it (or there is none to say)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def _every_parser(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield from _every_parser(child)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forscene-bench",
        description="Benchmark for predicting the effect of forces on objects in images (ForScene).",
    )
    parser.add_argument("--version", action="version", version=f"forscene-bench {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    cli_data.add_parsers(sub)
    cli_train.add_parsers(sub)
    cli_results.add_parsers(sub)
    cli_depth.add_parsers(sub)
    for p in _every_parser(parser):
        p.formatter_class = DefaultsFormatter
        for action in p._actions:  # a sub-command without its own description takes its one-line help
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    child = action.choices[choice.dest]
                    child.description = child.description or (choice.help[:1].upper() + choice.help[1:] + ".")
    for command, example in EXAMPLES.items():
        child = _find(parser, command.split())
        child.epilog = f"example: forscene-bench {command} {example}"
    return parser


EXAMPLES = {  # one line per sub-command a newcomer starts with
    "data build": "--preset tiny --out data/tiny",
    "data info": "data/tiny",
    "data show": "data/tiny --sample 0 --out push.png",
    "run": "--model force_lookup --data data/tiny",
    "models": "--profile quick",
    "simulate": "--data data/tiny --push proc-000000/4/0/3",  # a stored push; or --scene/--object/--point/--force
    "evaluate": "--data data/tiny --predictions runs/<id>/predictions/test_predictions.parquet",
    "leaderboard": "--with-records leaderboards/results --out runs/leaderboard",
    "sweep": "--models alexnet,force_lookup --seeds 0,1,2 --data data/tiny",
    "submit": "--data data/tiny --predictions preds.parquet --name my_method --meta meta.yaml",
}


def _find(parser: argparse.ArgumentParser, words: list[str]) -> argparse.ArgumentParser:
    for word in words:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with handle_signals():  # SIGTERM / SIGINT: exit 128 + signal (143 / 130); see benchmark.signals
            return int(args.func(args) or 0)
    except ForSceneError as e:  # one line, whatever the message holds (a YAML error quotes the source over lines)
        print(f"forscene-bench: error: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_USAGE
    except Interrupted as e:
        print(f"forscene-bench: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("forscene-bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
