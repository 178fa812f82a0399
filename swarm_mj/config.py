"""Typed, frozen configs: unknown keys raise, and every config turns into a plain dict."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

C = TypeVar("C")


def build_config(cls: type[C], overrides: dict[str, Any], what: str) -> C:
    """``cls(**overrides)``, with one clear error naming any unknown key and the valid ones."""
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise TypeError(
            f"unknown {what} key(s) {', '.join(map(repr, unknown))}; valid keys: "
            f"{', '.join(sorted(valid))}"
        )
    return cls(**overrides)


def config_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a dataclass config (tuples become lists)."""
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()
    }
