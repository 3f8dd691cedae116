"""The arm preview in the 3D view: the Panda (viser's ViserUrdf of the same URDF PyBullet
simulates), the scene's objects as meshes, the table and the bin, moved to each ``ArmFrame``.

Joints are mapped by URDF name: the frame carries PyBullet's joint positions by name and
``ViserUrdf`` wants one value per actuated joint (7 arm joints and ``panda_finger_joint1``,
the second finger mimics it), in its own order.
"""
from __future__ import annotations

import os
from functools import lru_cache

import numpy as np
import viser
from viser.extras import ViserUrdf

from sim.arm import ArmFrame, ArmRun
from sim.panda import PANDA_DIR, panda_urdf

ROOT = "/robot"
FAILURE_COLOR = (230, 40, 40)
TABLE_COLOR = (140, 115, 90)  # the simulated table's colour (sim.world.reset_world)


@lru_cache(maxsize=4)
def load_panda(stroke_m: float):
    """The Panda as a yourdfpy URDF with its meshes (pybullet_data names them
    ``package://meshes/...``, which yourdfpy cannot resolve by itself)."""
    import yourdfpy

    def resolve(fname: str) -> str:
        rel = fname.removeprefix("package://")
        return rel if os.path.isabs(rel) else os.path.join(PANDA_DIR, rel)

    return yourdfpy.URDF.load(str(panda_urdf(stroke_m)), filename_handler=resolve,
                              build_scene_graph=True, load_meshes=True)


class RobotView:
    """Scene nodes of one arm run in one tab (``scene`` is a client's or the server's)."""

    def __init__(self, target: viser.ClientHandle | viser.ViserServer, run: ArmRun) -> None:
        self.scene = target.scene
        base = self.scene.add_frame(f"{ROOT}/base", show_axes=False, position=run.base)
        self._nodes: list[viser.SceneNodeHandle] = [base]
        urdf = load_panda(run.panda.stroke_m)
        self.urdf = ViserUrdf(target, urdf, root_node_name=f"{ROOT}/base/panda")
        self.joint_names = self.urdf.get_actuated_joint_names()
        # the table under the objects: the demo shows what they rest on and what falls off
        centre, half = run.table_part()
        self._nodes.append(self.scene.add_box(
            f"{ROOT}/table", color=TABLE_COLOR, dimensions=tuple(2 * half),
            position=tuple(centre)))
        for k, (centre, half) in enumerate(run.bin_parts()):
            self._nodes.append(self.scene.add_box(
                f"{ROOT}/bin/{k}", color=(80, 90, 105), dimensions=tuple(2 * half),
                position=tuple(centre)))
        self.objects: dict[int, viser.MeshHandle] = {}
        self.colors: dict[int, tuple[int, int, int]] = {}
        for obj in run.world.objects:
            color = tuple(int(255 * c) for c in obj.color[:3])
            self.colors[obj.id] = color
            self.objects[obj.id] = self.scene.add_mesh_simple(
                f"{ROOT}/objects/{obj.id}", np.asarray(obj.mesh.vertices, np.float32),
                np.asarray(obj.mesh.faces, np.uint32), color=color, flat_shading=True)

    def joint_vector(self, joints: dict[str, float]) -> np.ndarray:
        return np.array([joints.get(name, 0.0) for name in self.joint_names])

    def show(self, frame: ArmFrame) -> None:
        """Move the arm and the objects to ``frame`` (call inside ``atomic()``)."""
        self.urdf.update_cfg(self.joint_vector(frame.joints))
        for object_id, (position, quat_xyzw) in frame.poses.items():
            node = self.objects.get(object_id)
            if node is not None:
                x, y, z, w = quat_xyzw
                node.position = position
                node.wxyz = (w, x, y, z)

    def highlight(self, object_ids, on: bool = True) -> None:
        """Colour objects a pick went wrong with (knocked over, fallen, unreachable)."""
        for i in object_ids:
            node = self.objects.get(i)
            if node is not None:
                node.color = FAILURE_COLOR if on else self.colors[i]

    def clear_highlights(self) -> None:
        self.highlight(list(self.objects), on=False)

    def remove(self) -> None:
        # Removing the base frame removes the URDF's nodes under it (ViserUrdf.remove would
        # remove each of them a second time and warn).
        for node in [*self._nodes, *self.objects.values()]:
            node.remove()
        self._nodes.clear()
        self.objects.clear()
