"""Reading a config: the TOML file, ``extends`` and overrides merged in, strict
conversion into :class:`~gcs.config.root.Config`, and a failure turned into a
:class:`ConfigError` naming the file, the key and the reason; and the way back
(``config_to_dict``, ``save_config``).

Apart from the schemas: every command (``tandem check``, ``tandem sweep``, ...) loads
through here, and msgspec's error text is parsed into file/key/reason in one place.
"""

from __future__ import annotations

import copy
import pathlib
import re
import tomllib
from collections.abc import Mapping
from typing import Any

import msgspec

from gcs.config.root import Config

DEFAULT_CONFIG_PATH = pathlib.Path(__file__).resolve().parent.parent.parent / "config" / "default.toml"


class ConfigError(Exception):
    """A configuration file that cannot be used: names the file, the key and the reason."""

    def __init__(self, path: str | pathlib.Path, key: str, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        super().__init__(f"{self.path}: {key or '<file>'}: {reason}")


_PATH_RE = re.compile(r"^(?P<reason>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _split_validation_error(message: str) -> tuple[str, str]:
    m = _PATH_RE.match(message)
    assert m is not None
    reason = m.group("reason")
    key = (m.group("path") or "").lstrip(".")
    # msgspec names the struct, not the field, for unknown/missing fields: add the name.
    field = re.search(r"(?:unknown|missing required) field `([^`]+)`", reason)
    if field:
        key = f"{key}.{field.group(1)}" if key else field.group(1)
    # A cross-field check that blames one element says so first: "waypoints_m[3] ...".
    elem = re.match(r"([a-z_][a-z0-9_]*\[\d+\]) ", reason)
    if elem:
        key = f"{key}.{elem.group(1)}" if key else elem.group(1)
    # A check of one field of the struct names it first: "`mavlink`: reason".
    own = re.match(r"`([a-z_][a-z0-9_.]*)`: (.*)$", reason, re.S)
    if own:
        key, reason = (f"{key}.{own.group(1)}" if key else own.group(1)), own.group(2)
    return key, reason


def _merge(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _extend(base: Any, derived: Any) -> Any:
    if isinstance(base, dict) and isinstance(derived, dict):
        return {**base, **{k: _extend(base[k], v) if k in base else v for k, v in derived.items()}}
    if (isinstance(base, list) and isinstance(derived, list) and derived
            and all(isinstance(d, dict) for d in base + derived)):
        return [_extend(base[i], d) if i < len(base) else d for i, d in enumerate(derived)]
    return derived


def _read_toml(p: pathlib.Path) -> dict[str, Any]:
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(p, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(p, "", f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "", f"invalid TOML: {exc}") from None


def load_config(
    path: str | pathlib.Path | None = None, *, overrides: Mapping[str, Any] | None = None
) -> Config:
    """Load and validate a config file; ``overrides`` (nested dict) is merged in first.

    A top-level ``extends = "default.toml"`` (relative to the file) takes every key from
    that file first, so a scenario file (config/aggressive.toml) holds only what differs
    and stays complete as keys are added. Tables merge key by key, an array of tables
    element by element (its n-th ``[[team.followers]]`` over the base's n-th; its length
    wins), other arrays (waypoints) replace. Raises :class:`ConfigError` naming the file, the key
    and the reason.
    """
    p = pathlib.Path(path) if path is not None else DEFAULT_CONFIG_PATH
    raw = _read_toml(p)
    base = raw.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or not base:
            raise ConfigError(p, "extends", "must be the name of a config file, relative to this one")
        base_raw = _read_toml(p.parent / base)
        if "extends" in base_raw:
            raise ConfigError(p.parent / base, "extends", "a base config cannot itself extend another")
        raw = _extend(base_raw, raw)
    if overrides:
        raw = _merge(raw, overrides)
    return config_from_dict(raw, source=p)


def config_from_dict(raw: Mapping[str, Any], *, source: str | pathlib.Path = "<dict>") -> Config:
    try:
        return msgspec.convert(raw, Config, strict=True)
    except msgspec.ValidationError as exc:
        key, reason = _split_validation_error(str(exc))
        raise ConfigError(source, key, reason) from None


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """Plain nested dict of a config (for run folders and overrides)."""
    return msgspec.to_builtins(cfg)


def save_config(cfg: Config, path: str | pathlib.Path) -> pathlib.Path:
    """Write a config as TOML that :func:`load_config` reads back to an equal config."""
    p = pathlib.Path(path)
    p.write_bytes(msgspec.toml.encode(config_to_dict(cfg)))
    return p
