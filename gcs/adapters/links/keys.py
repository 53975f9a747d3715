"""MAVLink 2 signing keys from config: 64 hex digits inline, or a key file (pure: no
pymavlink), so that :mod:`gcs.config` can reject a bad key before anything starts."""

from __future__ import annotations

import pathlib

KEY_LEN = 32
"""A MAVLink 2 signing secret key is 32 bytes."""


def key_from_hex(text: str) -> bytes:
    """32 bytes from 64 hex digits (surrounding whitespace allowed); ValueError otherwise."""
    s = text.strip()
    if len(s) != 2 * KEY_LEN:
        raise ValueError(f"expected {2 * KEY_LEN} hex digits, got {len(s)} characters")
    try:
        return bytes.fromhex(s)
    except ValueError:
        raise ValueError(f"expected {2 * KEY_LEN} hex digits, got non-hex characters") from None


def resolve_key_path(path: str | pathlib.Path, base_dir: str | pathlib.Path | None = None) -> pathlib.Path:
    """A key file's path: ``~`` expanded; a relative path is taken relative to
    ``base_dir``, or to the current working directory when that is None."""
    p = pathlib.Path(path).expanduser()
    if not p.is_absolute():
        p = pathlib.Path(base_dir if base_dir is not None else pathlib.Path.cwd()) / p
    return p


def read_key_file(path: str | pathlib.Path) -> bytes:
    """The key in a file holding exactly 32 raw bytes, or 64 hex digits (a trailing
    newline is fine). Raises ValueError with a one-line reason naming the file."""
    p = pathlib.Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read signing key file {str(p)!r}: {exc.strerror or exc}") from None
    if len(data) == KEY_LEN:
        return data
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        text = None
    try:
        if text is None:
            raise ValueError("not text")
        return key_from_hex(text)
    except ValueError as reason:
        raise ValueError(
            f"signing key file {str(p)!r}: neither {KEY_LEN} raw bytes nor {2 * KEY_LEN} hex digits ({reason})"
        ) from None


def signing_key(key_hex: str, key_file: str, base_dir: str | pathlib.Path | None = None) -> bytes | None:
    """The configured key: from ``key_hex``, or from ``key_file`` (see
    :func:`resolve_key_path`); None when both are empty. Both set is a ValueError."""
    if key_hex and key_file:
        raise ValueError("signing_key_hex and signing_key_file are mutually exclusive: set one")
    if key_hex:
        return key_from_hex(key_hex)
    if key_file:
        return read_key_file(resolve_key_path(key_file, base_dir))
    return None
