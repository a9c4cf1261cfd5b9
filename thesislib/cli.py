"""``python -m thesislib <command>``: the command line for full-scale runs (STYLE.md §17).

Configs are frozen dataclasses filled from a yaml file and ``key=value`` overrides,
later ones winning: ``python -m thesislib <command> --config run.yaml lr=1e-4 seed=3``.
Values are read as YAML (``5`` is an int, ``true`` a bool, ``[0.9, 0.99]`` a list,
``null`` is ``None``) and then checked against the field's annotation.

A command is one :class:`Command` entry in :data:`COMMANDS`: a name, a help line, the
function that runs it and, optionally, one that adds its arguments. Chapters add theirs
there (``train``, ``ablation --out results/...``); a ``train`` command waits for the
dataset/task registry it needs to turn ``task=segmentation`` into data and a loss.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, TypeVar

import yaml

__all__ = ["COMMANDS", "Command", "ConfigError", "add_config_arguments", "main", "parse_overrides"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override that does not fit the config class."""


def _coerce(name: str, value: Any, hint: Any) -> Any:
    """``value`` converted to the annotation ``hint`` where that is lossless, else an error."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return _coerce(name, value, option)
            except ConfigError:
                continue
    elif origin in (tuple, list) and isinstance(value, (list, tuple)):
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{name}={value!r}: expected {len(args)} values")
            return tuple(_coerce(name, v, a) for v, a in zip(value, args))
        return origin(_coerce(name, v, args[0]) if args else v for v in value)
    elif hint is Any:
        return value
    elif hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # PyYAML reads "1e-4" (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
    elif isinstance(hint, type) and isinstance(value, hint):
        return value
    raise ConfigError(f"{name}={value!r}: expected {getattr(hint, '__name__', hint)}")


def parse_overrides(config_cls: type[T], yaml_path: str | Path | None = None,
                    overrides: Iterable[str] = ()) -> T:
    """Build ``config_cls`` from its defaults, a yaml file, then ``key=value`` strings.

    Args:
        config_cls: A dataclass (e.g. ``TrainConfig`` or a model's config).
        yaml_path: A yaml mapping of field names to values, or ``None``.
        overrides: ``"key=value"`` strings; the value is parsed with ``yaml.safe_load``.

    Returns:
        The config instance (its own ``__post_init__`` checks still apply).

    Raises:
        ConfigError: An unknown key (the message lists the valid ones), a malformed
            override, or a value of the wrong type.
    """
    hints = typing.get_type_hints(config_cls)
    valid = [f.name for f in dataclasses.fields(config_cls)]
    values: dict[str, Any] = {}
    if yaml_path is not None:
        loaded = yaml.safe_load(Path(yaml_path).read_text()) or {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{yaml_path}: expected a mapping of key: value, got {type(loaded).__name__}")
        values.update(loaded)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not of the form key=value")
        values[key.strip()] = yaml.safe_load(text)
    unknown = [k for k in values if k not in valid]
    if unknown:
        raise ConfigError(f"unknown {config_cls.__name__} key(s) {', '.join(map(str, unknown))}; "
                          f"valid keys: {', '.join(valid)}")
    try:
        return config_cls(**{k: _coerce(k, v, hints[k]) for k, v in values.items()})
    except ValueError as error:  # the config's own validation
        raise ConfigError(str(error)) from error


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--config file.yaml key=value ...`` arguments every config-driven command takes."""
    parser.add_argument("--config", type=Path, default=None, help="yaml file of config values")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")


@dataclass(frozen=True)
class Command:
    """One subcommand: ``run(args)`` returns the exit status."""

    name: str
    help: str
    run: Callable[[argparse.Namespace], int]
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None


def _info_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _info(args: argparse.Namespace) -> int:
    import thesislib
    from thesislib import models
    from thesislib.utils import environment_info

    info = {"thesislib": thesislib.__version__, **environment_info(), "models": models.available()}
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    for key, value in info.items():
        if key == "models":
            value = ", ".join(value) or "none registered yet"
        print(f"{key:>14}: {value}")
    return 0


from thesislib.tasks import depth_cli  # noqa: E402  (imports add_config_arguments from here)
from thesislib.tasks import segmentation_cli  # noqa: E402
from thesislib.tasks import detection_cli  # noqa: E402
from thesislib.tasks import tracking_cli  # noqa: E402
from thesislib.tasks import distance_cli  # noqa: E402

COMMANDS: list[Command] = [
    Command("info", "versions, machine and registered models", _info, _info_arguments),
    Command("depth", "chapter 3 depth: train | eval | ablation", lambda a: depth_cli.main(a),
            lambda p: depth_cli.add_arguments(p)),
    Command("segment", "chapter 1 segmentation: train | eval | ablation", lambda a: segmentation_cli.main(a),
            lambda p: segmentation_cli.add_arguments(p)),
    Command("detect", "chapter 2 vehicle detection: train | eval | ablation", lambda a: detection_cli.main(a),
            lambda p: detection_cli.add_arguments(p)),
    Command("track", "chapter 2 multi-vehicle tracking: run | eval", lambda a: tracking_cli.main(a),
            lambda p: tracking_cli.add_arguments(p)),
    Command("distance", "chapter 4 vehicle distance: train | eval | ablation", lambda a: distance_cli.main(a),
            lambda p: distance_cli.add_arguments(p)),
]


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser with one subparser per entry of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(prog="python -m thesislib", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="command")
    for command in COMMANDS:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        if command.add_arguments is not None:
            command.add_arguments(sub)
        sub.set_defaults(run=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m thesislib``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except ConfigError as error:
        parser.error(str(error))  # exits with status 2 and the usage line
    return 2


if __name__ == "__main__":
    sys.exit(main())
