"""The 3-D scene: the lab (grid, bounds, planned path), the UGV, each UAV, the
formation references (eq. 5), the pure-pursuit target (eq. 22), raw mocap points and
fading trails.

Built once; a frame moves the existing nodes (positions and quaternions), nothing is
rebuilt per frame. World frame ENU, metres, radians; viser's scene is z-up and
right-handed like ENU and takes quaternions as ``wxyz`` like the rest of the project,
so nothing is converted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.adapters.viewer._util import Ring, yield_gil
from gcs.adapters.viewer.frame import Quat, Vec3, ViewerFrame

# Sizes (metres): a Quanser QCar's body and a QDrone-sized X frame.
UGV_BOX_M: Vec3 = (0.4, 0.2, 0.15)
_UAV_ROTOR_RADIUS_M = 0.065
_UAV_ARM_WIDTH_M = 0.02

TRAIL_S = 15.0
"""Trail length (s of mission clock)."""
TRAIL_SAMPLE_HZ = 10.0
_LAB_MARGIN_M = 0.5
_MARKER_POST_M = 0.25

_BACKGROUND_RGB = np.array([255.0, 255.0, 255.0])
UGV_RGB = (214, 69, 65)
UAV_RGB = (38, 110, 206)
UAV_FRONT_RGB = (240, 140, 40)
FORMATION_RGB = (46, 160, 67)
LOOKAHEAD_RGB = (230, 170, 0)
PATH_RGB = (80, 80, 80)
RAW_RGB = (150, 40, 160)


# --- pure geometry -----------------------------------------------------------------


def yaw_to_wxyz(yaw_rad: float) -> Quat:
    """Rotation about +z (ENU yaw, counter-clockwise from +x) as a ``wxyz`` quaternion."""
    h = 0.5 * yaw_rad
    return (math.cos(h), 0.0, 0.0, math.sin(h))


def _box(center: Vec3, size: Vec3, yaw_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    sx, sy, sz = (0.5 * s for s in size)
    v = np.array(
        [[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)],
        dtype=np.float64,
    )
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    v = v @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + np.asarray(center)
    # Vertex index = 4 z + 2 y + x (each 0/1); two triangles per side.
    f = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # bottom
            [4, 5, 6], [5, 7, 6],  # top
            [0, 1, 4], [1, 5, 4],  # -y
            [2, 6, 3], [3, 6, 7],  # +y
            [0, 4, 2], [2, 4, 6],  # -x
            [1, 3, 5], [3, 7, 5],  # +x
        ],
        dtype=np.int32,
    )  # fmt: skip
    return v, f


def _disc(center: Vec3, radius_m: float, thickness_m: float, n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ring = np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.zeros(n)], axis=1)
    h = 0.5 * thickness_m
    v = np.concatenate([ring - [0, 0, h], ring + [0, 0, h], [[0, 0, -h], [0, 0, h]]]) + np.asarray(center)
    lo, hi, cb, ct = 0, n, 2 * n, 2 * n + 1
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[cb, lo + j, lo + i], [ct, hi + i, hi + j], [lo + i, lo + j, hi + i], [lo + j, hi + j, hi + i]]
    return v, np.array(f, dtype=np.int32)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, base = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + base)
        base += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.int32)


def quadrotor_mesh(
    arm_length_m: float, *, rotor_radius_m: float = _UAV_ROTOR_RADIUS_M
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A simple X-frame quadrotor in its body frame (x forward, y left, z up).

    Returns ``{'frame': (vertices, faces), 'front_rotors': ..., 'rear_rotors': ...}``:
    the cross arms with a centre body, and the four rotor discs at the arm tips split
    front/rear so the heading can be shown by colour. Vertices in metres (float32),
    faces as vertex-index triples (int32).
    """
    a = arm_length_m
    arms = [_box((0.0, 0.0, 0.0), (2.0 * a, _UAV_ARM_WIDTH_M, 0.015), yaw) for yaw in (math.pi / 4, -math.pi / 4)]
    body = _box((0.0, 0.0, 0.0), (0.09, 0.06, 0.04))
    d = a / math.sqrt(2.0)
    z = 0.02
    front = [_disc((d, s * d, z), rotor_radius_m, 0.004) for s in (1.0, -1.0)]
    rear = [_disc((-d, s * d, z), rotor_radius_m, 0.004) for s in (1.0, -1.0)]
    return {"frame": _merge([*arms, body]), "front_rotors": _merge(front), "rear_rotors": _merge(rear)}


def lab_bounds(xs: np.ndarray, ys: np.ndarray, margin_m: float = _LAB_MARGIN_M) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the points, grown by a margin, on a 0.5 m grid."""

    def lo(v: float) -> float:
        return math.floor((v - margin_m) * 2.0) / 2.0

    def hi(v: float) -> float:
        return math.ceil((v + margin_m) * 2.0) / 2.0

    return lo(float(np.min(xs))), hi(float(np.max(xs))), lo(float(np.min(ys))), hi(float(np.max(ys)))


def fade_segments(points: np.ndarray, rgb: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Line segments through consecutive points, coloured from faint (oldest) to ``rgb``."""
    segs = np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)
    w = np.linspace(0.1, 1.0, len(points))[:, None]
    cols = (_BACKGROUND_RGB + w * (np.asarray(rgb, dtype=np.float64) - _BACKGROUND_RGB)).astype(np.uint8)
    return segs, np.stack([cols[:-1], cols[1:]], axis=1)


# --- the scene on the server -------------------------------------------------------


@dataclass(slots=True)
class _UavNodes:
    root: Any
    body: Any
    drop: Any
    formation: Any
    trail: Any
    trail_ring: Ring
    drop_h: float = 1.0


class Scene:
    """The scene's nodes on a viser server, moved by :meth:`render` and :meth:`push_trails`."""

    def __init__(self, server: Any, cfg: Any, station: Any) -> None:
        scene = server.scene
        self._scene = scene
        self._mesh = quadrotor_mesh(cfg.uav.airframe.arm_length_m)

        px = np.asarray(station.path.x_m, dtype=np.float64)
        py = np.asarray(station.path.y_m, dtype=np.float64)
        starts = [cfg.ugv.start_m, *(f.start_m for f in cfg.team.followers)]
        x0, x1, y0, y1 = lab_bounds(
            np.concatenate([px, [s[0] for s in starts]]), np.concatenate([py, [s[1] for s in starts]])
        )
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        self.lab_bounds_m = (x0, x1, y0, y1)

        span = max(x1 - x0, y1 - y0)
        # From the south, above; looking a little right of the centre, so the lab sits
        # in the part of the page the panel leaves free.
        server.initial_camera.position = (cx - 0.05 * span, cy - 0.8 * span, 0.62 * span)
        server.initial_camera.look_at = (cx + 0.12 * span, cy + 0.05 * span, 0.2)
        server.initial_camera.up = (0.0, 0.0, 1.0)

        # No shadow maps: they re-render the scene once more per frame, and the UAV's
        # drop line to the ground shows its height as well as a shadow would.
        scene.configure_default_lights(enabled=True, cast_shadow=False)

        # Static scene: grid, lab bounds, planned path.
        scene.add_grid(
            "/lab/grid", width=x1 - x0, height=y1 - y0, cell_size=0.25, section_size=1.0,
            position=(cx, cy, 0.0), shadow_opacity=0.0,
        )  # fmt: skip
        corners = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
        scene.add_line_segments(
            "/lab/bounds", np.stack([corners, np.roll(corners, -1, axis=0)], axis=1), (60, 60, 60),
            thickness=0.012,
        )  # fmt: skip
        path = np.stack([px, py, np.full_like(px, 0.002)], axis=1)
        scene.add_line_segments("/lab/path", np.stack([path[:-1], path[1:]], axis=1), PATH_RGB, thickness=0.02)

        # UGV: a frame at the rear axle; the box sits half a wheelbase ahead of it.
        wb = cfg.ugv.wheelbase_m
        self._ugv = scene.add_frame("/ugv", show_axes=False, visible=False)
        scene.add_box(
            "/ugv/body", UGV_RGB, UGV_BOX_M, position=(0.5 * wb, 0.0, 0.5 * UGV_BOX_M[2] + 0.02),
        )  # fmt: skip
        scene.add_arrows(
            "/ugv/heading", np.array([[[0.5 * wb, 0.0, UGV_BOX_M[2] + 0.04], [0.5 * wb + 0.35, 0.0, UGV_BOX_M[2] + 0.04]]]),
            (150, 20, 20), shaft_radius=0.012, head_radius=0.03, head_length=0.07,
        )  # fmt: skip
        scene.add_label("/ugv/label", cfg.ugv.name, position=(0.0, 0.0, 0.3))
        # The pursuit target is often within the car's length (L_d = k v + L_0): a marker
        # on a post, above the body, keeps it in sight.
        self._lookahead = scene.add_frame("/lookahead", show_axes=False, visible=False)
        scene.add_icosphere("/lookahead/marker", 0.035, LOOKAHEAD_RGB, subdivisions=2, position=(0.0, 0.0, _MARKER_POST_M))
        scene.add_line_segments(
            "/lookahead/post", np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, _MARKER_POST_M]]]), LOOKAHEAD_RGB, thickness=0.008
        )
        self._ugv_trail = scene.add_line_segments(
            "/trails/ugv", np.zeros((1, 2, 3)), UGV_RGB, thickness=0.015, visible=False
        )
        self._ugv_trail_ring = Ring(int(TRAIL_S * TRAIL_SAMPLE_HZ) + 1, 3)
        self._raw = scene.add_point_cloud(
            "/mocap/raw", np.zeros((1, 3), dtype=np.float32), RAW_RGB, point_size=0.025,
            point_shape="circle", precision="float32", visible=False,
        )  # fmt: skip
        self._raw_shown: tuple[Any, ...] | None = None
        self._last_trail_t = -math.inf
        self._last_t = -math.inf
        self.trails_dirty = False
        self._uavs: dict[str, _UavNodes] = {}
        for f in cfg.team.followers:
            self.ensure_uav(f.name)

    def ensure_uav(self, name: str) -> _UavNodes:
        nodes = self._uavs.get(name)
        if nodes is not None:
            return nodes
        scene = self._scene
        # Position and attitude on separate frames: the drop line to the ground hangs
        # from the position frame (scaled to the height), the body from the attitude one.
        root = scene.add_frame(f"/uav/{name}", show_axes=False, visible=False)
        body = scene.add_frame(f"/uav/{name}/body", show_axes=False)
        drop = scene.add_line_segments(
            f"/uav/{name}/drop", np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]]), (120, 140, 170), thickness=0.006
        )
        for part, rgb, opacity in (
            ("frame", (50, 50, 55), None),
            ("front_rotors", UAV_FRONT_RGB, 0.8),
            ("rear_rotors", UAV_RGB, 0.8),
        ):
            v, f = self._mesh[part]
            scene.add_mesh_simple(f"/uav/{name}/body/{part}", v, f, color=rgb, opacity=opacity, side="double", flat_shading=True)
        scene.add_label(f"/uav/{name}/label", name, position=(0.0, 0.0, 0.15))
        formation = scene.add_icosphere(
            f"/formation/{name}", 0.035, FORMATION_RGB, subdivisions=2, opacity=0.7, visible=False
        )
        trail = scene.add_line_segments(f"/trails/{name}", np.zeros((1, 2, 3)), UAV_RGB, thickness=0.015, visible=False)
        nodes = _UavNodes(
            root=root, body=body, drop=drop, formation=formation, trail=trail,
            trail_ring=Ring(int(TRAIL_S * TRAIL_SAMPLE_HZ) + 1, 4),
        )  # fmt: skip
        self._uavs[name] = nodes
        return nodes

    def render(self, f: ViewerFrame) -> None:
        """Move the vehicles and markers to the frame's poses."""
        if f.ugv is not None:
            x, y, yaw = f.ugv
            self._ugv.position = (x, y, 0.0)
            self._ugv.wxyz = yaw_to_wxyz(yaw)
        self._ugv.visible = f.ugv is not None
        yield_gil()
        if f.lookahead is not None:
            self._lookahead.position = (f.lookahead[0], f.lookahead[1], 0.0)
        self._lookahead.visible = f.lookahead is not None
        seen = set()
        for name, (pos, wxyz) in f.uavs.items():
            n = self.ensure_uav(name)
            n.root.position = pos
            n.body.wxyz = wxyz
            n.root.visible = True
            h = max(float(pos[2]), 1e-3)
            if abs(h - n.drop_h) > 0.005:
                n.drop_h = h
                n.drop.scale = (1.0, 1.0, h)
            yield_gil()
            seen.add(name)
        for name, n in self._uavs.items():
            if name not in seen:
                n.root.visible = False
            ref = f.formation.get(name)
            if ref is not None:
                n.formation.position = ref
            n.formation.visible = ref is not None
        yield_gil()
        raw = tuple(f.raw_mocap.values())
        if raw != self._raw_shown:
            self._raw_shown = raw
            if raw:
                self._raw.points = np.asarray(raw, dtype=np.float32).reshape(-1, 3)
            self._raw.visible = bool(raw)

    def sample_trails(self, f: ViewerFrame) -> None:
        """Keep trail points at ``TRAIL_SAMPLE_HZ`` of the mission clock; a clock that
        went back (a new run) starts the trails afresh."""
        t = f.t_s
        if not math.isfinite(t):
            return
        if t < self._last_t:
            self._ugv_trail_ring.clear()
            for n in self._uavs.values():
                n.trail_ring.clear()
            self._last_trail_t = -math.inf
        self._last_t = t
        if t - self._last_trail_t < 1.0 / TRAIL_SAMPLE_HZ - 1e-9:
            return
        self._last_trail_t = t
        if f.ugv is not None:
            self._ugv_trail_ring.append((t, f.ugv[0], f.ugv[1]))
        for name, (pos, _q) in f.uavs.items():
            self._uavs[name].trail_ring.append((t, pos[0], pos[1], pos[2]))
        self.trails_dirty = True

    def push_trails(self) -> None:
        """Send the last ``TRAIL_S`` seconds of every trail."""
        self.trails_dirty = False
        t_min = self._last_t - TRAIL_S
        rows = self._ugv_trail_ring.rows()
        rows = rows[rows[:, 0] >= t_min]
        if len(rows) >= 2:
            pts = np.column_stack([rows[:, 1], rows[:, 2], np.full(len(rows), 0.01)])
            segs, cols = fade_segments(pts, UGV_RGB)
            self._ugv_trail.points = segs
            self._ugv_trail.colors = cols
            self._ugv_trail.visible = True
        for n in self._uavs.values():
            rows = n.trail_ring.rows()
            rows = rows[rows[:, 0] >= t_min]
            if len(rows) >= 2:
                segs, cols = fade_segments(rows[:, 1:4], UAV_RGB)
                n.trail.points = segs
                n.trail.colors = cols
                n.trail.visible = True
            yield_gil()
