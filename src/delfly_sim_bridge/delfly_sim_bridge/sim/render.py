"""Vectorised pinhole rendering of a textured box room.

Per-pixel ray directions are computed once; every frame rotates them into the world,
intersects them with the room's six planes (three candidate planes per ray, chosen by the
sign of each direction component) and samples the surface's photograph, tiled at a fixed
physical scale. The mip level is picked from each pixel's footprint on the surface, so
apparent texture scale and detail change with distance as they do for a real camera.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.sim.config import SURFACES, SimConfig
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
        max_levels = max(len(p) for p in pyramids)
        shape = (len(SURFACES), max_levels)
        self.level_count = np.array([len(p) for p in pyramids])
        self.level_offset = np.zeros(shape, dtype=np.int64)
        self.level_w = np.ones(shape, dtype=np.int64)
        self.level_h = np.ones(shape, dtype=np.int64)
        self.texel_w = np.ones(shape)
        self.texel_h = np.ones(shape)
        chunks: list[np.ndarray] = []
        offset = 0
        for s, pyramid in enumerate(pyramids):
            h0, w0 = pyramid[0].shape[:2]
            width_m = scales[s]
            height_m = scales[s] * h0 / w0
            for lev in range(max_levels):
                img = pyramid[min(lev, len(pyramid) - 1)]
                lh, lw = img.shape[:2]
                self.level_offset[s, lev] = offset
                self.level_w[s, lev], self.level_h[s, lev] = lw, lh
                self.texel_w[s, lev] = width_m / lw
                self.texel_h[s, lev] = height_m / lh
                if lev < len(pyramid):
                    chunks.append(img.reshape(-1, 3))
                    offset += lw * lh
                else:  # pad: reuse the smallest level's offset
                    self.level_offset[s, lev] = self.level_offset[s, len(pyramid) - 1]
        self.texels = np.concatenate(chunks, axis=0)
        self.base_texel = self.texel_w[:, 0].copy()
        wd, dp, ht = self.size
        # u = sign * P[axis] + offset, per surface (see SURFACES order); images upright
        self.u_axis = np.array([1, 1, 0, 0, 0, 0])
        self.u_sign = np.array([1.0, -1.0, -1.0, 1.0, 1.0, 1.0])
        self.u_off = np.array([0.0, dp, wd, 0.0, 0.0, 0.0])
        self.v_axis = np.array([2, 2, 2, 2, 1, 1])
        self.v_sign = np.array([-1.0, -1.0, -1.0, -1.0, 1.0, -1.0])
        self.v_off = np.array([ht, ht, ht, ht, 0.0, dp])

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
        points = origin + rays * t[:, None]
        return surface, t, points, rays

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
        axis = surface // 2
        cos_term = np.maximum(np.abs(rays[index, axis]), MIN_COS_INCIDENCE * self.ray_norms)
        footprint = t / (self.fx * cos_term)
        with np.errstate(divide='ignore'):
            level_f = np.log2(np.maximum(footprint / self.base_texel[surface], 1e-9))
        level = np.clip(np.rint(level_f).astype(np.int64), 0, self.level_count[surface] - 1)
        u = self.u_sign[surface] * points[index, self.u_axis[surface]] + self.u_off[surface]
        v = self.v_sign[surface] * points[index, self.v_axis[surface]] + self.v_off[surface]
        lw = self.level_w[surface, level]
        lh = self.level_h[surface, level]
        col = np.floor(u / self.texel_w[surface, level]).astype(np.int64) % lw
        row = np.floor(v / self.texel_h[surface, level]).astype(np.int64) % lh
        flat = self.level_offset[surface, level] + row * lw + col
        cfg = self.config
        image: NDArray[np.uint8] = self.texels[flat].reshape(cfg.image_height, cfg.image_width, 3)
        return image, points

    def surface_map(
        self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel (surface index HxW, euclidean distance HxW): for tests and depth images."""
        surface, t, _, rays = self.trace(x, y, z, yaw, pitch, roll)
        cfg = self.config
        shape = (cfg.image_height, cfg.image_width)
        return surface.reshape(shape), (t * self.ray_norms).reshape(shape)
