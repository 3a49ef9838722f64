"""Typed, frozen configs with named presets; every stage writes its resolved
config next to its outputs (`write_resolved`).

A stage config is a frozen dataclass deriving from `Config`; its presets are a
dict name -> instance. `resolve(presets, name, **overrides)` gives the config a
run uses, refusing unknown keys with a clear message.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Mapping, TypeVar

from gsmap.errors import InputError

C = TypeVar("C", bound="Config")


@dataclasses.dataclass(frozen=True)
class Config:
    """Base of every stage config."""

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(dataclasses.asdict(self))

    def replace(self: C, **overrides: Any) -> C:
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise InputError(
                f"unknown {type(self).__name__} option(s): {', '.join(unknown)}",
                hint=f"valid: {', '.join(sorted(names))}",
            )
        return dataclasses.replace(self, **overrides)

    @classmethod
    def from_dict(cls: type[C], d: Mapping[str, Any]) -> C:
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise InputError(f"unknown {cls.__name__} option(s): {', '.join(unknown)}")
        kw = {}
        for k, v in d.items():
            default = getattr(cls(), k) if _has_defaults(cls) else None
            kw[k] = tuple(v) if isinstance(default, tuple) and isinstance(v, list) else v
        return cls(**kw)


def _has_defaults(cls: type) -> bool:
    return all(
        f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        for f in dataclasses.fields(cls)
    )


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x


def resolve(presets: Mapping[str, C], name: str, **overrides: Any) -> C:
    """Preset `name` with `overrides` (None values are ignored, so CLI options
    that were not given leave the preset's value)."""
    if name not in presets:
        raise InputError(f"unknown preset '{name}'", hint=f"choose one of: {', '.join(presets)}")
    return presets[name].replace(**{k: v for k, v in overrides.items() if v is not None})


def load_config_file(cls: type[C], path: str | Path) -> C:
    """A JSON config file (as `write_resolved` writes, or a user's)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read config: {e}", path) from None
    if not isinstance(d, dict):
        raise InputError("config must be a JSON object", path)
    d.pop("preset", None)
    return cls.from_dict(d)


def write_resolved(cfg: Config, out_dir: str | Path, name: str = "config.json", preset: str | None = None) -> Path:
    """Write the resolved config next to a stage's outputs."""
    from gsmap.io.atomic import atomic_write_json

    d = cfg.to_dict()
    if preset is not None:
        d = {"preset": preset, **d}
    return atomic_write_json(Path(out_dir) / name, d)
