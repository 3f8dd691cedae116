"""The placement sampler: builds a pile one object at a time, letting physics have the last word.

For each new object a move is drawn (see :mod:`sim.moves`) and the object is drawn to suit it:
a wide flat base to start the pile, a spanner (book, plank, plate, tray) to bridge or lean, a
carrier (box, can, brick) to stand beside another so that the spanner drawn with it can bridge
them. The world settles after every object. Relations are *not* read off the moves: they are
measured afterwards by :mod:`sim.physics_labels`.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p

from . import world
from .catalog import Category, ObjectSpec, category, rest_pose, sample_object
from .moves import Item, drop, move_bridge, try_move, yawed
from .probes import STAGING_Z, fell_off_table, on_table, stage, touches
from .scene_options import SceneOptions
from .world import Pose

MOVES = ("table", "side", "stack", "bridge", "lean")  # drawn at random; "pair" is planned
SUITED_TRIES = 8  # objects drawn for a stack or lean move before giving up on that move
MAX_REDRAWN = 3  # objects that may fall off the table while placing before the scene is redone
PLACE_SETTLE_S = 1.0  # settling after each object (it usually takes 0.1 s)
FINAL_SETTLE_S = 6.0


@dataclass(frozen=True)
class MoveWeights:
    table: float
    side: float
    stack: float
    bridge: float
    lean: float

    def probabilities(self) -> np.ndarray:
        w = np.array([getattr(self, m) for m in MOVES])
        return w / w.sum()


def move_weights(n_objects: int) -> MoveWeights:
    """VMRD-like small scenes (2–5 objects) are nearly all piles, so that about half of the
    object pairs are related; crowded (REGRAD-like) scenes spread objects over the table."""
    if n_objects <= 5:
        return MoveWeights(table=0.0, side=0.05, stack=0.60, bridge=0.20, lean=0.15)
    return MoveWeights(table=0.30, side=0.15, stack=0.35, bridge=0.12, lean=0.08)


def area_radius(n_objects: int) -> float:
    """Radius of the table region objects are put in: crowded scenes need more room."""
    return min(0.3, 0.08 + 0.02 * n_objects)


def base(cat: Category) -> bool:
    return cat.base


def carrier(cat: Category) -> bool:
    """Compact objects with a flat top that other objects go on (box, can, brick)."""
    return any(q.flat_top for q in cat.poses) and not (cat.container or cat.bridge or cat.lean)


def fallbacks(drawn: str) -> tuple[str, ...]:
    """Moves to try in turn: a failed relation move (no suitable supporter, say) is replaced by
    another relation move before the free table, so the share of related pairs stays high."""
    return (drawn,) + tuple(m for m in ("stack", "bridge", "lean") if m != drawn) + ("table",)


@dataclass(frozen=True)
class PlacementResult:
    specs: list[ObjectSpec]  # in placing order (instance k + 1 is specs[k])
    bodies: list[int]
    moves: list[str]  # the move each object got
    redrawn: int  # objects that fell off the table while placing and were drawn again
    fell_off: bool  # objects kept falling off: placing gave up (the scene is re-sampled)
    at_rest: bool  # the final settle ended with everything at rest
    settle_steps: int  # steps of the final settle
    settle_seconds: float  # wall-clock time spent settling, all of the placing


class Pile:
    """One scene being built: the client, the random stream and what is placed so far."""

    def __init__(self, client: int, n: int, split: str, rng: np.random.Generator,
                 options: SceneOptions = SceneOptions()) -> None:
        self.client, self.n, self.split, self.rng = client, n, split, rng
        self.options = options
        # A pile starts on a wide base; a scene of one object has no pile to start, so with
        # ``lone_any_category`` it may be of any category (isolated objects of every category).
        self.first_only = None if options.lone_any_category and n == 1 else base
        self.probs = move_weights(n).probabilities()
        self.radius = area_radius(n)
        self.placed: list[Item] = []
        self.moves: list[str] = []
        self.redrawn = 0
        self.settle_seconds = 0.0

    def new_object(self, only: Callable[[Category], bool] | None = None, flat: bool = False
                   ) -> Item:
        """Draw an object (of a category ``only`` accepts) and create its body in staging."""
        spec = sample_object(self.rng, self.split, only, flat, self.options.balanced,
                             self.options.size_stretch)
        cat = category(spec.category)
        pose = rest_pose(cat, spec.rest_pose)
        quat = yawed(pose, self.rng.uniform(0.0, 2.0 * math.pi))
        body = world.spawn_object(self.client, spec, Pose((0.0, 0.0, STAGING_Z), tuple(quat)))
        stage(self.client, body, quat)
        return Item(body, spec, cat, pose, quat)

    def discard(self, item: Item) -> None:
        """Remove a body that never left staging (it touched nothing)."""
        p.removeBody(item.body, physicsClientId=self.client)

    def put(self, new: Item, moves: tuple[str, ...], spanner: Item | None = None) -> None:
        """Try ``moves`` in turn, else drop the object on the middle of the pile; settle."""
        for move in moves:
            if try_move(move, self.rng, self.client, new, self.placed, self.radius, spanner):
                break
        else:
            move = "pile"
            drop(self.client, new.body, new.quat, np.zeros(2), [])
        self.settle_in(new, move)

    def put_suited(self, move: str, only: Callable[[Category], bool] | None = None) -> bool:
        """Draw objects until one makes ``move`` and keeps it once settled (up to
        ``SUITED_TRIES`` draws). A stacked object that slides off its base — it touches no
        other object once settled — is undone with saveState/restoreState and removed, like
        the draws that found no place."""
        for _ in range(SUITED_TRIES):
            new = self.new_object(only)
            if try_move(move, self.rng, self.client, new, self.placed, self.radius):
                state = p.saveState(physicsClientId=self.client)
                self._add(new, move)
                self._settle(PLACE_SETTLE_S)
                slid_off = move == "stack" and not touches(self.client, new.body,
                                                           [q.body for q in self.placed])
                if slid_off:
                    p.restoreState(state, physicsClientId=self.client)
                    del self.placed[-1], self.moves[-1]
                p.removeState(state, physicsClientId=self.client)
                if not slid_off:
                    self._replace_fallen()
                    return True
            self.discard(new)
        return False

    def settle_in(self, new: Item, move: str) -> None:
        self._add(new, move)
        self._settle(PLACE_SETTLE_S)
        self._replace_fallen()

    def settle_all(self) -> tuple[bool, int]:
        """The final settle (objects that fall off now are replaced as well)."""
        at_rest, steps = self._settle(FINAL_SETTLE_S)
        self._replace_fallen()
        return at_rest, steps

    def gave_up(self) -> bool:
        return self.redrawn > MAX_REDRAWN

    def result(self, at_rest: bool, settle_steps: int) -> PlacementResult:
        return PlacementResult([q.spec for q in self.placed], [q.body for q in self.placed],
                               list(self.moves), self.redrawn, self.gave_up(), at_rest,
                               settle_steps, self.settle_seconds)

    def _add(self, new: Item, move: str) -> None:
        self.moves.append(move)
        self.placed.append(new)

    def _settle(self, max_seconds: float) -> tuple[bool, int]:
        t0 = time.perf_counter()
        out = world.settle(self.client, [q.body for q in self.placed], max_seconds=max_seconds)
        self.settle_seconds += time.perf_counter() - t0
        return out

    def _replace_fallen(self) -> None:
        """Objects that fall off the table while the pile is built are taken out of the world
        (they touch nothing any more) and drawn again by the placing loop; the scene itself is
        re-sampled only when that keeps happening."""
        for k in reversed(range(len(self.placed))):
            if fell_off_table(self.client, self.placed[k].body):
                p.removeBody(self.placed[k].body, physicsClientId=self.client)
                del self.placed[k], self.moves[k]
                self.redrawn += 1


def place_objects(client: int, n: int, split: str, rng: np.random.Generator,
                  options: SceneOptions = SceneOptions()) -> PlacementResult:
    """Sample ``n`` objects of ``split`` (drawn as ``options`` say) and build a pile of them on
    the table, then settle it until everything is at rest. The first object is a wide base,
    except for a lone object (``n == 1``) with ``options.lone_any_category``."""
    pile = Pile(client, n, split, rng, options)
    while True:
        _place_until_full(pile)
        at_rest, steps = pile.settle_all()
        if len(pile.placed) == n or pile.gave_up():
            return pile.result(at_rest, steps)


def _place_until_full(pile: Pile) -> None:
    client, rng = pile.client, pile.rng
    pending: Item | None = None  # a spanner waiting for the supporter placed just before it
    while len(pile.placed) < pile.n and not pile.gave_up():
        if pending is not None:
            pile.put(pending, fallbacks("bridge"))
            pending = None
            continue
        if not pile.placed:
            pile.put(pile.new_object(pile.first_only, flat=True), ("table",))
            continue
        move = MOVES[int(rng.choice(len(MOVES), p=pile.probs))]
        if move == "bridge":
            spanner = pile.new_object(lambda c: c.bridge)
            if move_bridge(rng, client, spanner, pile.placed):
                pile.settle_in(spanner, "bridge")
                continue
            has_tops = any(q.pose.flat_top and not q.cat.container and on_table(client, q.body)
                           for q in pile.placed)
            if len(pile.placed) + 2 <= pile.n and has_tops:
                pile.put(pile.new_object(carrier, flat=True), fallbacks("pair"), spanner)
                pending = spanner
                continue
            pile.discard(spanner)  # nothing to bridge and no room to prepare it: stack instead
            move = "stack"
        if move in ("stack", "lean"):
            # The drawn relation move, else the other one, else anything anywhere.
            order = [("stack", None), ("lean", lambda c: c.lean)]
            if move == "lean":
                order.reverse()
            if not any(pile.put_suited(m, only) for m, only in order):
                pile.put(pile.new_object(), fallbacks("stack"))
        else:
            pile.put(pile.new_object(), fallbacks(move))
    if pending is not None:  # gave up before its turn: it never left staging
        pile.discard(pending)
