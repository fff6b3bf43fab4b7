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

Every parser gets :class:`experiments.cli_args.HelpFormatter` (defaults shown, reST shown
plainly). Errors: :func:`main` turns the project's errors (:class:`prevlane.errors.PrevlaneError`,
which every error type of prevlane, roads, controllers and experiments derives from) and
``OSError`` (files that cannot be read or written) into one line ``prevlane COMMAND: error:
MESSAGE`` on stderr and exit status 2, as argparse does for bad arguments; a command therefore
validates its parameters (builds its experiment, prepares its output paths) before it runs
anything, and raises rather than prints. Any other exception is a bug and keeps its traceback.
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
    "prevlane.experiments.bench_core",
    "prevlane.experiments.cmd_exoskeleton",
    "prevlane.experiments.bench_env",
    "prevlane.experiments.bench_sweep",
]

#: Command groups: name -> help text.
GROUPS: dict[str, str] = {
    "bench": "benchmarks that print timing figures (median and p99)",
}


def command_modules() -> list[str]:
    """:data:`COMMAND_MODULES` followed by the discovered ``experiments.cmd_*`` modules."""
    import prevlane.experiments as experiments

    found = sorted(
        f"prevlane.experiments.{info.name}"
        for info in pkgutil.iter_modules(experiments.__path__)
        if info.name.startswith("cmd_")
    )
    return COMMAND_MODULES + [name for name in found if name not in COMMAND_MODULES]


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every registered subcommand."""
    from prevlane.experiments.cli_args import HelpFormatter

    parser = argparse.ArgumentParser(
        prog="prevlane",
        description="Preview control barrier functions: experiments, demos and benchmarks.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--version",
        action=_VersionAction,
        help="print the version and which braking-prediction kernel is in use, and exit",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    group_subparsers: dict[str, argparse._SubParsersAction] = {}
    for module_name in command_modules():
        module = importlib.import_module(module_name)
        group = getattr(module, "COMMAND_GROUP", None)
        if group is not None and group not in group_subparsers:
            group_parser = subparsers.add_parser(
                group,
                help=GROUPS.get(group, ""),
                description=GROUPS.get(group),
                formatter_class=HelpFormatter,
            )
            group_parser.set_defaults(func=_print_help(group_parser), cli_prog=group_parser.prog)
            group_subparsers[group] = group_parser.add_subparsers(
                dest=f"{group}_command", metavar="NAME"
            )
        command = module.add_parser(subparsers if group is None else group_subparsers[group])
        command.formatter_class = HelpFormatter
        command.set_defaults(cli_prog=command.prog)  # the name in its error messages
    parser.set_defaults(func=_print_help(parser), cli_prog=parser.prog)
    return parser


class _VersionAction(argparse.Action):
    """``--version``: the installed version and :data:`prevlane.prediction.KERNEL_DESCRIPTION`
    (imported only when asked, so that building the parser stays light)."""

    def __init__(self, option_strings: Sequence[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from importlib.metadata import version

        from prevlane.prediction import KERNEL_DESCRIPTION, check_environment

        check_environment()
        print(f"prevlane {version('prevlane')}\nkernel: {KERNEL_DESCRIPTION}")
        parser.exit()


def _print_help(parser: argparse.ArgumentParser):
    def show(_args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    return show


def _user_error(exc: Exception) -> str | None:
    """The one-line message of an error that is the user's (bad parameters, unreadable or
    unwritable files), or None for a bug."""
    # Looked up rather than imported: an exception can only be a PrevlaneError if
    # prevlane.errors is loaded, and importing prevlane may be what failed.
    errors = sys.modules.get("prevlane.errors")
    if isinstance(exc, OSError):
        text = f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else str(exc)
    elif errors is not None and isinstance(exc, errors.PrevlaneError):
        text = str(exc)
    else:
        return None
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``prevlane`` console script; returns the exit status."""
    prog = "prevlane"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        prog = args.cli_prog
        status = args.func(args)
    except BrokenPipeError:
        # The output went to a reader that stopped early (``prevlane ... | head``).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except Exception as exc:
        message = _user_error(exc)
        if message is None:
            raise
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2
    return 0 if status is None else int(status)


if __name__ == "__main__":
    raise SystemExit(main())
