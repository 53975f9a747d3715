"""The building blocks of every config section: the strict frozen struct base and the
constrained scalar types (units in the key names, ranges in these types).

Apart from the sections so that each section module imports one small vocabulary and
no section module imports another's; msgspec checks these types and reports the key
path, the sections' ``__post_init__`` do the cross-field checks.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

# Pure helper (no pymavlink): the MAVLink URL grammar.
from gcs.adapters.links.url import parse_mavlink_url

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Prob = Annotated[float, msgspec.Meta(ge=0, le=1)]
Vec2 = Annotated[tuple[float, float], msgspec.Meta()]
Vec3 = Annotated[tuple[float, float, float], msgspec.Meta()]
PosVec3 = tuple[Pos, Pos, Pos]
NonNegVec3 = tuple[NonNeg, NonNeg, NonNeg]
Name = Annotated[str, msgspec.Meta(pattern=r"^[a-z][a-z0-9_]{0,31}$")]
MavlinkUrl = Annotated[str, msgspec.Meta(pattern=r"^(udp|udpout|udpin|tcp|serial):.+$")]
"""A MAVLink endpoint's scheme; the rest of the grammar is checked by
:func:`check_mavlink_url` (one grammar for every vehicle link)."""


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


def check_mavlink_url(key: str, url: str) -> None:
    """Raise ``ValueError("`key`: reason")`` when ``url`` is not a MAVLink URL of
    :func:`gcs.adapters.links.url.parse_mavlink_url`'s grammar (the loader turns the
    leading `key` into the error's key)."""
    try:
        parse_mavlink_url(url)
    except ValueError as exc:
        raise ValueError(f"`{key}`: {exc}") from None
