"""Command-line flags made from a settings dataclass: names, types, defaults and help in one place.

A settings class declares each field with :func:`setting` (a default and a help text). Then
:func:`add_flags` gives the parser one ``--field-name`` per field, typed from the field's
annotation (an enum becomes a choice; a bool a ``--name/--no-name`` pair), and a nested
settings dataclass its fields under a prefix (``--force-threshold-n``). :func:`given_flags`
reads back only what the command line gave, as the nested mapping the dataclass takes, so a
JSON file's values can sit under it and defaults stay the dataclass's own.
"""

import argparse
import dataclasses
import enum
import os
import types
import typing
from collections.abc import Iterator
from typing import Any, TypeVar

T = TypeVar("T")


def setting(
    default: Any,
    help: str,
    *,
    flag: bool = True,
    env: str | None = None,
    aliases: tuple[str, ...] = (),
) -> Any:
    """A dataclass field with a default and the help text of its flag (``flag=False``: none).

    ``env`` names an environment variable that stands in for the flag when it is not given;
    ``aliases`` are further option strings for the same flag (an older name).
    """
    metadata = {"help": help, "flag": flag, "env": env, "aliases": aliases}
    return dataclasses.field(default=default, metadata=metadata)


def _flag_name(prefix: str, name: str) -> str:
    return "--" + f"{prefix}{name}".replace("_", "-")


def _dest(prefix: str, name: str) -> str:
    return f"{prefix}{name}".replace("-", "_")


def _plain_type(annotation: Any) -> Any:
    """The annotation without ``| None``."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        members = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(members) == 1:
            return members[0]
    return annotation


def _flag_fields(
    settings: type, prefix: str = "", path: tuple[str, ...] = ()
) -> Iterator[tuple[dataclasses.Field[Any], Any, str, tuple[str, ...]]]:
    """(field, its type, its flag prefix, the nested fields it sits under) for every flag."""
    hints = typing.get_type_hints(settings)
    for field in dataclasses.fields(settings):
        if not field.metadata.get("flag", True):
            continue
        kind = _plain_type(hints[field.name])
        if dataclasses.is_dataclass(kind):
            nested_prefix = f"{prefix}{field.name}_"
            yield from _flag_fields(kind, nested_prefix, (*path, field.name))  # type: ignore[arg-type]
        else:
            yield field, kind, prefix, path


def add_flags(parser: "argparse._ActionsContainer", settings: type, prefix: str = "") -> None:
    """One flag per field of the dataclass ``settings`` (nested dataclasses under a prefix)."""
    for field, kind, field_prefix, _path in _flag_fields(settings, prefix):
        name = _flag_name(field_prefix, field.name)
        if name in parser._option_string_actions:
            continue  # another settings class shares it (one arm's address for two sources)
        default = field.default
        help_text = field.metadata.get("help", "")
        if field.metadata.get("env"):
            help_text += f" ({field.metadata['env']})"
        if default is not dataclasses.MISSING:
            help_text = f"{help_text} (default {default})" if help_text else f"default {default}"
        options: dict[str, Any] = {"dest": _dest(field_prefix, field.name), "default": None}
        if kind is bool:
            options["action"] = argparse.BooleanOptionalAction
        elif isinstance(kind, type) and issubclass(kind, enum.Enum):
            options["choices"] = [str(member.value) for member in kind]
        elif kind in (int, float, str):
            options["type"] = kind
            options["metavar"] = {int: "N", float: "X", str: "TEXT"}[kind]
        else:
            raise TypeError(f"{settings.__name__}.{field.name}: no flag for type {kind!r}")
        aliases = field.metadata.get("aliases", ())
        parser.add_argument(name, *aliases, help=help_text, **options)


def given_flags(args: argparse.Namespace, settings: type, prefix: str = "") -> dict[str, Any]:
    """The fields the command line set, nested as the dataclass takes them."""
    given: dict[str, Any] = {}
    for field, kind, field_prefix, path in _flag_fields(settings, prefix):
        value = getattr(args, _dest(field_prefix, field.name), None)
        env = field.metadata.get("env")
        if value is None and env and env in os.environ:
            value = _from_text(kind, os.environ[env], env)
        if value is None:
            continue
        place = given
        for part in path:
            place = place.setdefault(part, {})
        place[field.name] = value
    return given


def _from_text(kind: Any, text: str, where: str) -> Any:
    if kind is bool:
        if text.lower() not in ("1", "0", "true", "false", "yes", "no"):
            raise ValueError(f"{where}={text!r} is not a yes or no")
        return text.lower() in ("1", "true", "yes")
    try:
        return kind(text)
    except ValueError as error:
        raise ValueError(f"{where}={text!r}: {error}") from None


def build(settings: type[T], args: argparse.Namespace, prefix: str = "") -> T:
    """The settings the command line (and the environment) ask for; they check themselves."""
    return settings(**given_flags(args, settings, prefix))


def field_names(settings: type) -> set[str]:
    return {field.name for field in dataclasses.fields(settings)}
