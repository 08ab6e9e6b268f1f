"""The registry of phantom styles: style -> :class:`PhantomStyle` (its CAD builder and its
built-in phantoms).

:data:`PHANTOM_STYLES` is the one place a phantom is added. A new style of body (a new
``PhantomGeometry.style``) is one entry with the function that builds its printable parts; a
new built-in phantom is one name in its style's ``builtins``.
:func:`uscal.phantoms.builtin.builtin_phantom`, :data:`uscal.phantoms.builtin.BUILTIN_NAMES`,
:func:`uscal.phantoms.cad.build_solids` and the ``--phantom`` values of the commands read it.

Builders are named ``"module:function"`` (or given as the callable) and imported when used:
importing this module imports neither the geometry code nor cadquery, and calibration never
imports cadquery.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from uscal._errors import InputError

if TYPE_CHECKING:
    from uscal.phantoms.geometry import PhantomGeometry

__all__ = [
    "PHANTOM_STYLES",
    "PhantomStyle",
    "builtin_factory",
    "builtin_names",
    "parts_builder",
    "phantom_style",
]


@dataclass(frozen=True, slots=True)
class PhantomStyle:
    """One style of phantom body.

    Attributes
    ----------
    parts : str or callable
        ``parts(geometry, diameter_mm, labels) -> dict[str, cadquery solid]``: the printable
        parts in the Phantom frame (mm), wire holes of ``diameter_mm``, column/row labels
        engraved when ``labels``; ``"module:function"`` is imported on first use (cadquery
        with it).
    builtins : mapping of str to (str or callable)
        The built-in phantoms of this style: name -> ``factory() -> PhantomGeometry``.
    description : str
        What the body is, in a few words.
    """

    parts: str | Callable[..., dict[str, Any]]
    builtins: Mapping[str, str | Callable[[], PhantomGeometry]]
    description: str


PHANTOM_STYLES: dict[str, PhantomStyle] = {
    "frame": PhantomStyle(
        "uscal.phantoms.cad:frame_parts",
        {"fcal-2.0": "uscal.phantoms.builtin:fcal20"},
        "one printed frame: two walls of wire holes, side walls and a base (fCal 2.0, specs)",
    ),
    "fcal-3.1": PhantomStyle(
        "uscal.phantoms.cad:fcal31_parts",
        {"fcal-3.1": "uscal.phantoms.builtin:fcal31"},
        "the published fCal 3.1 model: two wire plates and six end blocks",
    ),
}
"""Every phantom style; built-in names are listed in registry order."""


def _load(target: str | Callable[..., Any]) -> Callable[..., Any]:
    if callable(target):
        return target
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def builtin_names() -> tuple[str, ...]:
    """The names of the built-in phantoms, over every style, in registry order."""
    return tuple(name for style in PHANTOM_STYLES.values() for name in style.builtins)


def builtin_factory(name: str) -> Callable[[], PhantomGeometry]:
    """The function that builds the built-in phantom ``name``.

    Raises
    ------
    InputError
        Unknown name (the message lists the built-in names).
    """
    for style in PHANTOM_STYLES.values():
        if name in style.builtins:
            return _load(style.builtins[name])
    raise InputError(
        f"unknown built-in phantom {name!r}; choose one of {', '.join(builtin_names())}"
    )


def phantom_style(style: str) -> PhantomStyle:
    """The registry entry of ``style``.

    Raises
    ------
    InputError
        Unknown style (the message lists the registered ones).
    """
    try:
        return PHANTOM_STYLES[style]
    except KeyError:
        raise InputError(
            f"unknown phantom style {style!r}; choose one of {', '.join(PHANTOM_STYLES)}"
        ) from None


def parts_builder(style: str) -> Callable[..., dict[str, Any]]:
    """``parts(geometry, diameter_mm, labels)`` of ``style`` (imports its module, cadquery)."""
    return _load(phantom_style(style).parts)
