"""The ``gsj`` command: parses flags and calls the library, nothing else.

Each subcommand lives in its own module (``gsj.commands.COMMANDS``: ``gsj.cli.<module>``, and
``gsj.demo``, the one layer above the CLI) defining ``add_arguments(parser)`` and
``run(args) -> int``. Only the chosen subcommand's module is
imported, so ``gsj world`` does not pay for importing JAX.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from gsj.commands import COMMANDS
from gsj.errors import GsjError, failure_message


def _available():
    return {n: v for n, v in COMMANDS.items() if importlib.util.find_spec(v[0]) is not None}


def _split_config_overrides(argv: list[str]) -> tuple[list[str], dict[str, str]]:
    """Pulls ``--config.a.b=v`` / ``--config.a.b v`` out of argv."""
    rest, overrides = [], {}
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg.startswith("--config."):
            key, eq, value = arg[len("--config."):].partition("=")
            if not eq:
                if i + 1 >= len(argv):
                    raise GsjError(f"{arg}: missing value (write {arg}=VALUE)")
                value = argv[i + 1]
                i += 1
            overrides[key] = value
        else:
            rest.append(arg)
        i += 1
    return rest, overrides


def _parse_absl_flags():
    # grain worker processes need absl flags parsed in the entry point.
    try:
        from absl import flags
    except ImportError:
        return
    if not flags.FLAGS.is_parsed():
        flags.FLAGS(["gsj"], known_only=True)


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors (a bad flag value) raised as one GsjError line, not usage + exit."""

    def error(self, message):
        raise GsjError(f"{message} (see {self.prog} --help)")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    available = _available()
    parser = _Parser(
        prog="gsj", description="grasp supervision in JAX: overconfidence supervisor and rectangle detector")
    from gsj import __version__

    parser.add_argument("--version", action="version", version=f"gsj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = argv[0] if argv and argv[0] in available else None
    for name, (module_name, help_text) in available.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    args = None
    try:
        rest, overrides = _split_config_overrides(argv)
        args = parser.parse_args(rest)
        if args.command is None:
            parser.print_help()
            return 2
        args.config_overrides = overrides
        if overrides and not any(a.dest == "config" for a in sub.choices[args.command]._actions):
            raise GsjError(f"'gsj {args.command}' takes no --config.* overrides")
        _parse_absl_flags()
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"gsj {chosen or ''}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # the one error boundary: expected failures -> one line, exit 2
        message = failure_message(e, _outputs(args))
        if message is None:
            raise  # a bug: keep the traceback
        line = " ".join(f"gsj {chosen or ''}: error: {message}".split())
        print(line, file=sys.stderr)
        return 2


def _outputs(args) -> tuple[str, ...]:
    """The output paths a command was given (named when an OSError carries no path)."""
    if args is None:
        return ()
    return tuple(f"{flag} {getattr(args, dest)}" for dest, flag in
                 (("out", "--out"), ("workdir", "--workdir"), ("plot", "--plot"))
                 if getattr(args, dest, None))


if __name__ == "__main__":
    sys.exit(main())
