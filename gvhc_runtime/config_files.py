"""Config files: YAML read with its position on a syntax error, validated by a pydantic model with every
problem named by file and key. The robot and policy configs, the CAN bridge's and the log's metadata use
these."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from gvhc.runtime.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def format_validation_error(path: Path | str, err: ValidationError) -> str:
    """One line per problem: ``file: key.path: message``."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "<root>"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{path}: {loc}: {msg}")
    return "; ".join(lines)


def load_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    try:
        data = yaml.load(path.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # C: ~10x faster
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" (line {where.line + 1}, column {where.column + 1})" if where is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{at}: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_mapping(path: Path) -> dict:
    """A config file as a mapping: JSON for ``.json`` (YAML 1.1 would read ``1e-05`` as text), else YAML."""
    if path.suffix.lower() != ".json":
        return load_yaml(path)
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}): {e.msg}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected an object at the top level, got {type(data).__name__}")
    return data


def validated(data: dict, model: type[M], path: Path) -> M:
    """``data`` (read from ``path``) validated by ``model``; every problem named by file and key. The result
    remembers its file in ``source``."""
    try:
        cfg = model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(path, e)) from None
    return cfg.model_copy(update={"source": path})


def load_validated(path: Path, model: type[M]) -> M:
    """A YAML file validated by ``model`` (:func:`validated`)."""
    return validated(load_yaml(path), model, path)
