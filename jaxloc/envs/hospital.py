"""Simulated hospital floor of protocol §4: wall segments and the three routes.

[ours] The thesis shows its map only as a picture, so this floor plan is our own design:
40 m x 18 m (x to the east, y to the north, metres), two east-west corridors 2.2 m wide
(A: y 11.4-13.6, B: y 4.6-6.8) joined by two cross corridors (x 12-14.2 and 28-30.2),
ten 4 m x 4.4 m rooms north of A, eight 5 m x 4.6 m rooms south of B and eight rooms of
4-4.9 m x 4.6 m between the corridors. Doorways are 1.1 m wide. The room west of the
first cross corridor has a door to each corridor (a pass-through ward).

Two floor plans share these rooms and routes. In the `"regular"` one (the protocol's) both
corridors are 2.2 m wide all along, so corridor A past the first cross corridor has the
width and the door every 4 m to the north of its western part. In the
`"distinct"` one the middle block between the cross corridors is 1.2 m shallower on its
corridor-A side (rooms 3.4 m deep), so corridor A is 3.4 m wide from the first cross
corridor to the second: driving straight on at the training route's first corner senses
something the training drive never did.

Walls are zero-thickness line segments; the sonar (`sonar.cast`) and the collision test
treat them exactly, so thin walls are never missed.
"""

from __future__ import annotations

import numpy as np

WIDTH, HEIGHT = 40.0, 18.0
CORRIDOR_A = (11.4, 13.6)  # y range of the northern corridor
CORRIDOR_B = (4.6, 6.8)  # y range of the southern corridor
CROSS = ((12.0, 14.2), (28.0, 30.2))  # x ranges of the cross corridors
DOOR = 1.1

# Between the corridors: the x range of each middle block (split by the cross corridors),
# its room partitions, and per room the doors as (x centre, "A" and/or "B").
_MIDDLE_BLOCKS = ((0.0, 12.0), (14.2, 28.0), (30.2, WIDTH))
FLOOR_PLANS = ("regular", "distinct")
_WIDENED_A = 10.2  # "distinct": y of the middle block's corridor-A wall between the crossings
_MIDDLE_PARTITIONS = (4.0, 8.0, 18.8, 23.4, 35.1)
_MIDDLE_DOORS = (
    (2.0, "AB"),
    (6.0, "A"),
    (10.0, "B"),
    (16.5, "A"),
    (21.1, "B"),
    (25.7, "A"),
    (32.65, "B"),
    (37.55, "A"),
)
_NORTH_ROOM_WIDTH = 4.0  # ten rooms, doors in their middle
_SOUTH_ROOM_WIDTH = 5.0  # eight rooms, doors in their middle

# Corridor centre lines, where the routes run.
_YA = 0.5 * (CORRIDOR_A[0] + CORRIDOR_A[1])  # 12.5
_YB = 0.5 * (CORRIDOR_B[0] + CORRIDOR_B[1])  # 5.7
_XC = 0.5 * (CROSS[0][0] + CROSS[0][1])  # 13.1

# [ours] Routes, all from the same start at the west end of corridor A (upper left).
# "training": 11.6 m east, right into the cross corridor, 6.8 m south, left, 2.6 m east
# (21 m, two corners). "overlapping" follows it to the first corner (11.6 m), then
# keeps going east and turns left into a north room. "different" leaves at once: south
# through the pass-through ward, east along corridor B, right into a south room.
_ROUTES = {
    "training": ((1.5, _YA), (_XC, _YA), (_XC, _YB), (_XC + 2.6, _YB)),
    "overlapping": ((1.5, _YA), (18.0, _YA), (18.0, 15.8)),
    "different": ((1.5, _YA), (2.0, _YA), (2.0, _YB), (7.5, _YB), (7.5, 2.3)),
}


def _line_with_doors(fixed: float, start: float, end: float, doors, horizontal: bool):
    """Segments of the axis-aligned wall from `start` to `end` (at `fixed`), with a
    doorway of width DOOR centred on each of `doors`."""
    cuts = [start]
    for centre in sorted(doors):
        cuts += [centre - DOOR / 2, centre + DOOR / 2]
    cuts.append(end)
    segments = []
    for a, b in zip(cuts[::2], cuts[1::2]):
        segments.append((a, fixed, b, fixed) if horizontal else (fixed, a, fixed, b))
    return segments


def _corridor_a_side(x0: float, x1: float, floor_plan: str) -> float:
    """y of the corridor-A wall of the middle block from `x0` to `x1`."""
    between_crossings = (x0, x1) == (CROSS[0][1], CROSS[1][0])
    return _WIDENED_A if floor_plan == "distinct" and between_crossings else CORRIDOR_A[0]


def walls(floor_plan: str = "regular") -> np.ndarray:
    """All wall segments `[S, 4]` float32 as (x0, y0, x1, y1) in metres, of one of
    `FLOOR_PLANS`."""
    if floor_plan not in FLOOR_PLANS:
        raise ValueError(f"unknown floor plan {floor_plan!r} (known: {', '.join(FLOOR_PLANS)})")
    segs = [
        (0.0, 0.0, WIDTH, 0.0),
        (WIDTH, 0.0, WIDTH, HEIGHT),
        (WIDTH, HEIGHT, 0.0, HEIGHT),
        (0.0, HEIGHT, 0.0, 0.0),
    ]
    # North rooms: the wall along corridor A with one door per room, and partitions.
    n_north = int(round(WIDTH / _NORTH_ROOM_WIDTH))
    north_doors = [(i + 0.5) * _NORTH_ROOM_WIDTH for i in range(n_north)]
    segs += _line_with_doors(CORRIDOR_A[1], 0.0, WIDTH, north_doors, horizontal=True)
    segs += [
        (i * _NORTH_ROOM_WIDTH, CORRIDOR_A[1], i * _NORTH_ROOM_WIDTH, HEIGHT)
        for i in range(1, n_north)
    ]
    # South rooms likewise along corridor B.
    n_south = int(round(WIDTH / _SOUTH_ROOM_WIDTH))
    south_doors = [(i + 0.5) * _SOUTH_ROOM_WIDTH for i in range(n_south)]
    segs += _line_with_doors(CORRIDOR_B[0], 0.0, WIDTH, south_doors, horizontal=True)
    segs += [
        (i * _SOUTH_ROOM_WIDTH, 0.0, i * _SOUTH_ROOM_WIDTH, CORRIDOR_B[0])
        for i in range(1, n_south)
    ]
    # Middle blocks: walls along both corridors (with their doors), cross-corridor walls
    # and partitions, each up to its block's corridor-A wall.
    for x0, x1 in _MIDDLE_BLOCKS:
        top = _corridor_a_side(x0, x1, floor_plan)
        for y, side in ((top, "A"), (CORRIDOR_B[1], "B")):
            doors = [x for x, sides in _MIDDLE_DOORS if side in sides and x0 < x < x1]
            segs += _line_with_doors(y, x0, x1, doors, horizontal=True)
    for x in sorted({x for pair in CROSS for x in pair} | set(_MIDDLE_PARTITIONS)):
        block = next(b for b in _MIDDLE_BLOCKS if b[0] <= x <= b[1])
        segs.append((x, CORRIDOR_B[1], x, _corridor_a_side(*block, floor_plan)))
    return np.asarray(segs, dtype=np.float32)


def routes() -> dict[str, np.ndarray]:
    """The three routes as waypoints `[K, 2]` float32 (x, y) in metres; row 0 is the start."""
    return {name: np.asarray(points, dtype=np.float32) for name, points in _ROUTES.items()}


def route_length(route: np.ndarray) -> float:
    """Length in metres of the polyline through `route` `[K, 2]`."""
    return float(np.linalg.norm(np.diff(np.asarray(route, np.float64), axis=0), axis=1).sum())


def start_pose(route: np.ndarray) -> np.ndarray:
    """`[3]` float32 (x, y, heading): at the first waypoint, facing the first segment."""
    route = np.asarray(route, dtype=np.float64)
    dx, dy = route[1] - route[0]
    return np.array([route[0, 0], route[0, 1], np.arctan2(dy, dx)], dtype=np.float32)
