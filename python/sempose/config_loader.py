"""The one typed config loader: YAML / JSON mappings -> nested dataclasses, with strict keys.

Every config of the package (:class:`sempose.train.config.TrainConfig`,
:class:`sempose.model.config.ModelConfig`) is a tree of dataclasses read by :func:`build`, so a
value is accepted or refused by the same rules wherever it is written (a YAML file, a model
override, ``--set key=value``):

- an unknown key is a :class:`~sempose.errors.ConfigError` naming its dotted path and the keys
  valid there;
- ``X | Y | None``: ``null`` is ``None``; any other value is tried against every member in turn
  and the first that accepts it wins;
- ``float``: numbers, and strings that parse as one (YAML 1.1 reads ``1e-3``, without a dot, as a
  string); ``int``: integers and integral floats (``3.0``); ``bool``: only ``true``/``false``;
  ``str``: strings, and numbers written as strings; ``list[T]``: lists (or tuples) of ``T``;
  ``dict``: mappings; a dataclass: a mapping of its fields, ``null`` meaning its defaults;
- errors read ``config key 'a.b' must be <what>, got <value>``.

:func:`apply_overrides` applies ``key.sub=value`` strings (values parsed as YAML), and
:func:`read_yaml` reads a file into a mapping (the line of a YAML syntax error in the message).
"""

from __future__ import annotations

import copy
import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from sempose.errors import ConfigError


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    if typing.get_origin(tp) is not None:  # list[int], dict[str, Any]: the parameters too
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` converted to the annotated type ``tp`` (see the module docstring), or a
    :class:`ConfigError` naming ``key``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(f"config key '{key}' must not be null")
        errors = []
        members = [a for a in args if a is not type(None)]
        for a in members:
            try:
                return coerce(value, a, key)
            except ConfigError as exc:
                errors.append(str(exc))
        if len(errors) == 1:
            raise ConfigError(errors[0])
        names = " or ".join(_type_name(a) for a in args)
        raise ConfigError(f"config key '{key}' must be {names}, got {value!r}")
    if dataclasses.is_dataclass(tp):
        if isinstance(tp, type) and isinstance(value, tp):
            return value
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key '{key}' must be a mapping, got {value!r}")
        return build(tp, value, key)
    if origin is list:
        (item_tp,) = typing.get_args(tp) or (Any,)
        if isinstance(value, tuple):
            value = list(value)
        if not isinstance(value, list):
            raise ConfigError(f"config key '{key}' must be a list, got {value!r}")
        return [coerce(v, item_tp, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key '{key}' must be a mapping, got {value!r}")
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config key '{key}' must be true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"config key '{key}' must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key '{key}' must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            if isinstance(value, int | float) and not isinstance(value, bool):
                return str(value)
            raise ConfigError(f"config key '{key}' must be a string, got {value!r}")
        return value
    raise ConfigError(f"config key '{key}': unsupported type {_type_name(tp)}")


def build(cls: Any, data: Mapping[str, Any], prefix: str = "") -> Any:
    """The dataclass ``cls`` built from ``data`` (keys under the dotted ``prefix``); fields
    missing from ``data`` keep their defaults."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in names:
            raise ConfigError(f"unknown config key '{key}' (valid keys here: {', '.join(sorted(names))})")
        kwargs[k] = coerce(v, hints[k], key)
    return cls(**kwargs)


def deep_update(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``over`` merged in (mappings merged key by key, the rest replaced)."""
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_update(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_value(text: str) -> Any:
    """``--set`` values are YAML scalars/lists: ``1e-3``, ``true``, ``null``, ``[480, 640]``."""
    try:
        return yaml.safe_load(text) if text != "" else ""
    except yaml.YAMLError:
        return text


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Applies ``key.sub=value`` strings to a nested dict (in place, also returned).

    Keys are checked later by :func:`build`; a path through a non-mapping is an error. List
    items are addressed by index: ``data.train.0.ratio=0.3``."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got '{item}'")
        key, _, text = item.partition("=")
        key = key.strip()
        if not key:
            raise ConfigError(f"--set expects key=value, got '{item}'")
        parts = key.split(".")
        node: Any = data
        for i, p in enumerate(parts[:-1]):
            where = ".".join(parts[: i + 1])
            if isinstance(node, list):
                if not p.isdigit() or int(p) >= len(node):
                    raise ConfigError(f"--set {key}: '{where}' is not a valid list index")
                node = node[int(p)]
            elif isinstance(node, dict):
                if node.get(p) is None:
                    node[p] = {}
                node = node[p]
            else:
                raise ConfigError(f"--set {key}: '{'.'.join(parts[:i])}' is not a mapping")
        last = parts[-1]
        value = parse_value(text)
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(f"--set {key}: '{last}' is not a valid list index")
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ConfigError(f"--set {key}: parent is not a mapping")
    return data


#: Largest config file read (bytes): configs are a few kB.
MAX_CONFIG_BYTES = 1 << 20


def read_config_file(path: str | Path, what: str = "a config") -> dict[str, Any]:
    """:func:`read_yaml` of a file: a missing, too large or binary (not UTF-8) file raises
    :class:`ConfigError` naming it."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    if p.stat().st_size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: {p.stat().st_size} bytes, too large for {what} (at most {MAX_CONFIG_BYTES})")
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{p} line {line}: not a YAML text file (invalid UTF-8 at byte {exc.start})"
        ) from None
    return read_yaml(text, p, what)


def read_yaml(text: str, where: str | Path, what: str = "a config") -> dict[str, Any]:
    """The top-level mapping of the YAML ``text`` read from ``where`` (empty: ``{}``); a
    :class:`ConfigError` names ``where`` and, for a syntax error, the line."""
    try:
        loaded = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{where}{line}: invalid YAML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{where}: invalid YAML: nested too deeply") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"{where}: {what} must be a YAML mapping")
    return loaded


__all__ = [
    "apply_overrides",
    "build",
    "coerce",
    "deep_update",
    "parse_value",
    "read_config_file",
    "read_yaml",
]
