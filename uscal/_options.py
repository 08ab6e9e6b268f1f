"""Options objects: one frozen dataclass per workflow, with keyword overrides.

A workflow function takes its data plus one frozen ``...Options`` dataclass that
documents every option once (the CLI builds it from its flags). For the API's
convenience the same function also accepts the options' fields as keywords:
``simulate_nwire_geometry(phantom, n_frames=20)`` is
``simulate_nwire_geometry(phantom, NWireSimulationOptions(n_frames=20))``. An
unknown name raises ``TypeError`` as any Python call does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def with_fields(options: T | None, cls: type[T], fields: Mapping[str, Any]) -> T:
    """``options`` (default ``cls()``) with the given fields replaced.

    Raises
    ------
    TypeError
        ``options`` is not a ``cls``, or a name in ``fields`` is not one of its fields.
    """
    if options is None:
        return cls(**fields)
    if not isinstance(options, cls):
        raise TypeError(f"options must be a {cls.__name__}, got {type(options).__name__}")
    return dataclasses.replace(options, **fields) if fields else options  # type: ignore[type-var]


__all__ = ["with_fields"]
