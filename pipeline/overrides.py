"""Command-line config overrides: ``key.sub=value`` pairs.

Values are parsed as YAML (``yaml.safe_load``), so ``lr=1e-4`` is a float, ``flag=true`` a
bool, ``ids=[-1,0,1]`` a list, ``name=null`` None and ``tag=abc`` a string. To force a string
that looks like something else, quote it: ``tag='"123"'``. An empty value (``key=``) is None.

The nested dict is then applied onto a config dict (deep merge) and validated by the
pydantic model, which names a wrong key or value by its path.
"""

from __future__ import annotations

import copy
import re
from typing import Any, Iterable, Mapping

import yaml

# YAML 1.1 (PyYAML) reads "1e-4" as a string; read plain scientific notation as a float.
_SCI = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*(\.[A-Za-z_0-9][A-Za-z0-9_\-]*)*$")


class OverrideError(ValueError):
    """A malformed override; the message names the key (or the whole item)."""


def parse_value(text: str, key: str = "") -> Any:
    if text.strip() == "":
        return None
    if _SCI.match(text.strip()):
        return float(text)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise OverrideError(f"override {key!r}: cannot parse value {text!r}: {err}") from err


def parse_overrides(items: Iterable[str] | None) -> dict[str, Any]:
    """``["a.b=1", "c=x"]`` -> ``{"a": {"b": 1}, "c": "x"}``. Later items win."""
    result: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise OverrideError(f"override {item!r} is not key=value (e.g. method.optim.lr_peak=1e-4)")
        key, _, raw = item.partition("=")
        key = key.strip()
        if not _KEY.match(key):
            raise OverrideError(f"override {item!r}: bad key {key!r} (expected a.b.c)")
        value = parse_value(raw, key)
        parts = key.split(".")
        node = result
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                prefix = ".".join(parts[: i + 1])
                raise OverrideError(f"override {key!r}: {prefix!r} was already set to a value")
            node = child
        if isinstance(node.get(parts[-1]), dict) and not isinstance(value, dict):
            raise OverrideError(f"override {key!r}: conflicts with earlier overrides of {key}.*")
        node[parts[-1]] = value
    return result


def _merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)
    return base


def apply_overrides(
    config: Mapping[str, Any], overrides: Iterable[str] | Mapping[str, Any] | None
) -> dict[str, Any]:
    """A deep copy of ``config`` with the overrides merged in (a list of ``key=value``
    strings, or an already nested dict). Unknown keys are kept: the pydantic model that
    validates the result rejects them with the field's path."""
    if overrides is None:
        return copy.deepcopy(dict(config))
    if not isinstance(overrides, Mapping):
        overrides = parse_overrides(list(overrides))
    return _merge(copy.deepcopy(dict(config)), overrides)
