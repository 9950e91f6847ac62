"""Vectorised pinhole rendering of a textured box room.

Per-pixel ray directions are computed once; every frame rotates them into the world,
intersects them with the room's six planes (three candidate planes per ray, chosen by the
sign of each direction component) and with its furniture (sim/obstacles.py: the nearest hit
occludes what lies behind) and samples the surface's photograph, tiled at a fixed
physical scale. The mip level is picked from each pixel's footprint on the surface, so
apparent texture scale and detail change with distance as they do for a real camera.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.sim.config import SURFACES, SimConfig
from delfly_sim_bridge.sim.obstacles import Box, pixel_hits
from delfly_sim_bridge.sim.textures import load_texture, mip_pyramid

MIN_COS_INCIDENCE = 0.15  # limits blur at grazing angles (no anisotropic filtering)


class RenderError(SimBridgeError, ValueError):
    """The camera pose cannot be rendered (outside the room, not finite)."""


def ray_box_hit(
    origin: tuple[float, float, float],
    direction: tuple[float, float, float],
    size: tuple[float, float, float],
) -> tuple[int, float]:
    """Scalar reference: (surface index, distance along the unit ray) from inside the box.

    Used for the ground-truth range and the proximity sensor, and as the oracle the
    vectorised renderer is tested against.
    """
    norm = math.sqrt(sum(c * c for c in direction))
    if not norm > 0:
        raise RenderError('ray direction must be non-zero')
    best_t, best_surface = math.inf, -1
    for axis in range(3):
        d = direction[axis] / norm
        if d == 0:
            continue
        upper = d > 0
        bound = size[axis] if upper else 0.0
        t = (bound - origin[axis]) / d
        if t < best_t:
            best_t, best_surface = t, 2 * axis + int(upper)
    return best_surface, max(best_t, 0.0)


def camera_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """World-from-camera rotation for a FLU camera frame (x forward, y left, z up)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]], np.float64)
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]], np.float64)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]], np.float64)
    return rz @ ry @ rx


class RoomRenderer:
    """Renders HxWx3 uint8 RGB images of the room from a camera pose."""

    def __init__(self, config: SimConfig, textures: dict[str, np.ndarray] | None = None) -> None:
        self.config = config
        self.size = np.array([config.room_width, config.room_depth, config.room_height])
        w, h = config.image_width, config.image_height
        self.fx = (w / 2.0) / math.tan(math.radians(config.hfov_deg) / 2.0)
        self.fy = self.fx  # square pixels
        cols = np.arange(w) + 0.5 - w / 2.0
        rows = np.arange(h) + 0.5 - h / 2.0
        cc, rr = np.meshgrid(cols, rows)
        # Unnormalised: forward component 1, so a fronto-parallel wall at distance d is
        # hit at exactly t = d for every pixel.
        self.camera_rays = np.stack(
            [np.ones_like(cc), -cc / self.fx, -rr / self.fy], axis=-1
        ).reshape(-1, 3)
        self.ray_norms = np.linalg.norm(self.camera_rays, axis=1)
        self._build_texture_tables(textures or {})

    def _build_texture_tables(self, overrides: dict[str, np.ndarray]) -> None:
        cfg = self.config
        scales = [cfg.wall_texture_scale_m] * 4 + [
            cfg.floor_texture_scale_m,
            cfg.ceiling_texture_scale_m,
        ]
        pyramids = []
        for name in SURFACES:
            if name in overrides:
                texture = np.ascontiguousarray(overrides[name], dtype=np.uint8)
                if texture.ndim != 3 or texture.shape[2] != 3:
                    raise RenderError(f'texture override {name!r} must be HxWx3 uint8')
            else:
                texture = load_texture(cfg.textures.get(name, '#808080'))
            pyramids.append(mip_pyramid(texture))
        # The obstacles' surfaces follow the room's six: a box's four sides and its top, a
        # pillar's mantle, each box's five sharing one texture.
        self.obstacle_base: list[int] = []
        # The radius of a circle round each obstacle's footprint (the view culling in trace).
        self.obstacle_reach = [
            math.hypot(o.width, o.depth) / 2 if isinstance(o, Box) else o.radius
            for o in cfg.obstacles
        ]
        for obstacle in cfg.obstacles:
            self.obstacle_base.append(len(pyramids))
            pyramid = mip_pyramid(load_texture(obstacle.texture))
            faces = 5 if isinstance(obstacle, Box) else 1
            pyramids += [pyramid] * faces
            scales += [obstacle.texture_scale_m] * faces
        max_levels = max(len(p) for p in pyramids)
        shape = (len(pyramids), max_levels)
        self.level_count = np.array([len(p) for p in pyramids])
        self.level_offset = np.zeros(shape, dtype=np.int64)
        self.level_w = np.ones(shape, dtype=np.int64)
        self.level_h = np.ones(shape, dtype=np.int64)
        self.texel_w = np.ones(shape)
        self.texel_h = np.ones(shape)
        chunks: list[np.ndarray] = []
        offset = 0
        stored: dict[int, int] = {}  # id of a pyramid already stored -> its surface
        for s, pyramid in enumerate(pyramids):
            h0, w0 = pyramid[0].shape[:2]
            width_m = scales[s]
            height_m = scales[s] * h0 / w0
            first = stored.setdefault(id(pyramid), s)
            for lev in range(max_levels):
                img = pyramid[min(lev, len(pyramid) - 1)]
                lh, lw = img.shape[:2]
                self.level_w[s, lev], self.level_h[s, lev] = lw, lh
                self.texel_w[s, lev] = width_m / lw
                self.texel_h[s, lev] = height_m / lh
                if first != s:  # the same texture as an earlier surface: its texels
                    self.level_offset[s, lev] = self.level_offset[first, lev]
                    continue
                self.level_offset[s, lev] = offset
                if lev < len(pyramid):
                    chunks.append(img.reshape(-1, 3))
                    offset += lw * lh
                else:  # pad: reuse the smallest level's offset
                    self.level_offset[s, lev] = self.level_offset[s, len(pyramid) - 1]
        self.texels = np.concatenate(chunks, axis=0)
        self.base_texel = self.texel_w[:, 0].copy()
        wd, dp, ht = self.size
        # u = sign * P[axis] + offset, per surface (see SURFACES order); images upright
        u_axis, u_sign, u_off = (
            [1, 1, 0, 0, 0, 0],
            [1.0, -1.0, -1.0, 1.0, 1.0, 1.0],
            [0.0, dp, wd, 0.0, 0.0, 0.0],
        )
        v_axis, v_sign, v_off = (
            [2, 2, 2, 2, 1, 1],
            [-1.0, -1.0, -1.0, -1.0, 1.0, -1.0],
            [ht, ht, ht, ht, 0.0, dp],
        )
        normal_axis = [0, 0, 1, 1, 2, 2]
        pillar = [-1] * 6  # per surface: the index of its pillar in cfg.obstacles, or -1
        for index, obstacle in enumerate(cfg.obstacles):
            if isinstance(obstacle, Box):
                # Seen from outside: west side (viewer looks +x, right is -y), east, south,
                # north, and the top (north up).
                x0, y0, x1, y1 = obstacle.bounds()
                h = obstacle.height
                u_axis += [1, 1, 0, 0, 0]
                u_sign += [-1.0, 1.0, 1.0, -1.0, 1.0]
                u_off += [y1, -y0, -x0, x1, -x0]
                v_axis += [2, 2, 2, 2, 1]
                v_sign += [-1.0, -1.0, -1.0, -1.0, -1.0]
                v_off += [h, h, h, h, y1]
                normal_axis += [0, 0, 1, 1, 2]
                pillar += [-1] * 5
            else:  # the mantle: u along the circumference (pillar_uv), v down from the top
                u_axis.append(0)
                u_sign.append(1.0)
                u_off.append(0.0)
                v_axis.append(2)
                v_sign.append(-1.0)
                v_off.append(ht)
                normal_axis.append(0)
                pillar.append(index)
        self.u_axis, self.u_sign, self.u_off = np.array(u_axis), np.array(u_sign), np.array(u_off)
        self.v_axis, self.v_sign, self.v_off = np.array(v_axis), np.array(v_sign), np.array(v_off)
        self.normal_axis = np.array(normal_axis)
        self.pillar_of = np.array(pillar)

    def _check_pose(self, origin: np.ndarray) -> None:
        if not np.all(np.isfinite(origin)):
            raise RenderError(f'camera position {origin.tolist()} is not finite')
        if np.any(origin <= 0) or np.any(origin >= self.size):
            raise RenderError(f'camera position {origin.tolist()} is not inside the room')

    def trace(
        self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Intersect every pixel ray: (surface index, ray parameter t, hit points, world rays).

        t is along the unnormalised ray (forward component 1 in the camera frame).
        """
        origin = np.array([x, y, z], dtype=np.float64)
        self._check_pose(origin)
        rays = self.camera_rays @ camera_rotation(yaw, pitch, roll).T
        upper = rays > 0
        bounds = np.where(upper, self.size, 0.0)
        with np.errstate(divide='ignore', invalid='ignore'):
            t_axes = (bounds - origin) / rays
        t_axes[~np.isfinite(t_axes) | (rays == 0)] = np.inf
        axis = np.argmin(t_axes, axis=1)
        index = np.arange(len(axis))
        t = t_axes[index, axis]
        surface = 2 * axis + upper[index, axis]
        if self.config.obstacles:
            self._trace_obstacles(origin, rays, t, surface)
        points = origin + rays * t[:, None]
        return surface, t, points, rays

    def _trace_obstacles(
        self, origin: np.ndarray, rays: np.ndarray, t: np.ndarray, surface: np.ndarray
    ) -> None:
        """Let the obstacles occlude what the rays hit (t and surface updated in place).

        Only the rays whose horizontal direction points into an obstacle's bounding circle
        can meet it: each obstacle is intersected with those alone (most are out of view)."""
        flat = rays[:, :2]
        flat_norm = np.hypot(flat[:, 0], flat[:, 1])
        for base, obstacle, reach in zip(
            self.obstacle_base, self.config.obstacles, self.obstacle_reach, strict=True
        ):
            dx, dy = obstacle.x - origin[0], obstacle.y - origin[1]
            gap = math.hypot(dx, dy)
            if gap > reach:
                cos_limit = math.sqrt(1.0 - (reach / gap) ** 2)
                cosine = (flat[:, 0] * dx + flat[:, 1] * dy) / (np.maximum(flat_norm, 1e-12) * gap)
                index = np.flatnonzero((cosine >= cos_limit - 1e-9) | (flat_norm < 1e-9))
                if not index.size:
                    continue
            else:
                index = np.arange(len(rays))
            t_obstacle, face = pixel_hits(obstacle, origin, rays[index], self.config.room_height)
            closer = t_obstacle < t[index]
            t[index[closer]] = t_obstacle[closer]
            surface[index[closer]] = base + face[closer]

    def render(
        self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> NDArray[np.uint8]:
        """HxWx3 uint8 RGB image seen by a camera at (x, y, z) looking along yaw."""
        return self.render_with_points(x, y, z, yaw, pitch, roll)[0]

    def render_with_points(
        self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> tuple[NDArray[np.uint8], np.ndarray]:
        """The image and the (H*W, 3) world point each pixel sees (for light that varies
        across the room)."""
        surface, t, points, rays = self.trace(x, y, z, yaw, pitch, roll)
        index = np.arange(len(t))
        axis = self.normal_axis[surface]
        incidence = np.abs(rays[index, axis])
        u = self.u_sign[surface] * points[index, self.u_axis[surface]] + self.u_off[surface]
        on_pillar = self.pillar_of[surface] >= 0
        if on_pillar.any():
            incidence, u = self._pillar_uv(surface, points, rays, on_pillar, incidence, u)
        cos_term = np.maximum(incidence, MIN_COS_INCIDENCE * self.ray_norms)
        footprint = t / (self.fx * cos_term)
        with np.errstate(divide='ignore'):
            level_f = np.log2(np.maximum(footprint / self.base_texel[surface], 1e-9))
        level = np.clip(np.rint(level_f).astype(np.int64), 0, self.level_count[surface] - 1)
        v = self.v_sign[surface] * points[index, self.v_axis[surface]] + self.v_off[surface]
        lw = self.level_w[surface, level]
        lh = self.level_h[surface, level]
        col = np.floor(u / self.texel_w[surface, level]).astype(np.int64) % lw
        row = np.floor(v / self.texel_h[surface, level]).astype(np.int64) % lh
        flat = self.level_offset[surface, level] + row * lw + col
        cfg = self.config
        image: NDArray[np.uint8] = self.texels[flat].reshape(cfg.image_height, cfg.image_width, 3)
        return image, points

    def _pillar_uv(
        self,
        surface: np.ndarray,
        points: np.ndarray,
        rays: np.ndarray,
        on_pillar: np.ndarray,
        incidence: np.ndarray,
        u: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The pixels on a pillar: |ray . normal| (the mantle's normal is radial) and u, the
        arc length clockwise seen from above (left to right for a viewer outside)."""
        obstacles = self.config.obstacles
        which = self.pillar_of[surface[on_pillar]]
        centres = np.array([[obstacles[i].x, obstacles[i].y] for i in which]).reshape(-1, 2)
        radii = np.array([obstacles[i].radius for i in which])
        radial = points[on_pillar, :2] - centres
        normal = radial / np.maximum(np.linalg.norm(radial, axis=1), 1e-12)[:, None]
        incidence = incidence.copy()
        incidence[on_pillar] = np.abs(np.sum(rays[on_pillar, :2] * normal, axis=1))
        u = u.copy()
        u[on_pillar] = -radii * np.arctan2(radial[:, 1], radial[:, 0])
        return incidence, u

    def surface_map(
        self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel (surface index HxW, euclidean distance HxW): for tests and depth images."""
        surface, t, _, rays = self.trace(x, y, z, yaw, pitch, roll)
        cfg = self.config
        shape = (cfg.image_height, cfg.image_width)
        return surface.reshape(shape), (t * self.ray_norms).reshape(shape)
