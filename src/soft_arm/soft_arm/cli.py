"""The `soft-arm` command: one subcommand per task, each dispatched to the module that owns it.

The cli only dispatches: `soft-arm <command> ARGS...` imports the target module when the command
runs (so `soft-arm --help` stays fast and imports neither numba nor rclpy) and calls its
function with ARGS; each target defines its own argument parser (`soft-arm <command> --help`).
"""
from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass
from typing import Callable, Sequence


@dataclass(frozen=True)
class Command:
    """A subcommand: ``module:function`` called with the remaining argv, and its one-line help."""

    module: str
    function: str
    help: str


COMMANDS: dict[str, Command] = {
    "bench": Command("soft_arm.bench", "main", "benchmark figures of the rod core and the loop"),
    "run": Command("soft_arm.run_cli", "run_main", "run one closed-loop experiment"),
    "reproduce": Command("soft_arm.run_cli", "reproduce_main",
                         "reproduce the paper's scenarios and figures"),
    "launch": Command("soft_arm.launcher", "main", "start the ROS 2 nodes of a scenario"),
    "report": Command("soft_arm.report", "main", "summarize a finished run or a recorded bag"),
    "repair-bag": Command("arm_interface.bag_writer", "repair_main",
                          "make a bag left by a killed recorder readable"),
    "conformance": Command("soft_arm.conformance", "main",
                           "check an arm or driver against the wire contract"),
    "robustness": Command("soft_arm.robustness", "main", "tracking with real sensors/actuators"),
    "reach": Command("soft_arm.reach", "main",
                     "reach benchmark: random tip-pose goals, in-process"),
    "goal": Command("soft_arm.goal_cli", "main", "send one goal to a running `launch goal`"),
}


class CommandUnavailable(RuntimeError):
    """The module or function a subcommand dispatches to is not installed."""


def _is_missing(error: ModuleNotFoundError, module: str) -> bool:
    """True when ``error`` is about ``module`` itself (or a parent package), not about something
    the module imports: a broken dependency must surface with its own traceback."""
    missing = error.name or ""
    return missing == module or module.startswith(missing + ".")


def resolve(name: str) -> Callable[[list[str]], object]:
    """The function behind subcommand ``name``; raises CommandUnavailable with a clear reason."""
    command = COMMANDS[name]
    try:
        module = importlib.import_module(command.module)
    except ModuleNotFoundError as error:
        if not _is_missing(error, command.module):
            raise
        raise CommandUnavailable(
            f"soft-arm {name}: not available: module {command.module} is not installed "
            f"({error}); run `make venv` or install the soft-arm packages") from None
    function = getattr(module, command.function, None)
    if not callable(function):
        raise CommandUnavailable(
            f"soft-arm {name}: not available: {command.module} has no function "
            f"{command.function}(argv)")
    return function


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: lists the commands; each target parses its own options."""
    from soft_arm import __version__

    width = max(len(name) for name in COMMANDS) + 2
    listing = "\n".join(f"  {name:<{width}}{command.help}" for name, command in COMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="soft-arm",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Soft continuum arm control stack: Cosserat rod simulator, decentralized\n"
                    "segment controllers, reference scenarios, bags.\n\ncommands:\n" + listing,
        epilog="Run `soft-arm <command> --help` for the options of a command.")
    parser.add_argument("--version", action="version", version=f"soft-arm {__version__}")
    parser.add_argument("command", metavar="<command>", choices=list(COMMANDS),
                        help="one of the commands above")
    parser.add_argument("args", metavar="ARGS", nargs=argparse.REMAINDER,
                        help="passed on to the command")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `soft-arm`: returns the process exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not args or args[0] not in COMMANDS:
        if not args:
            parser.print_help(sys.stderr)
            return 2
        parser.parse_args(args)  # --help / --version exit here; an unknown command errors
        return 2
    name, rest = args[0], args[1:]
    try:
        function = resolve(name)
    except CommandUnavailable as error:
        print(error, file=sys.stderr)
        return 2
    status = function(rest)
    # The targets return an exit status (int) or None; anything else (a result object) is success.
    return status if isinstance(status, int) and not isinstance(status, bool) else 0


if __name__ == "__main__":
    sys.exit(main())
