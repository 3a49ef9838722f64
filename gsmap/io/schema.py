"""JSON Schema validation of manifests (schemas/ is the package `gsmap_schemas`)."""
from __future__ import annotations

import functools
import json
from importlib.resources import files
from pathlib import Path
from typing import Any

from gsmap.errors import InputError


@functools.lru_cache(maxsize=None)
def load_schema(name: str) -> dict:
    """`load_schema("map")` -> the parsed schemas/map.schema.json."""
    fname = name if name.endswith(".json") else f"{name}.schema.json"
    return json.loads(files("gsmap_schemas").joinpath(fname).read_text(encoding="utf-8"))


@functools.lru_cache(maxsize=None)
def _validator(name: str):
    import jsonschema

    schema = load_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema, format_checker=cls.FORMAT_CHECKER)


def _json_path(parts) -> str:
    out = "$"
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def validate(obj: Any, schema_name: str, path_for_messages: str | Path | None = None) -> None:
    """Raise InputError naming the JSON path of the first (most specific) error."""
    import jsonschema

    errors = list(_validator(schema_name).iter_errors(obj))
    if not errors:
        return
    err = jsonschema.exceptions.best_match(errors)
    msg = err.message
    if len(msg) > 200:
        msg = msg[:197] + "..."
    raise InputError(f"does not match the {schema_name} schema at {_json_path(err.absolute_path)}: {msg}", path_for_messages)


def check_schema_version(obj: Any, supported: int, path_for_messages: str | Path | None = None,
                         key: str = "schema_version") -> int:
    """The manifest's schema version, refused if missing, not an int, or newer than `supported`."""
    if not isinstance(obj, dict):
        raise InputError(f"manifest must be a JSON object, got {type(obj).__name__}", path_for_messages)
    v = obj.get(key)
    if v is None:
        raise InputError(f"manifest has no {key}", path_for_messages)
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise InputError(f"{key} must be a positive integer, got {v!r}", path_for_messages)
    if v > supported:
        raise InputError(f"{key} {v} is newer than this gsmap supports ({supported})", path_for_messages,
                         hint="upgrade gsmap to read this file")
    return v
