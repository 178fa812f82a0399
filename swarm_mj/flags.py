"""The one way from a typed config to command-line flags, for every command.

A frozen dataclass config documents each field with a string under it; ``add_config_flags``
turns every field into a flag of the same name (``num_envs`` -> ``--num-envs``) whose help
is that string, and ``given_fields`` returns the fields the user actually gave. Flags the
user did not give stay absent (``argparse.SUPPRESS``), so a command can tell "given" from
"default": ``--resume`` refuses a changed field, ``--preset`` fills the rest.

Why not tyro, which builds CLIs from the same docstrings: it cannot tell a given flag from a
default one, which both of those need.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from functools import cache
from typing import Any


def _resolved(tp: Any) -> Any:
    """Annotations are strings under ``from __future__ import annotations``."""
    return eval(tp, vars(typing), {}) if isinstance(tp, str) else tp


def is_optional(tp: Any) -> bool:
    tp = _resolved(tp)
    return isinstance(tp, types.UnionType) and type(None) in typing.get_args(tp)


def base_type(tp: Any) -> Any:
    """``int`` of ``int | None``; ``tuple[int, ...]`` stays as it is."""
    tp = _resolved(tp)
    if isinstance(tp, types.UnionType):
        (tp,) = [t for t in typing.get_args(tp) if t is not type(None)]
    return tp


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Field name -> the docstring written under it in the class body."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    class_def = tree.body[0]
    assert isinstance(class_def, ast.ClassDef), f"{cls} is not a class"
    body = class_def.body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def parse_bool(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _scalar(kind: type, text: str):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def value_parser(tp: Any):
    """The argparse ``type=`` of a field annotation: scalars, optionals (``none``) and
    ``tuple[int, ...]`` as comma-separated values."""
    kind, optional = base_type(tp), is_optional(tp)
    element = None
    if typing.get_origin(kind) is tuple:
        element = typing.get_args(kind)[0]

    def parse(text: str):
        if optional and text.lower() in ("none", "null", ""):
            return None
        if element is not None:
            try:
                return tuple(element(part) for part in text.split(",") if part.strip())
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"expected comma-separated {element.__name__} values, got {text!r}"
                ) from None
        if kind is bool:
            return parse_bool(text)
        return _scalar(kind, text)

    parse.__name__ = getattr(kind, "__name__", "value")
    return parse


def flag_name(field: str) -> str:
    return "--" + field.replace("_", "-")


def add_config_flags(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    title: str | None = None,
    aliases: Mapping[str, Iterable[str]] | None = None,
    choices: Mapping[str, Iterable[str]] | None = None,
    metavars: Mapping[str, str] | None = None,
    skip: Iterable[str] = (),
) -> None:
    """One flag per field of the dataclass ``cls``, named after the field, with its docstring
    (and default) as help; ``aliases`` adds other names for a flag (e.g. ``--latent`` for
    ``latent_dim``). Booleans get ``--x`` / ``--no-x``."""
    docs = field_docs(cls)
    defaults = cls()
    aliases, choices, metavars = aliases or {}, choices or {}, metavars or {}
    group = parser.add_argument_group(title or f"config ({cls.__name__} fields)")
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind = base_type(f.type)
        names = [flag_name(f.name), *aliases.get(f.name, ())]
        help_text = f"{docs.get(f.name, '')} (default: {getattr(defaults, f.name)})"
        help_text = help_text.replace("%", "%%")
        common: dict[str, Any] = dict(dest=f.name, default=argparse.SUPPRESS, help=help_text)
        if kind is bool:
            group.add_argument(*names, action=argparse.BooleanOptionalAction, **common)
            continue
        options = tuple(choices[f.name]) if f.name in choices else None
        metavar = metavars.get(f.name)
        if metavar is None:
            metavar = "{" + ",".join(options) + "}" if options else _metavar(kind)
        group.add_argument(
            *names, type=value_parser(f.type), choices=options, metavar=metavar, **common
        )


def _metavar(kind: Any) -> str:
    if typing.get_origin(kind) is tuple:
        return f"{typing.get_args(kind)[0].__name__.upper()},..."
    return kind.__name__.upper()


def given_fields(namespace: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of ``cls`` given on the command line."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in vars(namespace).items() if k in names}


def add_engine_flags(parser: argparse.ArgumentParser, *, run_default: bool = False) -> None:
    """``--backend`` and ``--device`` of a command that builds envs, named and documented as
    ``EnvConfig``'s fields (docs/warp.md). Defaults ``c`` and ``cpu``; with ``run_default``
    None, for a command that rebuilds a run's env and keeps its engine unless told."""
    from swarm_mj.env import BACKENDS, EnvConfig  # env imports the library; flags does not

    docs = {k: v.replace("``", "") for k, v in field_docs(EnvConfig).items()}
    after = " (default: the run's own)" if run_default else ""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default=None if run_default else "c",
        help=f"{docs['backend']}{after or ' (default: c)'}",
    )
    parser.add_argument(
        "--device",
        default=None if run_default else "cpu",
        metavar="{cpu,cuda,cuda:N}",
        help=f"{docs['device']}{after or ' (default: cpu)'}",
    )
