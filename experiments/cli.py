"""The ``prevlane`` command line.

Subcommands are registered by the modules listed in :data:`COMMAND_MODULES` and, automatically,
by every module ``experiments/cmd_*.py`` (in name order). Each such module defines

- ``add_parser(subparsers) -> argparse.ArgumentParser``: adds its subparser with
  ``subparsers.add_parser(name, ...)`` and sets ``func`` with ``parser.set_defaults(func=...)``;
  ``func(args)`` returns the exit status (``int``, or ``None`` for 0);
- optionally ``COMMAND_GROUP = "bench"``: the subcommand then lives under ``prevlane bench``
  (groups are listed in :data:`GROUPS`).

Modules must import heavy dependencies (the prevlane core, highway-env) inside ``func``, so that
``prevlane --help`` works and stays fast. To add a subcommand, write ``experiments/cmd_NAME.py``
(nothing to edit here), or list a module of another name in :data:`COMMAND_MODULES`. Two modules
registering the same name is an error (argparse refuses the second).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence

#: Modules that register subcommands (see the module docstring).
COMMAND_MODULES: list[str] = [
    "experiments.bench_core",
    "experiments.cmd_exoskeleton",
    "experiments.bench_env",
    "experiments.bench_sweep",
]

#: Command groups: name -> help text.
GROUPS: dict[str, str] = {
    "bench": "benchmarks that print timing figures (median and p99)",
}


def command_modules() -> list[str]:
    """:data:`COMMAND_MODULES` followed by the discovered ``experiments.cmd_*`` modules."""
    import experiments

    found = sorted(
        f"experiments.{info.name}"
        for info in pkgutil.iter_modules(experiments.__path__)
        if info.name.startswith("cmd_")
    )
    return COMMAND_MODULES + [name for name in found if name not in COMMAND_MODULES]


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="prevlane",
        description="Preview control barrier functions: experiments, demos and benchmarks.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    group_subparsers: dict[str, argparse._SubParsersAction] = {}
    for module_name in command_modules():
        module = importlib.import_module(module_name)
        group = getattr(module, "COMMAND_GROUP", None)
        if group is None:
            module.add_parser(subparsers)
            continue
        if group not in group_subparsers:
            group_parser = subparsers.add_parser(
                group, help=GROUPS.get(group, ""), description=GROUPS.get(group)
            )
            group_parser.set_defaults(func=_print_help(group_parser))
            group_subparsers[group] = group_parser.add_subparsers(
                dest=f"{group}_command", metavar="NAME"
            )
        module.add_parser(group_subparsers[group])
    parser.set_defaults(func=_print_help(parser))
    return parser


def _print_help(parser: argparse.ArgumentParser):
    def show(_args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    return show


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``prevlane`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except BrokenPipeError:
        # The output went to a reader that stopped early (``prevlane ... | head``).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    return 0 if status is None else int(status)


if __name__ == "__main__":
    raise SystemExit(main())
