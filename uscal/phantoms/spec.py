"""Custom N-wire phantoms from a small JSON or YAML spec.

A spec describes an fCal-like box-frame phantom: a front wall whose inner face
is y = ``front_y_mm`` and a back wall whose inner face is y = ``back_y_mm``,
both ``thickness_mm`` thick, the same hole grids on both walls (columns along
+x, rows along -z; front holes upper case, back holes lower case), the wiring
and the landmarks. Example (the seed thesis's five-row fCal 2.0 layout with two
N-wires per row would simply list more patterns)::

    {
      "name": "my-phantom",
      "walls": {"front_y_mm": 0, "back_y_mm": 40, "thickness_mm": 10},
      "grids": [{"columns": "ABCDEFGHIJKLM", "rows": [1, 2, 3, 4, 5],
                 "origin_mm": [0, 20], "pitch_mm": 5}],
      "wiring": [["7:G1_g1", "8:L1_h1", "9:M1_m1"],
                 ["4:G3_g3", "5:H3_l3", "6:M3_m3"]],
      "landmarks": {"#1": [104.3, 5, 20]},
      "body": {"x_mm": [-35, 105], "z_mm": [-5, 30], "end_block_mm": 15},
      "description": {"Name": "my-phantom", "Type": "Double-N"}
    }

``origin_mm`` is (x, z) of the grid's first column and first row;
``pitch_mm`` sets both pitches (or give ``column_pitch_mm`` and
``row_pitch_mm``). ``body`` is optional: by default the body reaches
:data:`DEFAULT_X_MARGIN_MM` beyond the outermost holes in x (end blocks
:data:`DEFAULT_END_BLOCK_MM` thick) and 5 mm below / 10 mm above them in z.
``landmarks`` may be a mapping name -> [x, y, z] or a list of
``{"name": ..., "position_mm": [x, y, z]}``. Unknown keys are refused.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import ConfigError, PhantomGeometryError
from uscal._readers import read_json, read_yaml, shown
from uscal.phantoms.geometry import FrameBody, HoleGrid, LandmarkSpec, PhantomGeometry, Wall

__all__ = ["phantom_from_spec", "read_phantom_spec"]

DEFAULT_X_MARGIN_MM = 20.0
DEFAULT_END_BLOCK_MM = 15.0
DEFAULT_Z_BELOW_MM = 5.0
DEFAULT_Z_ABOVE_MM = 10.0

_TOP_KEYS = {"name", "walls", "grids", "wiring", "landmarks", "body", "description"}
_WALL_KEYS = {"front_y_mm", "back_y_mm", "thickness_mm"}
_GRID_KEYS = {"columns", "rows", "origin_mm", "pitch_mm", "column_pitch_mm", "row_pitch_mm"}
_BODY_KEYS = {"x_mm", "z_mm", "end_block_mm"}


def _check_keys(
    mapping: Any, allowed: set[str], where: str, required: set[str] = frozenset()
) -> None:
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where} must be a mapping, got {type(mapping).__name__}")
    unknown = sorted(set(mapping) - allowed)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(map(str, unknown))}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    missing = sorted(required - set(mapping))
    if missing:
        raise ConfigError(f"{where}: missing key(s) {', '.join(missing)}")


MAX_SPEC_MM = 1e4
"""Largest coordinate or length of a phantom spec (10 m: far beyond any printable phantom)."""


def _number(value: Any, where: str) -> float:
    """A finite length or coordinate in mm, within +-:data:`MAX_SPEC_MM`."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise ConfigError(f"{where} must be a number, got {shown(value)}")
    if abs(value) > MAX_SPEC_MM:
        raise ConfigError(f"{where} = {value:.3g} mm is beyond +-{MAX_SPEC_MM:g} mm")
    return float(value)


def _numbers(value: Any, count: int, where: str) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) != count:
        raise ConfigError(f"{where} must be a list of {count} numbers, got {shown(value)}")
    return [_number(v, where) for v in value]


def phantom_from_spec(spec: Mapping[str, Any]) -> PhantomGeometry:
    """Build and check a :class:`PhantomGeometry` from a spec mapping (see the module docstring).

    Raises
    ------
    ConfigError
        Missing or unknown keys, values of the wrong type.
    PhantomGeometryError
        The geometry breaks a rule (unknown hole, side wires not parallel, a
        wire outside the body, ...); the message names the wire.
    """
    _check_keys(spec, _TOP_KEYS, "spec", {"grids", "wiring"})
    name = str(spec.get("name", "custom"))
    front_y, back_y, thickness = _walls(spec.get("walls", {}))
    grids = _grids(spec["grids"], front_y, back_y)
    front, back = (
        Wall.create(
            name=wall,
            normal=(0.0, sign, 0.0),
            thickness_mm=thickness,
            column_axis=(1.0, 0.0, 0.0),
            row_axis=(0.0, 0.0, -1.0),
            grids=grids[wall],
        )
        for wall, sign in (("front", -1.0), ("back", 1.0))
    )
    patterns = _patterns(spec["wiring"])
    landmarks = _landmarks(spec.get("landmarks", {}))
    holes = np.array([p for w in (front, back) for p in w.holes().values()])
    body = _body(spec.get("body", {}), holes, (front_y, back_y), thickness)
    description = spec.get("description", {"Name": name})
    if not isinstance(description, Mapping):
        raise ConfigError("description must be a mapping of <Description> attributes")
    return PhantomGeometry.create(
        name=name,
        front=front,
        back=back,
        patterns=patterns,
        landmarks=landmarks,
        body=body,
        description={str(k): str(v) for k, v in description.items()},
    )


def _walls(walls: Any) -> tuple[float, float, float]:
    """``front_y_mm``, ``back_y_mm`` and ``thickness_mm`` of the spec's walls."""
    _check_keys(walls, _WALL_KEYS, "walls")
    front_y = _number(walls.get("front_y_mm", 0.0), "walls.front_y_mm")
    back_y = _number(walls.get("back_y_mm", 40.0), "walls.back_y_mm")
    thickness = _number(walls.get("thickness_mm", 10.0), "walls.thickness_mm")
    if back_y <= front_y:
        raise ConfigError(
            f"walls: back_y_mm ({back_y:g}) must be larger than front_y_mm ({front_y:g})"
        )
    return front_y, back_y, thickness


def _grids(grid_specs: Any, front_y: float, back_y: float) -> dict[str, list[HoleGrid]]:
    """The hole grids of each wall (every grid is drilled through both walls)."""
    if not isinstance(grid_specs, list) or not grid_specs:
        raise ConfigError("grids must be a non-empty list")
    grids: dict[str, list[HoleGrid]] = {"front": [], "back": []}
    for index, g in enumerate(grid_specs, start=1):
        where = f"grids[{index}]"
        _check_keys(g, _GRID_KEYS, where, {"columns", "rows", "origin_mm"})
        if "pitch_mm" in g:
            column_pitch = row_pitch = _number(g["pitch_mm"], f"{where}.pitch_mm")
        else:
            if "column_pitch_mm" not in g or "row_pitch_mm" not in g:
                raise ConfigError(
                    f"{where}: give pitch_mm or both column_pitch_mm and row_pitch_mm"
                )
            column_pitch = _number(g["column_pitch_mm"], f"{where}.column_pitch_mm")
            row_pitch = _number(g["row_pitch_mm"], f"{where}.row_pitch_mm")
        if not isinstance(g["columns"], str):
            raise ConfigError(f"{where}.columns must be a string of letters such as 'ABCDEFG'")
        rows = g["rows"]
        if not isinstance(rows, list) or not all(
            isinstance(r, int) and not isinstance(r, bool) for r in rows
        ):
            raise ConfigError(f"{where}.rows must be a list of integers, got {shown(rows)}")
        x0, z0 = _numbers(g["origin_mm"], 2, f"{where}.origin_mm")
        for wall, y in (("front", front_y), ("back", back_y)):
            try:
                grids[wall].append(
                    HoleGrid.create(
                        columns=g["columns"],
                        rows=rows,
                        origin_mm=(x0, y, z0),
                        column_pitch_mm=column_pitch,
                        row_pitch_mm=row_pitch,
                    )
                )
            except PhantomGeometryError as exc:
                raise PhantomGeometryError(f"{where}: {exc}") from None
    return grids


def _patterns(wiring: Any) -> list[tuple[str, ...]]:
    """The N patterns: [side, diagonal, side] wire names each."""
    if not isinstance(wiring, list) or not wiring:
        raise ConfigError("wiring must be a non-empty list of [side, diagonal, side] wire names")
    patterns = []
    for index, pattern in enumerate(wiring, start=1):
        if not isinstance(pattern, list | tuple) or not all(isinstance(n, str) for n in pattern):
            raise ConfigError(f"wiring[{index}] must be a list of 3 wire names such as 'G1_g1'")
        patterns.append(tuple(pattern))
    return patterns


def _body(
    body_spec: Any, holes: NDArray[np.float64], walls_y: tuple[float, float], thickness: float
) -> FrameBody:
    """The frame around the walls: given extents, or the holes' plus default margins."""
    front_y, back_y = walls_y
    _check_keys(body_spec, _BODY_KEYS, "body")
    end_block = _number(body_spec.get("end_block_mm", DEFAULT_END_BLOCK_MM), "body.end_block_mm")
    if "x_mm" in body_spec:
        x_lo, x_hi = _numbers(body_spec["x_mm"], 2, "body.x_mm")
    else:
        x_lo = float(holes[:, 0].min()) - DEFAULT_X_MARGIN_MM
        x_hi = float(holes[:, 0].max()) + DEFAULT_X_MARGIN_MM
    if "z_mm" in body_spec:
        z_lo, z_hi = _numbers(body_spec["z_mm"], 2, "body.z_mm")
    else:
        z_lo = float(holes[:, 2].min()) - DEFAULT_Z_BELOW_MM
        z_hi = float(holes[:, 2].max()) + DEFAULT_Z_ABOVE_MM
    if not (end_block > 0 and x_hi - x_lo > 2 * end_block and z_hi > z_lo):
        raise ConfigError(
            f"body: x_mm {x_lo:g}..{x_hi:g} must be longer than two end blocks of "
            f"{end_block:g} mm, and z_mm increasing"
        )
    return FrameBody.create(
        outer_min_mm=(x_lo, front_y - thickness, z_lo),
        outer_max_mm=(x_hi, back_y + thickness, z_hi),
        cavity_min_mm=(x_lo + end_block, front_y, z_lo),
        cavity_max_mm=(x_hi - end_block, back_y, z_hi),
    )


def _landmarks(value: Any) -> tuple[LandmarkSpec, ...]:
    items: list[tuple[str, Any]]
    if isinstance(value, Mapping):
        items = [(str(k), v) for k, v in value.items()]
    elif isinstance(value, list):
        items = []
        for index, entry in enumerate(value, start=1):
            _check_keys(
                entry, {"name", "position_mm"}, f"landmarks[{index}]", {"name", "position_mm"}
            )
            items.append((str(entry["name"]), entry["position_mm"]))
    else:
        raise ConfigError("landmarks must be a mapping name -> [x, y, z] or a list")
    out = []
    for name, position in items:
        point = np.array(_numbers(position, 3, f"landmark {name}"), dtype=np.float64)
        point.flags.writeable = False
        out.append(LandmarkSpec(name, point))
    return tuple(out)


def read_phantom_spec(path: str | os.PathLike[str]) -> PhantomGeometry:
    """Read a JSON (``.json``) or YAML (``.yaml``/``.yml``) phantom spec and build the phantom.

    Raises
    ------
    ConfigError, PhantomGeometryError
        Unreadable or hostile file (:func:`uscal._readers.read_json`,
        :func:`uscal._readers.read_yaml`), bad spec or bad geometry; the message
        starts with the file name and names the wire, hole or key at fault.
    """
    path = Path(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        data = read_yaml(path, error=ConfigError)
    else:
        data = read_json(path, error=ConfigError)
    try:
        return phantom_from_spec(data)
    except PhantomGeometryError as exc:
        raise PhantomGeometryError(f"{path}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
