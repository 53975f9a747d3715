"""Config -> component parameters by field name (:func:`params_from`), one rule for
every component.

Apart from the loader: the components (core controllers, simulated plants) call it on
a section they were handed, long after loading.
"""

from __future__ import annotations

import dataclasses

import msgspec


def params_from(section: msgspec.Struct, cls, **changes):
    """``cls`` (a component's parameter dataclass or NamedTuple) from the fields of the
    same names in a config section: the config names its keys as the components name
    their parameters, so the mapping is by name, not a hand-kept list. ``changes``
    give what the section does not have (or override). A required parameter neither
    in the section nor in ``changes`` is an error; one with a default (a physical
    constant such as gravity) keeps it."""
    if dataclasses.is_dataclass(cls):
        names = [f.name for f in dataclasses.fields(cls)]
        required = {
            f.name for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        }
    else:
        names = list(cls._fields)
        required = set(names) - set(cls._field_defaults)
    values = {**{k: v for k, v in msgspec.structs.asdict(section).items() if k in names}, **changes}
    missing = sorted(required - set(values))
    if missing:
        raise TypeError(f"{cls.__name__}: no config value for {', '.join(missing)}")
    return cls(**values)
