"""The arm executor: a Panda clears a scene's objects in a given order, step by step.

For each object: take the candidate top-down grasps (a passed-in one first, then the planner's)
and choose the first the arm reaches without the open hand cutting into anything and whose
*rehearsal* — descend, close, lift and carry, simulated from a saved state that is restored
afterwards — holds the target alone; go up, over, and straight down with the gripper open;
close (a target both fingers touch is held by a friction-capped constraint); lift above the
pile; carry to the bin beside the table; lower it in and release. Then judge the pick: was
the target lifted alone, did it land in the bin, and how far did every other object on the
table move (more than 2 cm or 10° is a disturbance; toppled; fallen off the table).

``ArmRun.frames()`` is a generator of ``ArmFrame`` (joint angles by URDF name, object poses,
the phase, and on the last frame of a pick its ``PickOutcome``), so a viewer can mirror the
run while it is computed. Headless (the caller's ``p.DIRECT`` client) and deterministic: the
same world, order and grasps give the same frames.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from .grasp_poses import GraspPose
from .panda import FINGER_FRICTION, GRASP_LINK, LONG_STROKE_M, Panda, Reach
from .probes import fell_off_table
from .scene_world import SceneWorld
from .world import TABLE_HALF_EXTENTS, TIME_STEP

DISTURB_M = 0.02  # the safe-sequence thresholds (issue 10 / GSAGED Table VI): 2 cm or 10°
DISTURB_DEG = 10.0
TOPPLE_DEG = 45.0
LIFTED_M = 0.05  # the target counts as lifted when it rose this much with a finger on it
RELEASE_SPEED = 0.1  # m/s per finger while opening
BIN_HEAP_Z = 0.1  # an object whose centre is lower than this over the bin is in it
RELEASE_GAP_M = 0.04  # the fingers open this much wider than the object to let it go
RIDE_ALONG_M = 0.03  # another object that rose this much was lifted with the target
SETTLE_CHECK_STEPS = 8  # how often a move checks whether the joints arrived
LIFT_MIN_M = 0.12  # the target is lifted at least this much before it travels
CLEARANCE_M = 0.05  # a carried object's bottom passes this high over the pile
MAX_CANDIDATES = 60  # candidate grasps looked at per pick
BIN_WALL_M = 0.01  # half the thickness of the bin's walls
DROP_MARGIN_M = 0.02  # an object let go off the bin's centre keeps this far from the walls
DROP_TIE_M = 0.02  # heaps lower by less than this are as good as the centre's


@dataclass(frozen=True)
class ArmConfig:
    stroke_m: float = LONG_STROKE_M  # finger travel (see sim.panda)
    base_offset: tuple[float, float] = (-0.45, 0.0)  # robot base from the objects' centre (x, y)
    bin_offset: tuple[float, float] = (-0.15, 0.55)  # bin centre from the objects' centre
    bin_half: tuple[float, float] = (0.18, 0.16)  # room for a book or a plate at any yaw
    bin_floor_z: float = -0.25
    floor_z: float = -0.27  # the room's floor: what falls off the table stops here
    carry_z: float = 0.3  # height of the grasp target while travelling
    approach_m: float = 0.10  # the last part of the descent is slow
    speed_m_s: float = 0.8
    slow_speed_m_s: float = 0.25
    close_s: float = 0.8  # longest close; it ends when the fingers stop
    release_s: float = 0.35
    release_gap_m: float = 0.03  # the held object is lowered to this above the bin floor
    settle_s: float = 0.4  # after a pick, before the others are judged
    joint_speed_share: float = 0.6  # a transfer's mean joint speed, as a share of each joint's
    # URDF velocity limit (the smooth profile peaks at 1.5× the mean: 90 % of the limit)
    grasp_checks: int = 10  # candidate grasps checked by a simulated trial per pick (0: none)
    grasp_retries: int = 2  # other grasps tried when the fingers close without holding it
    ik_every: int = 6  # physics steps per IK update along a straight line
    frame_every: int = 4  # physics steps per yielded frame (60 per simulated second: a viewer
    # still gets ≥ 20 a second when the simulation runs slower than real time)


@dataclass(frozen=True)
class PickOutcome:
    object_id: int
    category: str
    status: str  # removed | dropped | missed | unreachable | no grasp
    grasp: GraspPose | None
    lifted: bool = False
    lifted_alone: bool = False
    in_bin: bool = False
    disturbed: tuple[int, ...] = ()  # other objects moved beyond 2 cm / 10°
    toppled: tuple[int, ...] = ()
    fallen_off: tuple[int, ...] = ()
    max_displacement_m: float = 0.0  # largest move of another object on the table
    max_rotation_deg: float = 0.0
    sim_seconds: float = 0.0
    message: str = ""
    rejected: tuple[str, ...] = ()  # why the candidate grasps before the executed one failed

    @property
    def removed(self) -> bool:
        return self.status == "removed"

    @property
    def safe(self) -> bool:
        return self.removed and self.lifted_alone and not self.disturbed

    def to_dict(self) -> dict:
        return {"object_id": self.object_id, "category": self.category, "status": self.status,
                "grasp": self.grasp.to_dict() if self.grasp else None, "lifted": self.lifted,
                "lifted_alone": self.lifted_alone, "in_bin": self.in_bin,
                "disturbed": list(self.disturbed), "toppled": list(self.toppled),
                "fallen_off": list(self.fallen_off),
                "max_displacement_m": round(self.max_displacement_m, 4),
                "max_rotation_deg": round(self.max_rotation_deg, 2),
                "sim_seconds": round(self.sim_seconds, 3), "safe": self.safe,
                "message": self.message, "rejected": list(self.rejected)}

    def describe(self) -> str:
        """One line for people."""
        name = f"{self.category} #{self.object_id}"
        if self.status in ("unreachable", "no grasp"):
            return f"{name}: {self.status} — {self.message}"
        parts = [f"{name}: {self.status}"]
        if self.lifted and not self.lifted_alone:
            parts.append("lifted together with another object")
        if self.fallen_off:
            parts.append("knocked off the table: " + ", ".join(f"#{i}" for i in self.fallen_off))
        if self.toppled:
            parts.append("toppled: " + ", ".join(f"#{i}" for i in self.toppled))
        if self.disturbed:
            parts.append(f"disturbed {len(self.disturbed)} other(s), up to "
                         f"{100 * self.max_displacement_m:.1f} cm / {self.max_rotation_deg:.0f}°")
        elif self.removed:
            parts.append(f"others moved ≤ {100 * self.max_displacement_m:.1f} cm")
        return "; ".join(parts)


@dataclass
class RunSummary:
    outcomes: list[PickOutcome] = field(default_factory=list)
    n_objects: int = 0
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0

    @property
    def safe(self) -> bool:
        """Every object removed, in order, without disturbing the others (safe sequence)."""
        return (len(self.outcomes) == self.n_objects > 0
                and all(o.safe for o in self.outcomes))

    @property
    def objects_removed(self) -> int:
        return sum(o.removed for o in self.outcomes)

    @property
    def grasp_attempts(self) -> int:
        return sum(o.status not in ("unreachable", "no grasp") for o in self.outcomes)

    @property
    def grasp_successes(self) -> int:
        return sum(o.lifted for o in self.outcomes)

    @property
    def mean_disturbance_m(self) -> float:
        picks = [o for o in self.outcomes if o.status not in ("unreachable", "no grasp")]
        return float(np.mean([o.max_displacement_m for o in picks])) if picks else 0.0

    def markdown(self) -> str:
        done = len(self.outcomes)
        verdict = ("**safe sequence**" if self.safe else
                   "**not safe**" if done == self.n_objects else "running")
        return (f"{verdict} · removed {self.objects_removed}/{self.n_objects} · grasps "
                f"{self.grasp_successes}/{self.grasp_attempts} · mean disturbance "
                f"{100 * self.mean_disturbance_m:.1f} cm · {self.sim_seconds:.1f} s simulated")

    def to_dict(self) -> dict:
        return {"safe": self.safe, "n_objects": self.n_objects,
                "objects_removed": self.objects_removed, "grasp_attempts": self.grasp_attempts,
                "grasp_successes": self.grasp_successes,
                "mean_disturbance_m": round(self.mean_disturbance_m, 4),
                "sim_seconds": round(self.sim_seconds, 3),
                "outcomes": [o.to_dict() for o in self.outcomes]}


Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]


@dataclass(frozen=True)
class ArmFrame:
    t: float  # simulated seconds since the run started
    pick: int  # index in the order of the object being picked (len(order) when done)
    object_id: int | None
    phase: str
    joints: dict[str, float]  # URDF joint name → position
    poses: dict[int, Pose]  # object id → (position, quaternion xyzw)
    outcome: PickOutcome | None = None  # set on the last frame of a pick
    done: bool = False


def tilt_deg(q0: Sequence[float], q1: Sequence[float]) -> float:
    """How far the body's up axis turned between two orientations (degrees)."""
    a = Rotation.from_quat(q0).apply([0, 0, 1.0])
    b = Rotation.from_quat(q1).apply([0, 0, 1.0])
    return math.degrees(math.acos(float(np.clip(a @ b, -1, 1))))


def turn_deg(q0: Sequence[float], q1: Sequence[float]) -> float:
    return math.degrees((Rotation.from_quat(q1) * Rotation.from_quat(q0).inv()).magnitude())


class ArmRun:
    """One run of the arm over ``order``. ``grasps`` maps object ids to a grasp (None: the
    object has no grasp; a missing id is planned with ``plan`` when given)."""

    def __init__(self, scene_world: SceneWorld, order: Sequence[int],
                 grasps: Mapping[int, GraspPose | None], config: ArmConfig = ArmConfig(),
                 plan=None, choose: Callable[["ArmRun"], int | None] | None = None) -> None:
        self.world = scene_world
        self.client = scene_world.client
        # ``choose`` (closed loop): asked for the next object before every pick, with the world
        # as it is then; ``order`` then fills in with the objects it chose
        self.choose = choose
        self.order = [] if choose is not None else [i for i in order]
        self.grasps = dict(grasps)
        self.plan = plan
        self.config = config
        self.summary = RunSummary(n_objects=len(scene_world.objects) if choose is not None
                                  else len(self.order))
        centre = self._objects_centre()
        self.centre = centre
        self.base = (centre[0] + config.base_offset[0], centre[1] + config.base_offset[1], 0.0)
        self.bin_centre = self._bin_place(centre)
        self._bin_bodies = self._add_bin()
        self._floor = self._add_floor()
        self.panda = Panda(self.client, self.base, config.stroke_m)
        self.removed: set[int] = set()  # in the bin
        self.lost: set[int] = set()  # fell off the table
        self._t = 0
        self._pick = 0
        self._object: int | None = None
        self._phase = "ready"
        self._rejected: list[str] = []
        self._held: int | None = None  # the constraint holding the grasped object

    # -- geometry of the cell ------------------------------------------------------------------
    def _objects_centre(self) -> np.ndarray:
        pts = np.array([p.getBasePositionAndOrientation(o.body, physicsClientId=self.client)[0]
                        for o in self.world.objects])
        return (pts.min(axis=0) + pts.max(axis=0)) / 2 if len(pts) else np.zeros(3)

    def _bin_place(self, centre: np.ndarray) -> np.ndarray:
        """The bin beside the table edge nearer to the objects (``bin_offset`` from their
        centre, mirrored), and never under the table top."""
        c = self.config
        side = -1.0 if centre[1] < 0 else 1.0
        y = centre[1] + side * c.bin_offset[1]
        edge = TABLE_HALF_EXTENTS[1] + c.bin_half[1] + 0.02
        return np.array([centre[0] + c.bin_offset[0], side * max(abs(y), edge)])

    def _add_bin(self) -> list[int]:
        """A static open box beside the table (floor and four walls)."""
        c = self.config
        hx, hy = c.bin_half
        wall, height = BIN_WALL_M, 0.2  # walls up to 5 cm below the table top
        floor = c.bin_floor_z
        parts = [((0, 0, floor - wall), (hx, hy, wall)),
                 ((hx, 0, floor + height / 2), (wall, hy, height / 2)),
                 ((-hx, 0, floor + height / 2), (wall, hy, height / 2)),
                 ((0, hy, floor + height / 2), (hx, wall, height / 2)),
                 ((0, -hy, floor + height / 2), (hx, wall, height / 2))]
        bodies = []
        for (x, y, z), half in parts:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half),
                                         physicsClientId=self.client)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half),
                                      rgbaColor=[0.3, 0.35, 0.4, 1.0], physicsClientId=self.client)
            bodies.append(p.createMultiBody(0.0, col, vis, basePosition=[
                float(self.bin_centre[0] + x), float(self.bin_centre[1] + y), z],
                physicsClientId=self.client))
        return bodies

    def _add_floor(self) -> int:
        """The room's floor below the table and the bin (not drawn): a knocked-off object stops
        there instead of falling for ever, so its displacement stays a real distance."""
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        body = p.createMultiBody(0.0, plane, -1, basePosition=[0.0, 0.0, self.config.floor_z],
                                 physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.client)
        return body

    def bin_parts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(centre, half extents) of the bin's boxes, for drawing."""
        return [self._box_of(b) for b in self._bin_bodies]

    def table_part(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, half extents) of the table slab, for drawing."""
        return self._box_of(self.world.table)

    def _box_of(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = (np.asarray(v) for v in p.getAABB(body, physicsClientId=self.client))
        return (lo + hi) / 2, (hi - lo) / 2

    def in_bin(self, body: int) -> bool:
        pos = np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=self.client)[0])
        hx, hy = self.config.bin_half
        d = np.abs(pos[:2] - self.bin_centre)
        # below the table top, or heaped on what is already in the bin (not still in the hand)
        return bool(d[0] < hx and d[1] < hy and pos[2] < BIN_HEAP_Z)

    def _drop_spots(self, object_id: int) -> list[np.ndarray]:
        """Where over the bin to let the object go, best first: the bin's centre and eight
        spots around it where the object's footprint (as it lies now; the hand keeps its yaw)
        still fits between the walls, the spot where what is already in the bin is lowest
        first (the centre first on a tie, within 2 cm). Dropping everything at the centre
        heaps a pile that grows over the walls, and objects set on its top slide out."""
        c = self.config
        lo, hi = (np.asarray(v) for v in p.getAABB(self.world.object(object_id).body,
                                                    physicsClientId=self.client))
        half = (hi[:2] - lo[:2]) / 2
        room = np.maximum(np.asarray(c.bin_half) - BIN_WALL_M - half - DROP_MARGIN_M, 0.0)
        spots = [self.bin_centre + room * (i, j) for i in (0, -1, 1) for j in (0, -1, 1)]
        heap = [self.world.surface_samples(o.id) for o in self.world.objects
                if o.id != object_id and self.in_bin(o.body)]
        tops = [self._heap_top(spot, half, heap) for spot in spots]
        order = sorted(range(len(spots)), key=lambda k: (round(tops[k] / DROP_TIE_M), k))
        return [spots[k] for k in order]

    def _heap_top(self, xy: np.ndarray, half: np.ndarray, heap: list[np.ndarray]) -> float:
        """The highest of the ``heap`` points (each object's surface samples) over a footprint
        of half size ``half`` centred at ``xy``; the bin's floor when none is there. (Surface
        samples, not rays from above: those hit the hand, which waits over the bin after a
        drop; not bounding boxes: a box under the others would cover the whole bin.)"""
        top = self.config.bin_floor_z
        for pts in heap:
            over = np.all(np.abs(pts[:, :2] - xy) < half, axis=1)
            if over.any():
                top = max(top, float(pts[over, 2].max()))
        return top

    # -- frames --------------------------------------------------------------------------------
    def _poses(self) -> dict[int, Pose]:
        out = {}
        for o in self.world.objects:
            pos, quat = p.getBasePositionAndOrientation(o.body, physicsClientId=self.client)
            out[o.id] = (tuple(pos), tuple(quat))
        return out

    def frame(self, outcome: PickOutcome | None = None, done: bool = False) -> ArmFrame:
        return ArmFrame(self._t * TIME_STEP, self._pick, self._object, self._phase,
                        self.panda.named_q(), self._poses(), outcome, done)

    def _steps(self, n: int) -> Iterator[ArmFrame]:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            self._t += 1
            if self._t % self.config.frame_every == 0:
                yield self.frame()

    def _line(self, start: np.ndarray, end: np.ndarray, yaw: float, opening: float,
              speed: float, end_yaw: float | None = None, smooth: bool = False
              ) -> Iterator[ArmFrame]:
        """Move the grasp target along a straight line (IK along the way), turning the hand
        from ``yaw`` to ``end_yaw``, then let the joints catch up. ``smooth`` starts and stops
        gently (``speed`` is then the mean)."""
        c = self.config
        end_yaw = yaw if end_yaw is None else end_yaw
        n = max(int(math.ceil(np.linalg.norm(end - start) / speed / TIME_STEP)), c.ik_every)
        q = self.panda.arm_q()
        for k in range(c.ik_every, n + 1, c.ik_every):
            s = k / n
            if smooth:
                s = s * s * (3 - 2 * s)
            q = self.panda.ik(start + (end - start) * s, yaw + (end_yaw - yaw) * s, q)
            self.panda.command(q, opening)
            yield from self._steps(c.ik_every)
        q = self.panda.ik(end, end_yaw, q)
        self.panda.command(q, opening)
        for _ in range(int(0.3 / TIME_STEP / SETTLE_CHECK_STEPS)):
            yield from self._steps(SETTLE_CHECK_STEPS)
            if np.max(np.abs(np.subtract(self.panda.arm_q(), q))) < 5e-3:
                break

    def _joint_move(self, q_end: tuple[float, ...], opening: float) -> Iterator[ArmFrame]:
        """Move to verified joint angles along a smooth joint-space path (transfers above the
        pile: IK along a straight line there could flip the wrist at a joint limit). It takes
        as long as the joint slowest to arrive at its share of the velocity limit needs."""
        c = self.config
        q0 = np.asarray(self.panda.arm_q())
        q1 = np.asarray(q_end)
        limits = np.asarray(self.panda.max_velocity) * c.joint_speed_share
        seconds = max(float(np.max(np.abs(q1 - q0) / limits)), 0.2)
        n = max(int(seconds / TIME_STEP), c.ik_every)
        for k in range(c.ik_every, n + 1, c.ik_every):
            s = k / n
            s = s * s * (3 - 2 * s)  # smoothstep: starts and stops gently
            self.panda.command(tuple(q0 + (q1 - q0) * s), opening)
            yield from self._steps(c.ik_every)
        for _ in range(int(0.3 / TIME_STEP / SETTLE_CHECK_STEPS)):
            yield from self._steps(SETTLE_CHECK_STEPS)
            if np.max(np.abs(np.subtract(self.panda.arm_q(), q1))) < 1e-2:
                break

    def _hand_yaw(self) -> float:
        """The closing direction of the hand as it is now, in the convention of
        ``down_quaternion`` (whose hand y axis points along −yaw: asking for the y axis's own
        direction would turn the wrist half round)."""
        _, quat = self.panda.grasp_pose()
        R = np.asarray(p.getMatrixFromQuaternion(list(quat))).reshape(3, 3)
        return math.atan2(-float(R[1, 1]), -float(R[0, 1]))

    def _close(self, q: tuple[float, ...]) -> Iterator[ArmFrame]:
        """Close the fingers until they stop (on the object, or shut), at most ``close_s``."""
        self.panda.command(q, 0.0)
        window = 12
        last = self.panda.opening()
        for _ in range(max(int(self.config.close_s / TIME_STEP) // window, 1)):
            yield from self._steps(window)
            now = self.panda.opening()
            if abs(now - last) < 5e-4 or now < 1e-3:
                break
            last = now
        yield from self._steps(window)  # let the squeeze build up

    # -- one pick ------------------------------------------------------------------------------
    def _candidates(self, object_id: int) -> list[GraspPose]:
        """The grasps to consider, best first: a grasp passed in (labels, a model), then the
        planner's candidates as fallbacks. An id passed in as None has no grasp."""
        out: list[GraspPose] = []
        if object_id in self.grasps:
            if self.grasps[object_id] is None:
                return []
            out.append(self.grasps[object_id])
        if self.plan is not None:
            planned = self.plan(self.world, object_id)
            out += [planned] if isinstance(planned, GraspPose) else list(planned or [])
        return out

    def on_table(self) -> list[int]:
        """Objects neither in the bin nor fallen off the table."""
        return [o.id for o in self.world.objects
                if o.id not in self.removed and o.id not in self.lost]

    def _reaches(self, grasp: GraspPose, solids: list[int] | None = None,
                 hang_m: float | None = None, carry_z: float | None = None,
                 drops: Sequence[np.ndarray] = ()
                 ) -> tuple[dict[str, Reach], dict[str, np.ndarray], str]:
        """IK for the grasp, the approach above it, the carry height and the bin, stopping at
        the first pose out of reach — or, with ``solids``, where the open hand would cut into
        one of them (third item: why the grasp cannot be done, "" when it can). With
        ``hang_m`` (how far the object reaches below the grasp) also the pose lowering it into
        the bin, "lower" (optional: without it the object is let go from the carry height).
        ``drops``: where over the bin to let it go, best first (default: the bin's centre);
        the first the hand reaches and can lower the object at is taken.
        All IK is done here, before the object is held: teleporting the joints to check a
        reach while a held object is constrained to the hand upsets the constraint solver."""
        c = self.config
        target = np.asarray(grasp.position, dtype=float)
        carry_z = c.carry_z if carry_z is None else carry_z
        points = {"grasp": target, "approach": target + [0.0, 0.0, c.approach_m],
                  "carry": np.r_[target[:2], carry_z]}
        reaches = {"grasp": self.panda.best_reach(target, grasp.yaw)}
        yaw = reaches["grasp"].yaw
        for name in ("grasp", "approach", "carry"):
            if name != "grasp":
                reaches[name] = self.panda.reach(points[name], yaw, reaches["grasp"].q)
            if not reaches[name].ok:
                return reaches, points, name
            if solids is not None and name in ("grasp", "approach") and self._collides(
                    reaches[name].q, grasp.opening, solids):
                return reaches, points, f"the open hand would cut into an object at the {name}"
        # the first spot the hand reaches and can lower the object at; else the first it
        # reaches (the object is let go from the carry height); else the first spot
        fallback = None
        for drop in drops if len(drops) else [self.bin_centre]:
            option = self._drop_reaches(np.asarray(drop, dtype=float), yaw, reaches["carry"],
                                        hang_m, carry_z)
            at = option[1]
            if at["bin"].ok and at.get("lower", at["bin"]).ok:
                break
            if fallback is None or (at["bin"].ok and not fallback[1]["bin"].ok):
                fallback = option
        else:
            option = fallback
        points.update(option[0])
        reaches.update(option[1])
        if not reaches["bin"].ok:
            return reaches, points, "bin"
        return reaches, points, ""

    def _drop_reaches(self, drop: np.ndarray, yaw: float, carry: Reach, hang_m: float | None,
                      carry_z: float) -> tuple[dict[str, np.ndarray], dict[str, Reach]]:
        """Points and IK over the bin at ``drop``: "bin" at the carry height and, with
        ``hang_m``, "lower" (the object just above the bin's floor)."""
        c = self.config
        points = {"bin": np.r_[drop, carry_z]}
        reaches = {"bin": self.panda.best_reach(points["bin"], yaw, carry.q)}
        if hang_m is not None and reaches["bin"].ok:
            points["lower"] = np.r_[drop, c.bin_floor_z + c.release_gap_m + hang_m]
            if points["lower"][2] < carry_z - 0.01:
                reaches["lower"] = self.panda.reach(points["lower"], reaches["bin"].yaw,
                                                    reaches["bin"].q)
        return points, reaches

    def _grasp_and_lift(self, grasp: GraspPose, reaches: dict[str, Reach], held: int
                        ) -> Generator[ArmFrame, None, bool]:
        """From above the grasp: down (slowly at the end), close, hold ``held`` if both fingers
        are on it, lift to the carry height. Returns whether it is held; when the closed
        fingers do not both touch it, they open again before going up (a gripper that closes
        on nothing, or on one side only, would drag the object along or fling it)."""
        c = self.config
        target = np.asarray(grasp.position, dtype=float)
        above, near = np.asarray(reaches["carry"].target), target + [0.0, 0.0, c.approach_m]
        yaw = reaches["grasp"].yaw
        self._phase = "descend"
        yield from self._line(above, near, yaw, grasp.opening, c.speed_m_s)
        yield from self._line(near, target, yaw, grasp.opening, c.slow_speed_m_s)
        self._phase = "close"
        yield from self._close(self.panda.arm_q())
        if self.panda.finger_contacts(held) == 2:
            self._hold(held)
        self._phase = "lift"
        opening = 0.0 if self._held is not None else grasp.opening
        yield from self._line(target, above, yaw, opening, c.slow_speed_m_s)
        return self._held is not None

    def _grasp_retrying(self, object_id: int, candidates: list[GraspPose], grasp: GraspPose,
                        reaches: dict[str, Reach], body: int
                        ) -> Generator[ArmFrame, None, tuple[GraspPose, dict[str, Reach]]]:
        """Grasp and lift; when the fingers close without holding it, up again and the next
        candidate (at most ``grasp_retries`` more). Returns the grasp tried last and its
        reaches (the carry and the bin go by them); all rejections are in ``_rejected``."""
        tried: list[GraspPose] = []
        history: list[str] = []
        while not (yield from self._grasp_and_lift(grasp, reaches, body)):
            tried.append(grasp)
            history += [*self._rejected, f"{grasp.source}: the fingers closed without holding "
                                         "it; the next grasp was tried"]
            self._rejected = []
            if len(tried) > self.config.grasp_retries:
                break
            chosen = self._choose(object_id, [g for g in candidates if g not in tried])
            if isinstance(chosen, str):
                break
            grasp, reaches = chosen
            yield from self._joint_move(reaches["carry"].q, grasp.opening)
        self._rejected = history + self._rejected
        return grasp, reaches

    def _hold(self, body: int) -> None:
        """Hold the object as the closed fingers found it: a fixed constraint between the hand
        and the object whose force is capped at what friction can carry (two fingers, their
        friction coefficient, the squeeze). The URDF's soft finger contacts alone squirt light
        compound shapes out of the grip during a fast transfer, and keep some stuck to a finger
        on release; real grippers do neither."""
        hand_pos, hand_quat = self.panda.grasp_pose()
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        inv_pos, inv_quat = p.invertTransform(hand_pos.tolist(), hand_quat.tolist())
        rel_pos, rel_quat = p.multiplyTransforms(inv_pos, inv_quat, pos, quat)
        self._held = p.createConstraint(
            self.panda.body, GRASP_LINK, body, -1, p.JOINT_FIXED, [0, 0, 0], rel_pos,
            [0, 0, 0], rel_quat, physicsClientId=self.client)
        p.changeConstraint(self._held, maxForce=2 * FINGER_FRICTION * self.panda.finger_force,
                           physicsClientId=self.client)

    def _let_go(self) -> None:
        if self._held is not None:
            p.removeConstraint(self._held, physicsClientId=self.client)
            self._held = None

    def _collides(self, q: tuple[float, ...], opening: float, bodies: list[int]) -> bool:
        """Whether the arm at ``q`` with the fingers at ``opening`` cuts into a body (more than
        a few millimetres). The world is left as it was."""
        state = p.saveState(physicsClientId=self.client)
        try:
            for j, v in zip(range(7), q):
                p.resetJointState(self.panda.body, j, v, physicsClientId=self.client)
            for j in (9, 10):
                p.resetJointState(self.panda.body, j, opening / 2, physicsClientId=self.client)
            return any(p.getClosestPoints(self.panda.body, b, -0.003,
                                          physicsClientId=self.client) for b in bodies)
        finally:
            p.restoreState(state, physicsClientId=self.client)
            p.removeState(state, physicsClientId=self.client)

    def _check(self, object_id: int, grasp: GraspPose, reaches: dict[str, Reach]
               ) -> tuple[str, float]:
        """Try the grasp in a simulated rehearsal from the current state (the world is
        restored afterwards): "" when the target comes up alone, held by both fingers, and
        nothing else moved by more than half the disturbance limits; else the reason. Second
        item: how much the others moved, in units of the disturbance limits (the largest of
        distance / 2 cm and turn / 10° over the others; inf when the target was not lifted
        alone) — what the fallback minimises when no candidate passes."""
        obj = self.world.object(object_id)
        body = self.world.body_of()
        others = [i for i in self.on_table() if i != object_id]
        state = p.saveState(physicsClientId=self.client)
        t, phase = self._t, self._phase
        try:
            self.panda.reset(reaches["carry"].q, grasp.opening)
            before = self._poses()
            for _ in self._grasp_and_lift(grasp, reaches, obj.body):
                pass
            for _ in self._steps(int(0.25 / TIME_STEP)):  # hold: does it stay, do others fall?
                pass
            after = self._poses()
            if (after[object_id][0][2] - before[object_id][0][2] < LIFTED_M
                    or self._held is None):
                return "the rehearsal did not lift it", math.inf
            if any(after[i][0][2] - before[i][0][2] > RIDE_ALONG_M for i in others):
                return "another object came up with it", math.inf
            disturbance = max((max(float(np.linalg.norm(np.subtract(after[i][0], before[i][0])))
                                   / DISTURB_M, turn_deg(before[i][1], after[i][1]) / DISTURB_DEG)
                               for i in others), default=0.0)
            if disturbance > 0.5:
                return "another object moved", disturbance
            if any(self.panda.finger_contacts(body[i]) for i in others):
                return "a finger touches another object", disturbance
            for _ in self._joint_move(reaches["bin"].q, 0.0):  # and does it stay on the way?
                pass
            if p.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)[0][2] < \
                    after[object_id][0][2] - LIFTED_M:
                return "the rehearsal dropped it on the way to the bin", math.inf
            return "", disturbance
        finally:
            self._let_go()  # (restoreState does not remove constraints)
            p.restoreState(state, physicsClientId=self.client)
            p.removeState(state, physicsClientId=self.client)
            self._t, self._phase = t, phase
            self.panda.command(self.panda.arm_q(), self.panda.opening())

    def _solids(self) -> list[int]:
        return [self.world.table, *(self.world.object(i).body for i in self.on_table())]

    def _carry_height(self, grasp: GraspPose, hang_m: float, top_z: float) -> float:
        """The grasp target's height while travelling: ``carry_z``, or higher so that the
        object comes well up and its bottom clears the highest object left on the table."""
        return max(self.config.carry_z, grasp.position[2] + LIFT_MIN_M,
                   top_z + hang_m + CLEARANCE_M)

    def _choose(self, object_id: int, candidates: list[GraspPose]
                ) -> tuple[GraspPose, dict[str, Reach]] | str:
        """The first candidate the arm reaches without the open hand cutting into anything and
        whose rehearsal holds (at most ``grasp_checks`` rehearsals); failing that the rehearsed
        one that moved the others least (the first on a tie: a grasp that lifts the target
        alone before one that does not), then the first reachable one; or why none is
        reachable."""
        unreachable = ""
        rehearsed = reachable = None
        least = math.inf  # the rehearsed candidate's disturbance (see _check)
        checks = 0
        self._rejected = []
        solids = self._solids()
        bottom = p.getAABB(self.world.object(object_id).body, physicsClientId=self.client)[0][2]
        top = max((p.getAABB(self.world.object(i).body, physicsClientId=self.client)[1][2]
                   for i in self.on_table() if i != object_id), default=0.0)
        drops = self._drop_spots(object_id)
        for grasp in candidates[:MAX_CANDIDATES]:
            hang = max(grasp.position[2] - float(bottom), 0.0)
            reaches, points, why = self._reaches(grasp, solids, hang,
                                                 self._carry_height(grasp, hang, top), drops)
            if why in points:  # out of reach
                self._rejected.append(f"{grasp.source}: {why} pose out of reach")
                if not unreachable:
                    r, pt = reaches[why], points[why]
                    unreachable = (f"the {why} pose at ({pt[0]:.2f}, {pt[1]:.2f}, {pt[2]:.2f}) m "
                                   f"is out of reach (IK misses it by "
                                   f"{100 * r.position_error_m:.1f} cm, "
                                   f"{math.degrees(r.angle_error_rad):.0f}°)")
                continue
            if why:  # in collision
                reachable = reachable or grasp
                self._rejected.append(f"{grasp.source}: {why}")
                continue
            if self.config.grasp_checks == 0:
                return grasp, reaches
            if checks >= self.config.grasp_checks:
                break
            checks += 1
            why, disturbance = self._check(object_id, grasp, reaches)
            if not why:
                return grasp, reaches
            if rehearsed is None or disturbance < least:
                rehearsed, least = (grasp, reaches), disturbance
            self._rejected.append(f"{grasp.source}: {why}")
        if rehearsed is None and reachable is not None:
            hang = max(reachable.position[2] - float(bottom), 0.0)
            reaches, _, why = self._reaches(reachable, None, hang,
                                            self._carry_height(reachable, hang, top), drops)
            if not why:
                rehearsed = reachable, reaches
        return rehearsed or unreachable or "no candidate grasp can be reached"

    def _pick_object(self, object_id: int) -> Iterator[ArmFrame]:
        c = self.config
        t_start = self._t
        try:
            obj = self.world.object(object_id)
        except KeyError:
            outcome = PickOutcome(object_id, "?", "no grasp", None,
                                  message="the object has no body in the simulated world")
            return (yield from self._finish(outcome))
        if object_id in self.removed or object_id in self.lost:
            where = "in the bin" if object_id in self.removed else "off the table"
            outcome = PickOutcome(object_id, obj.category, "no grasp", None,
                                  message=f"an earlier pick already moved it {where}")
            return (yield from self._finish(outcome))
        self.panda.grip_for(p.getDynamicsInfo(obj.body, -1, physicsClientId=self.client)[0])
        candidates = self._candidates(object_id)
        if not candidates:
            outcome = PickOutcome(object_id, obj.category, "no grasp", None,
                                  message="no grasp could be planned on this object")
            return (yield from self._finish(outcome))
        chosen = self._choose(object_id, candidates)
        if isinstance(chosen, str):
            outcome = PickOutcome(object_id, obj.category, "unreachable", candidates[0],
                                  message=chosen)
            return (yield from self._finish(outcome))
        grasp, reaches = chosen

        others = [i for i in self.on_table() if i != object_id]
        body = self.world.body_of()
        before = self._poses()
        hand, _ = self.panda.grasp_pose()
        self._phase = "approach"
        travel_z = reaches["carry"].target[2]
        if hand[2] < travel_z - 0.01:  # straight up first, out of the bin (fingers as they are)
            yield from self._line(hand, np.r_[hand[:2], travel_z], self._hand_yaw(),
                                  min(self.panda.opening(), grasp.opening), c.speed_m_s)
        yield from self._joint_move(reaches["carry"].q, grasp.opening)
        grasp, reaches = yield from self._grasp_retrying(object_id, candidates, grasp, reaches,
                                                         obj.body)
        lifted_pose = self._poses()
        rise = {i: lifted_pose[i][0][2] - before[i][0][2] for i in before}
        lifted = rise[object_id] > LIFTED_M and (self._held is not None
                                                 or self.panda.finger_contacts(obj.body) > 0)
        alone = lifted and all(rise[i] < RIDE_ALONG_M for i in others)
        self._phase = "carry"
        yield from self._joint_move(reaches["bin"].q, 0.0)
        yield from self._release(obj.body, reaches.get("lower"))
        self._phase = "settle"
        yield from self._steps(int(c.settle_s / TIME_STEP))

        after = self._poses()
        moves = {i: float(np.linalg.norm(np.subtract(after[i][0], before[i][0]))) for i in others}
        turns = {i: turn_deg(before[i][1], after[i][1]) for i in others}
        fallen = tuple(i for i in others if fell_off_table(self.client, body[i])
                       and not self.in_bin(body[i]))
        toppled = tuple(i for i in others if tilt_deg(before[i][1], after[i][1]) > TOPPLE_DEG)
        disturbed = tuple(i for i in others if moves[i] > DISTURB_M or turns[i] > DISTURB_DEG)
        in_bin = self.in_bin(obj.body)
        status = "removed" if in_bin else "dropped" if lifted else "missed"
        if in_bin:
            self.removed.add(object_id)
        for i in others:  # objects knocked into the bin or off the table are gone too
            if self.in_bin(body[i]):
                self.removed.add(i)
            elif i in fallen:
                self.lost.add(i)
        if not in_bin and fell_off_table(self.client, obj.body):
            self.lost.add(object_id)  # dropped beside the table: nothing left to pick
        outcome = PickOutcome(
            object_id, obj.category, status, grasp, lifted, alone, in_bin, disturbed, toppled,
            fallen, max(moves.values(), default=0.0), max(turns.values(), default=0.0),
            (self._t - t_start) * TIME_STEP,
            "" if in_bin else "the object did not reach the bin", tuple(self._rejected))
        return (yield from self._finish(outcome))

    def _release(self, held: int, lower: Reach | None) -> Iterator[ArmFrame]:
        """Lower the held object into the bin (to the ``lower`` pose, or until it touches the
        floor or what is already there), open, and go up: an object set down is not flung by
        a finger it sticks to."""
        c = self.config
        self._phase = "release"
        if lower is not None and lower.ok and (self._held is not None
                                               or self.panda.finger_contacts(held)):
            hand, _ = self.panda.grasp_pose()
            low = np.r_[hand[:2], lower.target[2]]
            yaw = self._hand_yaw()
            # straight down, smoothly (a sudden jerk shakes light objects loose); stop when it
            # touches something, or slips out (the hand must not come down on it in the bin)
            for frame in self._line(hand, low, yaw, 0.0, c.speed_m_s, smooth=True):
                yield frame
                if self._held is None and not self.panda.finger_contacts(held):
                    break
                if any(cp[2] != self.panda.body for cp in p.getContactPoints(
                        bodyA=held, physicsClientId=self.client)):
                    break
        # a little wider than the object: fully open fingers would catch on the bin's walls
        release = min(self.panda.opening() + RELEASE_GAP_M, 2 * c.stroke_m)
        # Soft finger contacts (the URDF's) keep a squeezed object stuck to one finger as the
        # hand opens: the fingers let go frictionless (the drop only).
        self._let_go()
        self.panda.set_finger_friction(0.0)
        p.changeDynamics(held, -1, frictionAnchor=0, physicsClientId=self.client)
        q = self.panda.arm_q()
        for _ in range(int(c.release_s / TIME_STEP) // c.ik_every):
            self.panda.command(q, 0.0)
            self.panda.command_fingers(release, max_speed=RELEASE_SPEED)
            yield from self._steps(c.ik_every)
        hand, _ = self.panda.grasp_pose()  # up and away: nothing stays hanging on a finger
        yield from self._line(hand, hand + [0.0, 0.0, 0.08], self._hand_yaw(), release,
                              c.speed_m_s)
        self.panda.set_finger_friction(FINGER_FRICTION)

    def _finish(self, outcome: PickOutcome) -> Iterator[ArmFrame]:
        self.summary.outcomes.append(outcome)
        self.summary.sim_seconds = self._t * TIME_STEP  # the summary is read at this frame
        self._phase = outcome.status
        yield self.frame(outcome)
        return outcome

    # -- the run -------------------------------------------------------------------------------
    def frames(self) -> Iterator[ArmFrame]:
        """Run the whole order, yielding frames; the summary fills in as picks finish."""
        t0 = time.perf_counter()
        yield self.frame()
        k = 0
        while (object_id := self._next_object(k)) is not None:
            self._pick, self._object = k, object_id
            yield from self._pick_object(object_id)
            self.summary.sim_seconds = self._t * TIME_STEP
            self.summary.wall_seconds = time.perf_counter() - t0
            k += 1
        self._pick, self._object, self._phase = len(self.order), None, "done"
        yield self.frame(done=True)

    def _next_object(self, k: int) -> int | None:
        """The ``k``-th object to pick: from the fixed order, or asked of ``choose`` (at most
        one pick per object; None ends the run)."""
        if self.choose is None:
            return self.order[k] if k < len(self.order) else None
        if k >= self.summary.n_objects:
            return None
        self._phase = "looking"
        object_id = self.choose(self)
        if object_id is not None:
            self.order.append(object_id)
        return object_id

    def run(self) -> RunSummary:
        """Run to the end without keeping frames."""
        for _ in self.frames():
            pass
        return self.summary
