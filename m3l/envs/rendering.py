"""Camera frames without the ``touch_grid`` plugin's own drawing.

``mujoco.Renderer.update_scene`` calls every plugin's visualiser before it adds the model's geoms,
and ``touch_grid`` draws one small box per taxel into every scene it sees: with two 32x32 pads
that is 1,556 of the scene's 1,575 geoms. The boxes sit inside the pads, so no camera pixel shows
them (``tests/test_rendering.py``: insertion and door frames are bit-identical; the hand loses
the 0-2 pixels per frame where a fingertip box poked through the skin), but llvmpipe still
rasterises all of them, and at 32x32 pads they are most of a frame's cost
(``benchmarks/env_throughput.py`` times both renderers in one run; README, Benchmarks;
docs/pitfalls.md#plugin-drawings-in-scenes).
Rebuilding the geom list with ``mjv_addGeoms`` alone keeps the camera and lights that
``update_scene`` set up and leaves the plugins out.
"""

from __future__ import annotations

import mujoco


class CameraRenderer(mujoco.Renderer):
    """A ``mujoco.Renderer`` whose scenes hold the model's geoms only, never plugin drawings."""

    _no_perturbation = mujoco.MjvPerturb()

    def update_scene(
        self,
        data: mujoco.MjData,
        camera: int | str | mujoco.MjvCamera = -1,
        scene_option: mujoco.MjvOption | None = None,
    ) -> None:
        super().update_scene(data, camera=camera, scene_option=scene_option)
        self.scene.ngeom = 0
        mujoco.mjv_addGeoms(
            self.model, data, scene_option or self._scene_option, self._no_perturbation,
            mujoco.mjtCatBit.mjCAT_ALL.value, self.scene,
        )
