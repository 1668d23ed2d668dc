"""Argument helpers shared by the subcommands (parsing only)."""

from __future__ import annotations

import argparse

from gsj import configlib


def add_config_argument(parser: argparse.ArgumentParser, default: str) -> None:
    """``--config FILE.py[:preset]``; ``--config.a.b=v`` overrides are collected by main."""
    parser.add_argument(
        "--config", default=default,
        help=f"config file and preset (default {default}); override single values with --config.KEY=VALUE")


def config_from_args(args: argparse.Namespace):
    """The locked ConfigDict of ``args.config`` with ``args.config_overrides`` applied."""
    cfg = configlib.load_config(args.config)
    return configlib.apply_overrides(cfg, getattr(args, "config_overrides", {}), source=args.config)


def _int_at_least(minimum: int, wording: str):
    """An argparse type accepting integers >= ``minimum``; ``wording`` names the range in errors."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {wording}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {wording}, got {value}")
        return value
    return parse


#: argparse type: an integer >= 1 (a batch size, a count).
positive_int = _int_at_least(1, "a positive integer")
#: argparse type: an integer >= 0 (0 meaning "all" or "none" where the flag says so).
nonnegative_int = _int_at_least(0, "an integer >= 0")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (a scale, a length)."""
    import math
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def workdir_inputs(workdir, flag: str = "--workdir") -> list[tuple[str, object]]:
    """What a command reads of a training workdir, as gsj.atomic.check_io_paths inputs: its
    config.json and checkpoints/ (outputs may go elsewhere in it, not onto these)."""
    from pathlib import Path
    if workdir is None:
        return []
    return [(flag, Path(workdir) / "config.json"), (flag, Path(workdir) / "checkpoints")]


def config_file(spec) -> str | None:
    """The file part of a ``--config FILE.py[:preset]`` value (None for None)."""
    if spec is None:
        return None
    return str(spec).split(":", 1)[0]
