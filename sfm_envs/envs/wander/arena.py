"""The seeded Wander arenas of ``sfm_envs/Wander-v0``: walls, boxes, corridors, corners, dead ends.

:func:`generate_arena` (pure numpy; same seed, same arena) returns an :class:`Arena`;
:meth:`Arena.build` puts it into a :class:`~sfm_envs.sim.Simulation`.

Layout (world frame, m; z up, floor at z = 0)
-------------------------------------------
The arena is a ``width x depth`` rectangle (each drawn from ``[6, 8]`` m) centred on the origin,
closed by outer walls 0.1 m thick. Its interior is split into 3 x 3 blocks; each block holds one
*feature*, turned by a multiple of 90 degrees and kept ``BLOCK_MARGIN`` (0.35 m) inside the block,
so that the strips between blocks form a connected network of passages at least 0.7 m wide.

Features (``Arena.features`` lists ``(kind, x, y, turn)``: the feature's centre, m, and its
rotation, rad; dead ends and wedges open towards ``turn + pi``; ``Arena.wall_kinds`` gives the
feature kind of each wall, ``"outer"`` for the outer walls):

``dead_end``
    a U of three walls, interior 0.5-0.8 m wide (the robot is 0.356 m across) and 0.7-1.2 m
    deep, opening towards the arena's interior;
``wedge``
    two walls 1.0-1.4 m long meeting at 40-70 degrees (a concave V, opening towards the
    interior), narrowing below the robot's diameter;
``corridor``
    two parallel walls 1.2-1.6 m long (shorter in a small arena) with a 0.5-0.7 m gap;
``corner``
    an L of two walls 0.8-1.4 m long (a concave right-angle corner);
``boxes``
    2-4 static boxes, 0.2-0.6 m on a side;
``movables``
    marks a block where 2-3 of the light objects are placed;
``empty``
    open floor.

Every arena has two dead ends, a wedge, a corridor, a corner, a block of boxes, a block of
movables and an empty block, plus one random extra feature. **Movable objects** (``movables``):
light boxes (0.16-0.30 m on a side, 0.2 m tall, 0.2-0.8 kg) the robot can push; 4-6 per arena.
All obstacles are at least 0.2 m tall, above the range rays (0.15 m).

Where a naive avoider jams (measured over 20 arenas x 5 min, ``benchmarks/wander_baselines.py``):
mostly head-on against the *ends* of thin walls (5 cm, narrower than the gap between two rays
at close range, so the ring does not see them), above all the ends of the dead ends' walls
(1058 of its 1434 s stuck), and in wedges; a round robot that turns on the spot usually turns
round inside a U.

Free space and coverage
-----------------------
``reachable`` is a fine grid (``FINE`` = 0.025 m) of robot-centre positions at least
``BODY_RADIUS + 0.01`` m from every static obstacle, restricted to the largest connected region
(8-connectivity). Coverage cells are ``cell`` (0.25 m) squares; a cell is *free* when the robot's
centre can be in it (it holds a reachable fine point). Movable objects are ignored there (they
move). Start poses are drawn from reachable points with ``START_CLEARANCE`` (0.35 m) of clearance
and 0.45 m from any movable object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet
from scipy import ndimage

from sfm_envs.assets.make_wander_robot_urdf import BODY_RADIUS
from sfm_envs.sim import Simulation

__all__ = ["Arena", "BoxSpec", "generate_arena", "FEATURE_KINDS", "WALL_HEIGHT",
           "WALL_THICKNESS", "BLOCK_MARGIN", "FINE", "START_CLEARANCE"]

WALL_HEIGHT = 0.3  # m
WALL_THICKNESS = 0.05  # m, interior walls
OUTER_THICKNESS = 0.1  # m
BLOCK_MARGIN = 0.35  # m
FINE = 0.025  # m, grid of robot-centre positions
START_CLEARANCE = 0.35  # m
MOVABLE_HEIGHT = 0.2  # m
FEATURE_KINDS = ("dead_end", "wedge", "corridor", "corner", "boxes", "movables", "empty")
_REQUIRED = ("dead_end", "dead_end", "wedge", "corridor", "corner", "boxes", "movables", "empty")
_EXTRA = ("dead_end", "wedge", "corner", "boxes", "corridor")


@dataclass(frozen=True)
class BoxSpec:
    """A box: centre ``(x, y)`` (m, world), heading ``yaw`` (rad), half extents (m), mass (kg).

    Mass 0 is static. The box stands on the floor (its centre at height ``hz``).
    """

    x: float
    y: float
    yaw: float
    hx: float
    hy: float
    hz: float
    mass: float = 0.0


@dataclass
class Arena:
    """One generated arena (see the module docstring); grids are ``(ny, nx)`` arrays."""

    seed: int
    width: float
    depth: float
    walls: list[BoxSpec]
    movables: list[BoxSpec]
    features: list[tuple[str, float, float, float]]
    wall_kinds: list[str]
    cell: float
    reachable: np.ndarray  # bool (ny_fine, nx_fine)
    clearance: np.ndarray  # (ny_fine, nx_fine), m from the centre to the nearest static obstacle
    free_cells: np.ndarray = field(init=False)  # bool (ny, nx)

    def __post_init__(self) -> None:
        self.nx = int(math.ceil(self.width / self.cell))
        self.ny = int(math.ceil(self.depth / self.cell))
        self.x0, self.y0 = -self.width / 2, -self.depth / 2
        free = np.zeros((self.ny, self.nx), dtype=bool)
        jy, jx = np.nonzero(self.reachable)
        fx = self.x0 + (jx + 0.5) * FINE
        fy = self.y0 + (jy + 0.5) * FINE
        ix = np.clip(((fx - self.x0) / self.cell).astype(int), 0, self.nx - 1)
        iy = np.clip(((fy - self.y0) / self.cell).astype(int), 0, self.ny - 1)
        free[iy, ix] = True
        self.free_cells = free

    @property
    def n_free_cells(self) -> int:
        """Number of coverage cells the robot's centre can reach."""
        return int(self.free_cells.sum())

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """Coverage cell ``(iy, ix)`` of a world point (clipped to the grid)."""
        ix = min(max(int((x - self.x0) / self.cell), 0), self.nx - 1)
        iy = min(max(int((y - self.y0) / self.cell), 0), self.ny - 1)
        return iy, ix

    def fine_points(self, mask: np.ndarray) -> np.ndarray:
        """World ``(x, y)`` (k, 2) of the fine-grid points where ``mask`` is true."""
        jy, jx = np.nonzero(mask)
        return np.c_[self.x0 + (jx + 0.5) * FINE, self.y0 + (jy + 0.5) * FINE]

    def start_candidates(self) -> np.ndarray:
        """Reachable ``(x, y)`` (k, 2) start positions with room to turn, clear of movables."""
        pts = self.fine_points(self.reachable & (self.clearance >= START_CLEARANCE))
        for m in self.movables:
            pts = pts[np.hypot(pts[:, 0] - m.x, pts[:, 1] - m.y) > 0.45]
        return pts

    def nearest_wall(self, x: float, y: float) -> tuple[str, float, bool]:
        """The static wall nearest to ``(x, y)``: its feature kind, its distance (m), and
        whether the point lies beyond one of the wall's ends (a thin wall met end-on)."""
        d = [float(_distance_to_boxes(np.array([x]), np.array([y]), [w])[0]) for w in self.walls]
        k = int(np.argmin(d))
        w = self.walls[k]
        along = abs(math.cos(w.yaw) * (x - w.x) + math.sin(w.yaw) * (y - w.y))
        at_end = w.hy <= WALL_THICKNESS / 2 + 1e-9 and along > w.hx
        return self.wall_kinds[k], d[k], bool(at_end)

    def build(self, sim: Simulation) -> tuple[list[int], list[int]]:
        """Create the floor, the static walls and the movables in ``sim``.

        Returns ``(static_ids, movable_ids)``: the wall bodies (compounds of up to 16 boxes, in
        the order of ``walls``) and one body per movable. The floor, the plane z = 0, is the
        body created first.
        """
        c = sim._require()
        plane = c.createCollisionShape(pybullet.GEOM_PLANE)
        floor_vis = c.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=[self.width / 2 + 0.5, self.depth / 2 + 0.5, 0.005],
            rgbaColor=[0.82, 0.8, 0.74, 1.0], visualFramePosition=[0.0, 0.0, -0.005],
        )
        floor = c.createMultiBody(0.0, plane, floor_vis)
        c.changeDynamics(floor, -1, lateralFriction=1.0)
        # static walls as compound bodies of at most 16 boxes (PyBullet's limit per shape array:
        # further entries are silently dropped)
        static_ids = []
        for k in range(0, len(self.walls), 16):
            chunk = self.walls[k:k + 16]
            n = len(chunk)
            half = [[w.hx, w.hy, w.hz] for w in chunk]
            pos = [[w.x, w.y, w.hz] for w in chunk]
            orn = [[0.0, 0.0, math.sin(w.yaw / 2), math.cos(w.yaw / 2)] for w in chunk]
            col = c.createCollisionShapeArray([pybullet.GEOM_BOX] * n, halfExtents=half,
                                              collisionFramePositions=pos,
                                              collisionFrameOrientations=orn)
            vis = c.createVisualShapeArray([pybullet.GEOM_BOX] * n, halfExtents=half,
                                           visualFramePositions=pos,
                                           visualFrameOrientations=orn)
            # (passing rgbaColors to createVisualShapeArray crashes pybullet 3.2.7)
            body = int(c.createMultiBody(0.0, col, vis))
            c.changeVisualShape(body, -1, rgbaColor=[0.45, 0.42, 0.4, 1.0])
            c.changeDynamics(body, -1, lateralFriction=0.5)
            static_ids.append(body)
        movable_ids = []
        for m in self.movables:
            mc = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[m.hx, m.hy, m.hz])
            mv = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=[m.hx, m.hy, m.hz],
                                     rgbaColor=[0.2, 0.5, 0.8, 1.0])
            b = int(c.createMultiBody(m.mass, mc, mv, basePosition=[m.x, m.y, m.hz],
                                      baseOrientation=[0.0, 0.0, math.sin(m.yaw / 2),
                                                       math.cos(m.yaw / 2)]))
            # resting objects sleep (Bullet deactivation) until touched: halves the physics cost
            c.changeDynamics(b, -1, lateralFriction=0.5,
                             activationState=pybullet.ACTIVATION_STATE_ENABLE_SLEEPING)
            movable_ids.append(b)
        return static_ids, movable_ids


# -- generation -----------------------------------------------------------------------------
def _wall(x0: float, y0: float, x1: float, y1: float, t: float = WALL_THICKNESS) -> tuple:
    """A wall from ``(x0, y0)`` to ``(x1, y1)`` (local), thickness ``t``: (cx, cy, yaw, hx, hy)."""
    length = math.hypot(x1 - x0, y1 - y0)
    return ((x0 + x1) / 2, (y0 + y1) / 2, math.atan2(y1 - y0, x1 - x0), length / 2 + t / 2,
            t / 2)


def _feature(kind: str, ext: float, rng: np.random.Generator) -> list[tuple]:
    """Local walls ``(cx, cy, yaw, hx, hy)`` of a feature fitting in a square of side ``ext``."""
    t = WALL_THICKNESS
    if kind == "dead_end":
        w = rng.uniform(0.5, 0.8)
        d = rng.uniform(0.7, max(0.7, min(1.2, ext - 0.1)))
        side = w / 2 + t / 2
        return [_wall(-d / 2, side, d / 2, side), _wall(-d / 2, -side, d / 2, -side),
                _wall(d / 2, -side, d / 2, side)]
    if kind == "wedge":
        alpha = math.radians(rng.uniform(40.0, 70.0))
        length = rng.uniform(1.0, max(1.0, min(1.4, ext - 0.1)))
        # apex at +x, opening towards -x
        ax = length * math.cos(alpha / 2) / 2
        dy = length * math.sin(alpha / 2)
        return [_wall(ax, 0.0, -ax, dy), _wall(ax, 0.0, -ax, -dy)]
    if kind == "corridor":
        length = rng.uniform(min(1.2, ext), min(1.6, ext))
        gap = rng.uniform(0.5, 0.7)
        side = gap / 2 + t / 2
        return [_wall(-length / 2, side, length / 2, side),
                _wall(-length / 2, -side, length / 2, -side)]
    if kind == "corner":
        a = rng.uniform(0.8, min(1.4, ext))
        b = rng.uniform(0.8, min(1.4, ext))
        return [_wall(-a / 2, b / 2, a / 2, b / 2), _wall(a / 2, -b / 2, a / 2, b / 2)]
    if kind == "boxes":
        out = []
        for _ in range(int(rng.integers(2, 5))):
            hx, hy = rng.uniform(0.1, 0.3, size=2)
            lim = ext / 2 - max(hx, hy)
            out.append((rng.uniform(-lim, lim), rng.uniform(-lim, lim),
                        rng.uniform(0, math.pi), hx, hy))
        return out
    return []


def _extent(walls: list[tuple]) -> tuple[float, float, float, float]:
    """Axis-aligned bounds (local) of a list of boxes."""
    xs, ys = [], []
    for x, y, yaw, hx, hy in walls:
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        ex, ey = c * hx + s * hy, s * hx + c * hy
        xs += [x - ex, x + ex]
        ys += [y - ey, y + ey]
    return min(xs), max(xs), min(ys), max(ys)


def _distance_to_boxes(px: np.ndarray, py: np.ndarray, boxes: list[BoxSpec]) -> np.ndarray:
    """Distance (m) from points to the nearest box footprint (0 inside)."""
    d = np.full(px.shape, np.inf)
    for b in boxes:
        c, s = math.cos(b.yaw), math.sin(b.yaw)
        lx = c * (px - b.x) + s * (py - b.y)
        ly = -s * (px - b.x) + c * (py - b.y)
        ox = np.maximum(np.abs(lx) - b.hx, 0.0)
        oy = np.maximum(np.abs(ly) - b.hy, 0.0)
        np.minimum(d, np.hypot(ox, oy), out=d)
    return d


def generate_arena(seed: int, cell: float = 0.25) -> Arena:
    """The arena of ``seed`` (module docstring); deterministic, no PyBullet needed."""
    if not (np.isfinite(cell) and 0.05 <= cell <= 1.0):
        raise ValueError(f"cell={cell!r} m must be within [0.05, 1.0].")
    rng = np.random.default_rng([int(seed), 0x5A4D])
    width, depth = (float(v) for v in rng.uniform(6.0, 8.0, size=2))
    hz = WALL_HEIGHT / 2
    to = OUTER_THICKNESS / 2
    walls = [
        BoxSpec(0.0, depth / 2 + to, 0.0, width / 2 + 2 * to, to, hz),
        BoxSpec(0.0, -depth / 2 - to, 0.0, width / 2 + 2 * to, to, hz),
        BoxSpec(width / 2 + to, 0.0, 0.0, to, depth / 2, hz),
        BoxSpec(-width / 2 - to, 0.0, 0.0, to, depth / 2, hz),
    ]
    kinds = list(_REQUIRED) + [str(rng.choice(_EXTRA))]
    rng.shuffle(kinds)
    bw, bd = width / 3, depth / 3
    ext = min(bw, bd) - 2 * BLOCK_MARGIN
    features: list[tuple[str, float, float, float]] = []
    wall_kinds = ["outer"] * 4
    movable_blocks: list[tuple[float, float]] = []
    for k, kind in enumerate(kinds):
        cx = -width / 2 + (k % 3 + 0.5) * bw
        cy = -depth / 2 + (k // 3 + 0.5) * bd
        turn = float(rng.integers(4)) * math.pi / 2
        if kind in ("dead_end", "wedge"):
            # open (local -x) towards the arena's interior, never towards a near outer wall
            inward = [t * math.pi / 2 for t in range(4)
                      if math.cos(t * math.pi / 2) * cx + math.sin(t * math.pi / 2) * cy > 1e-6]
            if inward:
                turn = inward[int(rng.integers(len(inward)))]
        local = _feature(kind, ext, rng)
        if local:
            cos, sin = math.cos(turn), math.sin(turn)
            turned = [(cos * x - sin * y, sin * x + cos * y, yaw + turn, hx, hy)
                      for x, y, yaw, hx, hy in local]
            # slide the feature inside its block (keeping BLOCK_MARGIN) by a random offset
            x0, x1, y0, y1 = _extent(turned)
            sx = max(0.0, (bw / 2 - BLOCK_MARGIN) - max(x1, -x0))
            sy = max(0.0, (bd / 2 - BLOCK_MARGIN) - max(y1, -y0))
            cx += rng.uniform(-sx, sx)
            cy += rng.uniform(-sy, sy)
            walls += [BoxSpec(cx + x, cy + y, yaw, hx, hy, hz) for x, y, yaw, hx, hy in turned]
        if kind == "movables":
            movable_blocks.append((cx, cy))
        features.append((kind, cx, cy, turn))
        wall_kinds += [kind] * (len(walls) - len(wall_kinds))

    # robot-centre clearance on the fine grid, largest connected region
    nxf, nyf = int(math.ceil(width / FINE)), int(math.ceil(depth / FINE))
    gx = -width / 2 + (np.arange(nxf) + 0.5) * FINE
    gy = -depth / 2 + (np.arange(nyf) + 0.5) * FINE
    px, py = np.meshgrid(gx, gy)
    clearance = _distance_to_boxes(px, py, walls)
    ok = clearance >= BODY_RADIUS + 0.01
    labels, n = ndimage.label(ok, structure=np.ones((3, 3), dtype=int))
    if n == 0:  # pragma: no cover - cannot happen with these sizes
        raise RuntimeError(f"arena seed {seed}: no free space")
    sizes = ndimage.sum(ok, labels, index=np.arange(1, n + 1))
    reachable = labels == (int(np.argmax(sizes)) + 1)

    # movable objects: in the movables block(s) and anywhere else, clear of walls and each other
    n_mov = int(rng.integers(4, 7))
    cand = np.c_[px[reachable & (clearance >= 0.35)], py[reachable & (clearance >= 0.35)]]
    movables: list[BoxSpec] = []
    for i in range(n_mov):
        if i < 3 and movable_blocks:
            bx, by = movable_blocks[0]
            near = cand[(np.abs(cand[:, 0] - bx) < bw / 2 - BLOCK_MARGIN)
                        & (np.abs(cand[:, 1] - by) < bd / 2 - BLOCK_MARGIN)]
            pool = near if len(near) else cand
        else:
            pool = cand
        for m in movables:
            pool = pool[np.hypot(pool[:, 0] - m.x, pool[:, 1] - m.y) > 0.5]
        if len(pool) == 0:
            break
        x, y = pool[int(rng.integers(len(pool)))]
        hx, hy = rng.uniform(0.08, 0.15, size=2)
        movables.append(BoxSpec(float(x), float(y), float(rng.uniform(0, math.pi)), float(hx),
                                float(hy), MOVABLE_HEIGHT / 2, float(rng.uniform(0.2, 0.8))))
    return Arena(seed=int(seed), width=width, depth=depth, walls=walls, movables=movables,
                 features=features, wall_kinds=wall_kinds, cell=float(cell), reachable=reachable,
                 clearance=clearance)
