"""Tactile sensing shared by all tasks: pad grids, MuJoCo ``touch_grid`` sensors, read-out, packing.

MuJoCo reports at most a handful of contact points per convex pair, so a single box pad yields a
force map with four bright taxels at best. Splitting the pad's collision box into a grid of small
boxes gives one candidate contact per cell, which is what turns ``touch_grid`` into a dense map
(paper, section 5.1).

Channel convention of every m3l tactile map: (shear x, shear y, normal), i.e. the plugin's raw
(normal, tangent x, tangent y) reordered as [1, 2, 0], then ``symlog``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

TOUCH_GRID_PLUGIN = "mujoco.sensor.touch_grid"
RAW_TO_M3L_CHANNELS = (1, 2, 0)  # (normal, tx, ty) -> (tx, ty, normal)


def symlog(x: np.ndarray) -> np.ndarray:
    """sign(x) * log(1 + |x|): compresses the contact forces' heavy tail, keeps the sign of shear."""
    return np.sign(x) * np.log1p(np.abs(x))


def pad_cell_centers(width: float, height: float, resolution: int) -> np.ndarray:
    """Centres (x, z) of a ``resolution`` x ``resolution`` tiling of a width x height face.

    The face spans x in [-width/2, width/2] and z in [0, height] (the fingertip's base at z=0).
    Row-major: row i along z, column j along x.
    """
    hx, hz = width / (2 * resolution), height / (2 * resolution)
    xs = -width / 2 + hx + 2 * hx * np.arange(resolution)
    zs = hz + 2 * hz * np.arange(resolution)
    zz, xx = np.meshgrid(zs, xs, indexing="ij")
    return np.stack([xx.ravel(), zz.ravel()], axis=1)


def add_pad_grid(
    body: mujoco.MjsBody,
    *,
    name: str,
    width: float,
    height: float,
    thickness: float,
    resolution: int,
    y: float = 0.0,
    z0: float = 0.0,
    friction: float = 0.9,
    solimp: Sequence[float] = (0.98, 0.99, 0.001, 0.5, 2.0),
    solref: Sequence[float] = (0.004, 1.0),
    priority: int = 1,
    group: int = 3,
    contype: int = 1,
    conaffinity: int = 1,
) -> list[mujoco.MjsGeom]:
    """Tile a pad face (x across, z along the finger, y = normal) with massless collision boxes.

    The boxes live in a hidden geom group: drawing thousands of them dominated the release's
    frame time, and a single visual box shows the same thing.
    """
    if resolution < 1:
        raise ValueError(f"pad resolution must be a positive integer, got {resolution}")
    half = [width / (2 * resolution), thickness / 2, height / (2 * resolution)]
    geoms = []
    for k, (x, z) in enumerate(pad_cell_centers(width, height, resolution)):
        geoms.append(
            body.add_geom(
                name=f"{name}_{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=half,
                pos=[x, y, z0 + z],
                mass=0.0,
                friction=[friction, 0.005, 0.0001],
                solimp=list(solimp),
                solref=list(solref),
                priority=priority,
                group=group,
                contype=contype,
                conaffinity=conaffinity,
                rgba=[0.3, 0.3, 0.3, 1.0],
            )
        )
    return geoms


def add_touch_grid(
    spec: mujoco.MjSpec,
    *,
    site: str,
    name: str,
    size: tuple[int, int] = (32, 32),
    fov: tuple[float, float] = (14.0, 23.0),
    gamma: float = 0.0,
    nchannel: int = 3,
) -> mujoco.MjsSensor:
    """Attach a ``touch_grid`` sensor to ``site``: it bins the contacts of the site's body by angle.

    Each sensor gets an explicit plugin instance: MjSpec's implicit per-sensor plugin config is
    unreliable in MuJoCo 3.3 (crashes on assignment), the named-instance route is not.
    """
    spec.activate_plugin(TOUCH_GRID_PLUGIN)
    instance = spec.add_plugin(name=f"{name}_plugin", plugin_name=TOUCH_GRID_PLUGIN, active=True)
    instance.config = {
        "size": f"{size[0]} {size[1]}",
        "fov": f"{fov[0]} {fov[1]}",
        "gamma": f"{gamma}",
        "nchannel": f"{nchannel}",
    }
    sensor = spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_PLUGIN,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=site,
    )
    sensor.plugin.name = instance.name
    sensor.plugin.active = True
    return sensor


class TouchGridReader:
    """Reads several ``touch_grid`` sensors into one (3 * S, H, W) float32 map in one gather.

    The gather index is computed once per model, so a step costs one fancy-index and a symlog.
    """

    def __init__(self, model: mujoco.MjModel, sensor_names: Sequence[str], apply_symlog: bool = True):
        blocks = []
        self.shape: tuple[int, int] | None = None
        for sensor_name in sensor_names:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, sensor_name)
            if sid < 0:
                raise KeyError(f"model has no sensor named {sensor_name!r}")
            adr, dim = int(model.sensor_adr[sid]), int(model.sensor_dim[sid])
            side = round(np.sqrt(dim / 3))
            if 3 * side * side != dim:
                raise ValueError(f"sensor {sensor_name!r} is not a square 3-channel touch_grid")
            if self.shape not in (None, (side, side)):
                raise ValueError("all sensors read together must share one grid size")
            self.shape = (side, side)
            raw = adr + np.arange(dim).reshape(3, side, side)  # raw layout: channel-major
            blocks.append(raw[list(RAW_TO_M3L_CHANNELS)])
        self.index = np.concatenate(blocks, axis=0)
        self.apply_symlog = apply_symlog

    def read(self, data: mujoco.MjData) -> np.ndarray:
        maps = data.sensordata[self.index].astype(np.float32)
        return symlog(maps) if self.apply_symlog else maps


def pack_maps(
    maps: Mapping[str, np.ndarray],
    layout: Mapping[str, tuple[int, int]],
    canvas: tuple[int, int] = (32, 32),
) -> np.ndarray:
    """Place small (C, h, w) maps at (row, col) offsets of a zero (C, *canvas) map.

    Used by the hand, whose 17 tiny 3x3 maps are laid out on one 32x32 canvas so that the same
    tactile CNN and patching as the other tasks apply.
    """
    missing = set(layout) - set(maps)
    if missing:
        raise KeyError(f"no tactile data for {sorted(missing)}")
    channels = next(iter(maps.values())).shape[0]
    out = np.zeros((channels, *canvas), dtype=np.float32)
    for key, (row, col) in layout.items():
        block = maps[key]
        h, w = block.shape[1:]
        if row < 0 or col < 0 or row + h > canvas[0] or col + w > canvas[1]:
            raise ValueError(f"map {key!r} at ({row}, {col}) does not fit a {canvas} canvas")
        out[:, row : row + h, col : col + w] = block
    return out
