"""The scenario simulator behind `atr simulate`.

Pure layers (no ROS): `scenario` (YAML schema and validation), `scene` (object placement),
`ground` and `noise` (procedural textures, runways), `trajectory`, `raster` and `render`
(z-buffer renderer), `sensor`, `frames` (`Simulator`: poses, images and ground truth per frame).
On top: `simulator.simulate` writes the bag, `cli` is `atr simulate`, `preview` writes PNGs.

`atr_ros.sim.load_scenario(path)` and `atr_ros.sim.simulate(scenario, out_path, seed)` are
the library entry points; they load on first use, so importing this package stays cheap.
"""
from __future__ import annotations

__all__ = ["load_scenario", "simulate"]


def __getattr__(name):
    if name == "load_scenario":
        from atr_ros.sim.scenario import load_scenario
        return load_scenario
    if name == "simulate":
        from atr_ros.sim.simulator import simulate
        return simulate
    raise AttributeError(f"module 'atr_ros.sim' has no attribute {name!r}")
