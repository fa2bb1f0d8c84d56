"""A procedural day/night driving world with exact depth, intrinsics and poses.

The renderer is a vectorised ray caster over analytic primitives: the road plane ``y = 0``
plus axis-aligned boxes (sidewalks, gardens, buildings, streetlights, trees, parked and
moving cars). Each visible box face is intersected only inside its projected screen
rectangle, so the cost follows covered area rather than primitive count.

Conventions:
- World frame: x right, y DOWN, z forward along the street, so an unrotated camera has
  OpenCV axes. The ground is ``y = 0``; heights are negative y.
- Pixel ``(u, v)`` is the centre of column ``u`` and row ``v`` (as ``dasp.geometry``); the
  principal point is the image centre ``((W-1)/2, (H-1)/2)``; fx = fy from ``fov_deg``.
- Depth is the camera z-depth in metres (Monodepth2's), 0 where nothing was measured: sky
  and anything beyond ``max_depth`` (as a range-limited sensor would report).
- Textures are anchored to each primitive (world coordinates, or the car's frame for cars),
  so a surface looks the same from frame to frame; mip levels avoid shimmer far away.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pipeline.sources.synthetic_config import Domain, Split, SyntheticConfig


@dataclass
class RenderedSequence:
    """One rendered video: frames, depth and geometry (all at cfg.height x cfg.width)."""

    name: str
    domain: str
    frames: np.ndarray  # N x H x W x 3 uint8 RGB
    depths: np.ndarray  # N x H x W float32, metres, 0 = no measurement
    K: np.ndarray  # 3 x 3 float64, pixels
    poses: np.ndarray  # N x 4 x 4 float64, camera-to-world
    timestamps: np.ndarray  # N float64 seconds
    dynamic: np.ndarray  # N x H x W bool, pixels on moving cars
    car_positions: np.ndarray  # N x C x 3 world centres of the moving cars


# --------------------------------------------------------------------------------------
# Camera


def intrinsics(cfg: SyntheticConfig) -> np.ndarray:
    """K (3x3, pixels) at the stored size."""
    f = (cfg.width / 2.0) / math.tan(math.radians(cfg.fov_deg) / 2.0)
    return np.array(
        [[f, 0.0, (cfg.width - 1) / 2.0], [0.0, f, (cfg.height - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=np.float64
    )


def _rotation(yaw: float, pitch: float) -> np.ndarray:
    """Camera-to-world rotation: yaw about world y (positive turns right), then pitch (positive looks up)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    r_yaw = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    return r_yaw @ r_pitch


# --------------------------------------------------------------------------------------
# Textures: one greyscale albedo-modulation map per material, plus an emission mask,
# each pre-blurred into mip levels of the same size so that one flat gather samples any level.

_TEX_N = 256
_TEX_LEVELS = 7
(
    MAT_ROAD,
    MAT_PAVING,
    MAT_BRICK,
    MAT_PLASTER,
    MAT_METAL,
    MAT_GLASS,
    MAT_FOLIAGE,
    MAT_BARK,
    MAT_GRASS,
    MAT_LAMP,
    MAT_TYRE,
) = range(11)
# Metres per texel. The road's 11.52 m tile spans the carriageway so its markings line up.
_TEXEL = np.array([0.045, 0.02, 0.05, 0.05, 0.02, 0.02, 0.03, 0.015, 0.03, 0.02, 0.02], np.float32)
ROAD_HALF_WIDTH = 5.5  # two 3.5 m lanes plus a 2 m parking strip each side
LANE_X = -1.75  # ego lane centre: left-hand traffic, as in Oxford


def _fractal(rng: np.random.Generator, beta: float) -> np.ndarray:
    """Periodic 1/f^beta noise, zero mean, unit std (tiles seamlessly)."""
    n = _TEX_N
    f = np.fft.fftfreq(n)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    f2[0, 0] = 1.0
    spec = np.fft.fft2(rng.standard_normal((n, n))) * f2 ** (-beta / 2.0)
    spec[0, 0] = 0.0
    x = np.fft.ifft2(spec).real
    return (x / x.std()).astype(np.float32)


def _cells(rng: np.random.Generator, cell: int, lo: float, hi: float) -> np.ndarray:
    """Per-cell random values on a cell x cell grid, expanded to texels."""
    k = _TEX_N // cell
    return np.kron(rng.uniform(lo, hi, (k, k)), np.ones((cell, cell))).astype(np.float32)


def _facade(rng: np.random.Generator, brick: bool) -> tuple[np.ndarray, np.ndarray]:
    n = _TEX_N
    r, c = np.mgrid[0:n, 0:n]  # row = height / texel, col = along-facade / texel
    if brick:
        course = (r // 3) % 2
        joint_v = ((c + course * 3) % 6) == 0
        joint_h = (r % 3) == 0
        bricks = _cells(rng, 1, 0.85, 1.15)
        wall = np.where(joint_v | joint_h, 0.72, 1.0) * (0.85 + 0.15 * bricks[(r // 3) % n, ((c + course * 3) // 6) % n])
        wall = wall + 0.06 * _fractal(rng, 1.2)
        w0, w1, h0, h1 = 18, 46, 18, 54
    else:
        wall = 1.0 + 0.05 * _fractal(rng, 1.0) + 0.08 * _fractal(rng, 2.2)
        wall = np.where((r % 64) < 3, 0.8, wall)  # floor band
        w0, w1, h0, h1 = 20, 44, 16, 50
    wr, wc = r % 64, c % 64
    frame = (wc >= w0 - 2) & (wc < w1 + 2) & (wr >= h0 - 2) & (wr < h1 + 2)
    glass = (wc >= w0) & (wc < w1) & (wr >= h0) & (wr < h1)
    mullion = glass & ((wc == (w0 + w1) // 2) | (wr == (h0 + h1) // 2 + 4))
    refl = 0.3 + 0.15 * np.clip(_fractal(rng, 2.5), -1.5, 1.5) + 0.1 * (wr - h0) / (h1 - h0)
    tex = np.where(frame, 1.5, wall)
    tex = np.where(glass, refl, tex)
    tex = np.where(mullion, 1.3, tex)
    tex = np.where((wr == h0 - 3) & (wc >= w0 - 3) & (wc < w1 + 3), 0.45, tex)  # sill shadow
    lit = rng.uniform(size=(n // 64, n // 64)) < 0.22
    lit_t = np.kron(lit, np.ones((64, 64))).astype(bool)
    emis = np.where(glass & ~mullion & lit_t, 1.0, 0.0) * (0.8 + 0.2 * (wr - h0) / (h1 - h0))
    return tex.astype(np.float32), emis.astype(np.float32)


@lru_cache(maxsize=1)
def _textures() -> np.ndarray:
    """Texture atlas, float32 rows x cols x 2 (albedo modulation, night emission mask)."""
    rng = np.random.default_rng(20240607)  # textures are part of the fixed look of the world
    n = _TEX_N
    r, c = np.mgrid[0:n, 0:n]
    base = []
    emis = []
    # Road: asphalt grain + patches, lane markings baked in (u = x, v = z).
    xw = np.where(c < n // 2, c, c - n) * _TEXEL[MAT_ROAD]
    zw = r * _TEXEL[MAT_ROAD]
    asphalt = 1.0 + 0.16 * _fractal(rng, 0.7) + 0.12 * _fractal(rng, 1.8)
    centre = (np.abs(xw) < 0.07) & ((zw % 5.76) < 2.6)
    edge = np.abs(np.abs(xw) - 3.5) < 0.06
    marks = (centre | edge).astype(np.float32)
    base.append(asphalt * (1 - marks) + marks * (3.2 + 0.3 * _fractal(rng, 1.0)))
    emis.append(np.zeros((n, n)))
    # Paving slabs of 0.64 m.
    slab = _cells(rng, 32, 0.8, 1.2)
    joints = ((r % 32) < 1) | ((c % 32) < 1)
    base.append(np.where(joints, 0.55, slab + 0.08 * _fractal(rng, 1.0)))
    emis.append(np.zeros((n, n)))
    for brick in (True, False):
        t, e = _facade(rng, brick)
        base.append(t)
        emis.append(e)
    base.append(1.0 + 0.06 * _fractal(rng, 1.5) + 0.04 * np.sin(c * 0.7))  # metal: brushed streaks
    emis.append(np.zeros((n, n)))
    base.append(0.5 + 0.25 * _fractal(rng, 2.4))  # glass: smooth reflections
    emis.append(np.zeros((n, n)))
    leaves = _fractal(rng, 1.1)
    base.append(np.where(leaves > 0.3, 1.35, 0.65) + 0.15 * _fractal(rng, 0.5))  # foliage clumps
    emis.append(np.zeros((n, n)))
    base.append(1.0 + 0.25 * np.sin(c * 0.9 + 2.0 * _fractal(rng, 2.0)) + 0.1 * _fractal(rng, 0.8))  # bark
    emis.append(np.zeros((n, n)))
    base.append(1.0 + 0.2 * _fractal(rng, 0.6) + 0.1 * _fractal(rng, 1.6))  # grass / gravel
    emis.append(np.zeros((n, n)))
    base.append(np.ones((n, n)))  # lamp glass: uniform, its emission is the point
    emis.append(np.ones((n, n)))
    base.append(0.6 + 0.1 * _fractal(rng, 1.0))  # tyres / underbody
    emis.append(np.zeros((n, n)))
    levels = [0.0] + [0.5 * 2.0**lv for lv in range(1, _TEX_LEVELS)]
    # Atlas: material m, level l at rows m*(N+2).., cols l*(N+2)..; a one-texel wrapped border
    # lets cv2.remap's bilinear taps cross the tile edge as if the tile repeated.
    step = n + 2
    atlas = np.zeros((len(base) * step, _TEX_LEVELS * step, 2), np.float32)
    fy, fx = np.fft.fftfreq(n)[:, None], np.fft.rfftfreq(n)[None, :]
    kernels = [np.exp(-2.0 * (math.pi * s) ** 2 * (fy**2 + fx**2)) for s in levels]
    for m, (b, e) in enumerate(zip(base, emis, strict=True)):
        for ch, img in enumerate((np.clip(b, 0.05, None), e)):
            if not np.any(img):
                continue
            spec = np.fft.rfft2(img)
            for lv, g in enumerate(kernels):
                tile = img if lv == 0 else np.fft.irfft2(spec * g, s=img.shape)
                atlas[m * step : (m + 1) * step, lv * step : (lv + 1) * step, ch] = np.pad(tile, 1, mode="wrap")
    return atlas


# --------------------------------------------------------------------------------------
# World

# Per-primitive attribute rows of _World.attr (K x P).
_A_OFF = slice(0, 3)  # texture anchor subtracted from the hit point
_A_TINT = slice(3, 6)  # linear albedo colour
_A_EMIS = slice(6, 9)  # night emission colour x intensity
_A_MAT = 9
_A_DYN = 10
_NUM_ATTR = 11

# Car parts in the car frame (x right, y down, z along heading), see _car_parts.
_CAR_LEN = 4.3


class _BoxList:
    def __init__(self) -> None:
        self.lo: list = []
        self.hi: list = []
        self.attr: list = []

    def add(self, lo, hi, mat, tint, off=(0.0, 0.0, 0.0), emis=(0.0, 0.0, 0.0), dyn=0.0) -> None:
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        self.lo.append(np.minimum(lo, hi))
        self.hi.append(np.maximum(lo, hi))
        self.attr.append([*off, *tint, *emis, mat, dyn])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.lo:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((_NUM_ATTR, 0), np.float32)
        return np.array(self.lo), np.array(self.hi), np.array(self.attr, np.float32).T.copy()


def _car_parts(boxes: _BoxList, rng: np.random.Generator, x: float, z: float, heading: float, dyn: float,
               lights: bool) -> None:
    """A car centred at (x, 0, z) facing +z (heading 1) or -z (heading -1)."""
    paint = np.array([rng.uniform(0.05, 0.7), rng.uniform(0.05, 0.6), rng.uniform(0.05, 0.7)])
    if rng.uniform() < 0.3:
        paint = np.full(3, rng.uniform(0.05, 0.75))
    off = (x + rng.uniform(0, 50), 0.0, z + rng.uniform(0, 50))
    h = heading
    boxes.add((x - 0.9, -1.05, z - 2.15), (x + 0.9, -0.3, z + 2.15), MAT_METAL, paint, off, dyn=dyn)
    boxes.add((x - 0.8, -1.5, z - 1.2 * h), (x + 0.8, -1.05, z + 0.9 * h), MAT_GLASS, (0.25, 0.27, 0.3), off, dyn=dyn)
    boxes.add((x - 0.85, -0.3, z - 1.75), (x + 0.85, 0.0, z + 1.75), MAT_TYRE, (0.04, 0.04, 0.045), off, dyn=dyn)
    if lights:
        front, back = z + 2.15 * h, z - 2.15 * h
        for sx in (-1.0, 1.0):
            boxes.add((x + sx * 0.5, -0.85, front), (x + sx * 0.85, -0.7, front + 0.05 * h), MAT_LAMP,
                      (0.9, 0.9, 0.85), off, emis=(60.0, 58.0, 50.0), dyn=dyn)
            boxes.add((x + sx * 0.55, -0.95, back), (x + sx * 0.85, -0.8, back - 0.05 * h), MAT_LAMP,
                      (0.6, 0.05, 0.04), off, emis=(12.0, 0.6, 0.3), dyn=dyn)


@dataclass
class _World:
    static_lo: np.ndarray
    static_hi: np.ndarray
    static_attr: np.ndarray
    car_lo: np.ndarray  # parts relative to the car's start, M x 3
    car_hi: np.ndarray
    car_attr: np.ndarray
    car_of_part: np.ndarray  # M, index into cars
    car_start: np.ndarray  # C x 3
    car_velocity: np.ndarray  # C x 3
    street_lights: np.ndarray  # L x 3 positions of the light centres
    street_light_colour: np.ndarray
    speed: float
    traj: dict
    sun: np.ndarray  # unit vector towards the sun
    sky_horizon: np.ndarray
    sky_zenith: np.ndarray


def _build_world(cfg: SyntheticConfig, rng: np.random.Generator, n_frames: int) -> _World:
    speed = max(0.0, cfg.speed + rng.uniform(-cfg.speed_jitter, cfg.speed_jitter))
    duration = n_frames / cfg.fps
    z_lo, z_hi = -30.0, speed * duration + cfg.render_distance + 20.0
    b = _BoxList()
    b.add((-1e4, 0.0, -1e4), (1e4, 0.0, 1e4), MAT_ROAD, (0.16, 0.16, 0.17))  # the road plane, prim 0
    sidewalk_w = rng.uniform(2.2, 4.0)
    pave_tint = np.array([0.42, 0.40, 0.37]) * rng.uniform(0.85, 1.15)
    facade_palette = np.array(
        [[0.45, 0.22, 0.15], [0.55, 0.45, 0.35], [0.7, 0.68, 0.6], [0.35, 0.33, 0.32], [0.6, 0.5, 0.3], [0.5, 0.55, 0.6]]
    )
    for side in (-1.0, 1.0):
        kerb = ROAD_HALF_WIDTH
        outer = kerb + sidewalk_w
        z = z_lo
        while z < z_hi:
            length = rng.uniform(8.0, 26.0)
            z1 = z + length
            setback = 0.0 if rng.uniform() < 0.45 else rng.uniform(1.0, 6.0)
            gap = rng.uniform(2.0, 5.0) if rng.uniform() < 0.25 else 0.0
            toff = (rng.uniform(0, 100), 0.0, rng.uniform(0, 100))
            b.add((side * kerb, -0.15, z), (side * outer, 0.0, z1), MAT_PAVING, pave_tint, (0.0, 0.0, 0.0))
            front = outer + setback
            if setback > 0 or gap > 0:
                b.add((side * outer, -0.1, z), (side * (front + 14.0), 0.0, z1), MAT_GRASS,
                      np.array([0.12, 0.2, 0.07]) if rng.uniform() < 0.6 else np.array([0.3, 0.28, 0.25]), toff)
            mat = MAT_BRICK if rng.uniform() < 0.5 else MAT_PLASTER
            tint = facade_palette[rng.integers(len(facade_palette))] * rng.uniform(0.8, 1.15)
            height = rng.uniform(5.0, 20.0)
            b.add((side * front, -height, z + gap), (side * (front + 12.0), -0.1, z1), mat, tint,
                  (0.0, 0.0, rng.uniform(0, 100)), emis=(0.5, 0.38, 0.2))
            if gap > 0:  # an alley: a deeper building closes the view
                b.add((side * (front + 12.0), -rng.uniform(6.0, 15.0), z), (side * (front + 24.0), -0.1, z + gap + 1.0),
                      mat, tint * 0.8, (0.0, 0.0, rng.uniform(0, 100)), emis=(0.5, 0.38, 0.2))
            z = z1
        # Streetlights: pole, and a head reaching over the road; the light sits under the head.
    lights = []
    spacing = rng.uniform(20.0, 32.0)
    z = z_lo + rng.uniform(0, spacing)
    side = -1.0 if rng.uniform() < 0.5 else 1.0
    while z < z_hi:
        px = side * (ROAD_HALF_WIDTH + 0.45)
        height = rng.uniform(6.5, 8.0)
        b.add((px - 0.09, -height, z - 0.09), (px + 0.09, -0.15, z + 0.09), MAT_METAL, (0.3, 0.3, 0.32), (0, 0, z))
        hx = px - side * 2.6
        b.add((px, -height - 0.25, z - 0.22), (hx, -height, z + 0.22), MAT_METAL, (0.25, 0.25, 0.27), (0, 0, z))
        lx0 = px - side * 2.3
        b.add((lx0, -height + 0.02, z - 0.16), (lx0 + side * 0.9, -height, z + 0.16), MAT_LAMP, (0.8, 0.8, 0.75),
              emis=(40.0, 34.0, 24.0))
        lights.append((lx0 + side * 0.45, -height + 0.15, z))
        z += spacing * rng.uniform(0.9, 1.1)
        side = -side if rng.uniform() < 0.7 else side
    # Trees on the outer sidewalk.
    for side in (-1.0, 1.0):
        z = z_lo + rng.uniform(0, 10)
        while z < z_hi:
            if rng.uniform() < 0.6:
                tx = side * (ROAD_HALF_WIDTH + sidewalk_w - 0.8)
                trunk = rng.uniform(2.0, 3.0)
                b.add((tx - 0.15, -trunk, z - 0.15), (tx + 0.15, -0.15, z + 0.15), MAT_BARK, (0.2, 0.14, 0.09), (0, 0, z))
                w = rng.uniform(1.2, 1.9)
                top = trunk + rng.uniform(2.0, 3.5)
                green = np.array([0.08, 0.18, 0.05]) * rng.uniform(0.7, 1.4)
                b.add((tx - w, -top, z - w), (tx + w, -trunk + 0.3, z + w), MAT_FOLIAGE, green, (rng.uniform(0, 50), 0, z))
                b.add((tx - 0.6 * w, -top - 0.8, z - 0.6 * w), (tx + 0.6 * w, -top, z + 0.6 * w), MAT_FOLIAGE, green * 1.1,
                      (rng.uniform(0, 50), 0, z))
            z += rng.uniform(9.0, 22.0)
        # Parked cars in the parking strip, and the odd bin or box on the kerb.
        z = z_lo + rng.uniform(0, 6)
        while z < z_hi:
            if rng.uniform() < cfg.parked_car_probability:
                _car_parts(b, rng, side * (ROAD_HALF_WIDTH - 1.0), z + 2.2, side, 0.0, lights=False)
                z += _CAR_LEN + rng.uniform(0.8, 3.0)
            else:
                if rng.uniform() < 0.3:
                    bx = side * (ROAD_HALF_WIDTH + 0.9)
                    s = rng.uniform(0.4, 0.8)
                    b.add((bx - s / 2, -rng.uniform(0.9, 1.3), z), (bx + s / 2, -0.15, z + s), MAT_METAL,
                          rng.uniform(0.05, 0.4, 3), (0, 0, z))
                z += rng.uniform(4.0, 12.0)
    static_lo, static_hi, static_attr = b.arrays()

    # Moving cars: alternately oncoming (right lane) and ahead in the ego lane, kept clear of the ego car.
    cars = _BoxList()
    starts, vels, part_car = [], [], []
    ahead_z = 12.0
    for k in range(cfg.num_moving_cars):
        if k % 2 == 0:
            v = -rng.uniform(7.0, 11.0)
            z0 = rng.uniform(15.0, 40.0 + duration * (speed - v))
            x0, heading = -LANE_X, -1.0
        else:
            ahead_z += rng.uniform(6.0, 25.0)
            z0 = ahead_z
            ahead_z += _CAR_LEN
            v = speed + rng.uniform(-0.5, 1.5)
            x0, heading = LANE_X, 1.0
        n_before = len(cars.lo)
        _car_parts(cars, rng, 0.0, 0.0, heading, 1.0, lights=True)
        part_car += [k] * (len(cars.lo) - n_before)
        starts.append((x0, 0.0, z0))
        vels.append((0.0, 0.0, v))
    car_lo, car_hi, car_attr = cars.arrays()
    car_start = np.array(starts, np.float64).reshape(-1, 3)

    sun_az = rng.uniform(-1.2, 1.2)
    sun_el = rng.uniform(0.35, 0.9)
    sun = np.array([math.sin(sun_az) * math.cos(sun_el), -math.sin(sun_el), math.cos(sun_az) * math.cos(sun_el)])
    traj = {
        "lat_period": rng.uniform(5.0, 10.0),
        "lat_phase": rng.uniform(0, 2 * math.pi),
        "yaw_period": rng.uniform(4.0, 9.0),
        "yaw_phase": rng.uniform(0, 2 * math.pi),
        "pitch_period": rng.uniform(0.8, 2.0),
        "pitch_phase": rng.uniform(0, 2 * math.pi),
    }
    sodium = rng.uniform() < 0.5
    return _World(
        static_lo=static_lo,
        static_hi=static_hi,
        static_attr=static_attr,
        car_lo=car_lo,
        car_hi=car_hi,
        car_attr=car_attr,
        car_of_part=np.array(part_car, np.int64),
        car_start=car_start,
        car_velocity=np.array(vels, np.float64).reshape(-1, 3),
        street_lights=np.array(lights, np.float64).reshape(-1, 3),
        street_light_colour=np.array([1.0, 0.62, 0.28]) if sodium else np.array([0.95, 0.95, 1.0]),
        speed=speed,
        traj=traj,
        sun=sun,
        sky_horizon=np.array([0.75, 0.82, 0.9]) * rng.uniform(0.9, 1.1),
        sky_zenith=np.array([0.25, 0.42, 0.8]) * rng.uniform(0.85, 1.1),
    )


def _ego_pose(cfg: SyntheticConfig, world: _World, t: float) -> np.ndarray:
    """Camera-to-world 4x4 at time t: forward at the sequence speed, weaving within the lane."""
    tr = world.traj
    w_lat = 2 * math.pi / tr["lat_period"]
    x = LANE_X + cfg.lateral_amplitude * math.sin(w_lat * t + tr["lat_phase"])
    dx = cfg.lateral_amplitude * w_lat * math.cos(w_lat * t + tr["lat_phase"])
    z = world.speed * t
    yaw = math.atan2(dx, max(world.speed, 1e-3)) if world.speed > 0 else 0.0
    yaw += math.radians(cfg.yaw_amplitude_deg) * math.sin(2 * math.pi * t / tr["yaw_period"] + tr["yaw_phase"])
    pitch = math.radians(cfg.pitch_amplitude_deg) * math.sin(2 * math.pi * t / tr["pitch_period"] + tr["pitch_phase"])
    pose = np.eye(4)
    pose[:3, :3] = _rotation(yaw, pitch)
    pose[:3, 3] = (x, -cfg.camera_height, z)
    return pose


# --------------------------------------------------------------------------------------
# Rasterising faces: screen rectangles of box faces, clipped at the near plane.

_NEAR = 0.05
_OTHER = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
_OTHER_ARR = np.array([[1, 2], [0, 2], [0, 1]])
_QUAD = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
# Faces covering fewer pixels than this are intersected together in one flat pass: below it,
# numpy's per-call overhead costs more than the extra gathers of the flat pass.
_SMALL_FACE = 600


@dataclass
class _Rects:
    """Camera-facing box faces with a non-empty screen rectangle [v0, v1) x [u0, u1)."""

    box: np.ndarray
    axis: np.ndarray
    side: np.ndarray
    plane: np.ndarray
    v0: np.ndarray
    v1: np.ndarray
    u0: np.ndarray
    u1: np.ndarray
    zmin: np.ndarray  # nearest camera z-depth on the face (after near clipping)


def _face_rects(lo: np.ndarray, hi: np.ndarray, o: np.ndarray, R: np.ndarray, K: np.ndarray, height: int,
                width: int) -> _Rects:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    parts = []
    for a in range(3):
        b1, b2 = _OTHER[a]
        for side in (0, 1):
            idx = np.nonzero((o[a] < lo[:, a]) if side == 0 else (o[a] > hi[:, a]))[0]
            if idx.size == 0:
                continue
            plane = (lo if side == 0 else hi)[idx, a]
            corners = np.empty((idx.size, 4, 3))
            corners[:, :, a] = plane[:, None]
            corners[:, :, b1] = np.stack([lo[idx, b1], hi[idx, b1]], 1)[:, _QUAD[:, 0]]
            corners[:, :, b2] = np.stack([lo[idx, b2], hi[idx, b2]], 1)[:, _QUAD[:, 1]]
            p = (corners - o) @ R  # world -> camera, R^T (X - o) in row-vector form
            q = np.roll(p, -1, axis=1)
            zp, zq = p[..., 2], q[..., 2]
            cross = (zp >= _NEAR) != (zq >= _NEAR)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(cross, (_NEAR - zp) / (zq - zp), 0.0)
            pts = np.concatenate([p, p + (q - p) * s[..., None]], 1)
            ok = np.concatenate([zp >= _NEAR, cross], 1)
            anyok = ok.any(1)
            z = np.where(ok, np.maximum(pts[..., 2], _NEAR), 1.0)
            u = fx * pts[..., 0] / z + cx
            v = fy * pts[..., 1] / z + cy
            big = np.inf
            u0 = np.floor(np.where(ok, u, big).min(1))
            u1 = np.ceil(np.where(ok, u, -big).max(1)) + 1
            v0 = np.floor(np.where(ok, v, big).min(1))
            v1 = np.ceil(np.where(ok, v, -big).max(1)) + 1
            zmin = np.where(ok, z, big).min(1)
            with np.errstate(invalid="ignore"):
                u0 = np.clip(np.nan_to_num(u0, posinf=width), 0, width).astype(np.int64)
                u1 = np.clip(np.nan_to_num(u1, neginf=0), 0, width).astype(np.int64)
                v0 = np.clip(np.nan_to_num(v0, posinf=height), 0, height).astype(np.int64)
                v1 = np.clip(np.nan_to_num(v1, neginf=0), 0, height).astype(np.int64)
            keep = anyok & (u1 > u0) & (v1 > v0)
            k = keep.sum()
            parts.append((idx[keep], np.full(k, a), np.full(k, side), plane[keep], v0[keep], v1[keep], u0[keep],
                          u1[keep], zmin[keep]))
    if not parts:
        e = np.zeros(0, np.int64)
        return _Rects(e, e, e, np.zeros(0), e, e, e, e, np.zeros(0))
    return _Rects(*(np.concatenate(c) for c in zip(*parts, strict=True)))


_BOX_EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]])
_BOX_CORNERS = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], bool)


def _box_rect(lo, hi, o, R, K, height, width) -> tuple[int, int, int, int] | None:
    """Screen rectangle (v0, v1, u0, u1) covering a box (clipped at the near plane), or None."""
    if np.all((o >= lo) & (o <= hi)):
        return 0, height, 0, width
    cam = (np.where(_BOX_CORNERS, hi, lo) - o) @ R
    z = cam[:, 2]
    front = z >= _NEAR
    if not front.any():
        return None
    pts = [cam[front]]
    p, q = cam[_BOX_EDGES[:, 0]], cam[_BOX_EDGES[:, 1]]
    cross = (p[:, 2] >= _NEAR) != (q[:, 2] >= _NEAR)
    if cross.any():
        p, q = p[cross], q[cross]
        pts.append(p + (q - p) * ((_NEAR - p[:, 2]) / (q[:, 2] - p[:, 2]))[:, None])
    pts = np.concatenate(pts)
    zc = np.maximum(pts[:, 2], _NEAR)
    u = K[0, 0] * pts[:, 0] / zc + K[0, 2]
    v = K[1, 1] * pts[:, 1] / zc + K[1, 2]
    u0, u1 = max(int(math.floor(u.min())), 0), min(int(math.ceil(u.max())) + 1, width)
    v0, v1 = max(int(math.floor(v.min())), 0), min(int(math.ceil(v.max())) + 1, height)
    return (v0, v1, u0, u1) if (u1 > u0 and v1 > v0) else None


def _draw_small(r: _Rects, sel: np.ndarray, lo, hi, o, D, zb, pid, fcode) -> None:
    """Intersect many small faces in one flat pass; nearest hit per pixel wins."""
    H, W = zb.shape
    v0, u0 = r.v0[sel], r.u0[sel]
    w = r.u1[sel] - u0
    sizes = (r.v1[sel] - v0) * w
    total = int(sizes.sum())
    if total == 0:
        return
    f = np.repeat(np.arange(sel.size), sizes)
    k = np.arange(total) - (np.cumsum(sizes) - sizes)[f]
    wf = w[f]
    pix = (v0[f] + k // wf) * W + u0[f] + k % wf
    ax = r.axis[sel][f]
    box = r.box[sel][f]
    b1, b2 = _OTHER_ARR[ax, 0], _OTHER_ARR[ax, 1]
    Df = D.reshape(3, -1)
    zf = zb.reshape(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (r.plane[sel][f] - o[ax]) / Df[ax, pix]
        p1 = o[b1] + t * Df[b1, pix]
        p2 = o[b2] + t * Df[b2, pix]
        ok = (t > _NEAR) & (t < zf[pix])
        ok &= (p1 >= lo[box, b1]) & (p1 <= hi[box, b1]) & (p2 >= lo[box, b2]) & (p2 <= hi[box, b2])
    if not ok.any():
        return
    t, pix, box, code = t[ok], pix[ok], box[ok], (2 * ax + r.side[sel][f])[ok]
    order = np.lexsort((t, pix))
    ps = pix[order]
    first = np.ones(ps.size, bool)
    first[1:] = ps[1:] != ps[:-1]
    win = order[first]
    zf[pix[win]] = t[win]
    pid.reshape(-1)[pix[win]] = box[win]
    fcode.reshape(-1)[pix[win]] = code[win]


# --------------------------------------------------------------------------------------
# Rendering one frame

_NORMALS = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], np.float32)
_INV_TEXEL = (1.0 / _TEXEL).astype(np.float32)
_STEP = _TEX_N + 2


@dataclass
class _Camera:
    """Per-size constants: intrinsics and the camera-frame ray of every pixel (z = 1)."""

    K: np.ndarray
    xc: np.ndarray
    yc: np.ndarray
    dn: np.ndarray  # ray length
    foot: np.ndarray  # dn**1.5 / f: the per-pixel part of the texture footprint
    uu: np.ndarray
    vv: np.ndarray


def _camera(cfg: SyntheticConfig) -> _Camera:
    K = intrinsics(cfg)
    vv, uu = np.mgrid[0 : cfg.height, 0 : cfg.width].astype(np.float32)
    xc = ((uu - K[0, 2]) / K[0, 0]).astype(np.float32)
    yc = ((vv - K[1, 2]) / K[1, 1]).astype(np.float32)
    dn = np.sqrt(xc * xc + yc * yc + 1.0).astype(np.float32)
    return _Camera(K, xc, yc, dn, (dn**1.5 / K[0, 0]).astype(np.float32), uu, vv)


@dataclass
class _Frame:
    radiance: np.ndarray  # H x W x 3 linear, before the sensor
    depth: np.ndarray  # z-depth, inf for sky
    dynamic: np.ndarray


def _scene_at(world: _World, t: float, cfg: SyntheticConfig, o: np.ndarray):
    """Boxes (lo, hi, attr) to draw at time t near camera position o, and car centres."""
    zmin, zmax = o[2] - 8.0, o[2] + cfg.render_distance
    near = (world.static_hi[:, 2] > zmin) & (world.static_lo[:, 2] < zmax)
    near[0] = True
    los, his, attrs = [world.static_lo[near]], [world.static_hi[near]], [world.static_attr[:, near]]
    car_pos = world.car_start + world.car_velocity * t
    if len(world.car_lo):
        shift = car_pos[world.car_of_part]
        attr = world.car_attr.copy()
        attr[_A_OFF] += shift.T.astype(np.float32)  # texture rides with the car
        los.append(world.car_lo + shift)
        his.append(world.car_hi + shift)
        attrs.append(attr)
    return np.concatenate(los), np.concatenate(his), np.concatenate(attrs, 1), car_pos


def _render_frame(cfg: SyntheticConfig, world: _World, cam: _Camera, t: float, pose: np.ndarray,
                  night: bool) -> tuple[_Frame, np.ndarray]:
    H, W = cfg.height, cfg.width
    R = pose[:3, :3]
    o = pose[:3, 3]
    lo, hi, attr, car_pos = _scene_at(world, t, cfg, o)
    R32 = R.astype(np.float32)
    D = np.empty((3, H, W), np.float32)  # world ray directions with camera z = 1, so t is z-depth
    for i in range(3):
        D[i] = R32[i, 0] * cam.xc + R32[i, 1] * cam.yc + R32[i, 2]
    with np.errstate(divide="ignore", over="ignore"):
        inv = 1.0 / D
    # Prim 0 is the road plane y = 0, hit by every ray that points down.
    zb = np.where(D[1] > 0, np.float32(-o[1]) * inv[1], np.float32(np.inf)).astype(np.float32)
    pid = np.zeros((H, W), np.int32)
    fcode = np.full((H, W), 2, np.int8)
    r = _face_rects(lo[1:], hi[1:], o, R, cam.K, H, W)
    r.box += 1
    area = (r.v1 - r.v0) * (r.u1 - r.u0)
    small = area < _SMALL_FACE
    _draw_small(r, np.nonzero(small)[0], lo, hi, o, D, zb, pid, fcode)
    big = np.nonzero(~small)[0]
    with np.errstate(invalid="ignore", over="ignore"):
        for j in big[np.argsort(r.zmin[big])]:  # front to back, so hidden faces are skipped cheaply
            sl = (slice(r.v0[j], r.v1[j]), slice(r.u0[j], r.u1[j]))
            zs = zb[sl]
            if r.zmin[j] >= zs.max():
                continue
            a, box = r.axis[j], r.box[j]
            b1, b2 = _OTHER[a]
            tt = np.float32(r.plane[j] - o[a]) * inv[a][sl]
            p1 = np.float32(o[b1]) + tt * D[b1][sl]
            p2 = np.float32(o[b2]) + tt * D[b2][sl]
            m = tt < zs
            m &= tt > _NEAR
            m &= p1 >= lo[box, b1]
            m &= p1 <= hi[box, b1]
            m &= p2 >= lo[box, b2]
            m &= p2 <= hi[box, b2]
            np.copyto(zs, tt, where=m)
            np.copyto(pid[sl], box, where=m)
            np.copyto(fcode[sl], 2 * a + r.side[j], where=m)
    sky = ~(zb < 1e5)
    zb[sky] = 1e5
    radiance = _shade(cfg, world, cam, attr, zb, pid, fcode, sky, D, o, R, car_pos, night)
    dynamic = (np.take(attr[_A_DYN], pid) > 0.5) & ~sky
    depth = zb.copy()
    depth[sky] = np.inf
    return _Frame(radiance, depth, dynamic), car_pos


def _shade(cfg, world, cam, attr, zb, pid, fcode, sky, D, o, R, car_pos, night) -> np.ndarray:
    import cv2

    px = np.float32(o[0]) + zb * D[0]
    py = np.float32(o[1]) + zb * D[1]
    pz = np.float32(o[2]) + zb * D[2]
    lx = px - np.take(attr[0], pid)
    ly = py - np.take(attr[1], pid)
    lz = pz - np.take(attr[2], pid)
    mat = np.take(attr[_A_MAT].astype(np.int32), pid)
    ax0 = fcode < 2
    ax1 = (fcode == 2) | (fcode == 3)
    u = np.where(ax0, lz, lx)
    v = np.where(ax1, lz, -ly)
    inv_texel = np.take(_INV_TEXEL, mat)
    dsel = np.abs(np.where(ax0, D[0], np.where(ax1, D[1], D[2])))
    # Pixel footprint in texels: distance / f, stretched by obliquity (geometric mean of both axes).
    foot = zb * cam.foot * inv_texel / np.sqrt(np.maximum(dsel, 1e-4))
    lvl = np.clip(np.rint(np.log2(np.maximum(foot, 1e-6))), 0, _TEX_LEVELS - 1)
    fu, fv = u * inv_texel, v * inv_texel
    n = np.float32(_TEX_N)
    mapx = (lvl * _STEP + 1 + (fu - n * np.floor(fu / n))).astype(np.float32)
    mapy = (mat * _STEP + 1 + (fv - n * np.floor(fv / n))).astype(np.float32)
    tex = cv2.remap(_textures(), mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    alb_mod = tex[..., 0]
    height = np.maximum(-py, 0.0)
    ao = np.where(ax1, np.float32(1.0), 1.0 - 0.45 * np.exp(-1.5 * height)).astype(np.float32)
    ambient_tab = (0.55 - 0.35 * _NORMALS[:, 1]).astype(np.float32)
    dist = zb * cam.dn
    sky_col = _sky(world, D, cam.dn, night)
    chans = []
    if not night:
        sun_tab = (np.maximum(_NORMALS @ world.sun.astype(np.float32), 0) * 1.5 + 0.8 * ambient_tab).astype(np.float32)
        shade = np.take(sun_tab, fcode) * ao * alb_mod
        fog = np.exp(dist * np.float32(-1.0 / 400.0))
        for c in range(3):
            fc = np.float32(world.sky_horizon[c])
            ch = np.take(attr[3 + c], pid) * shade
            ch -= fc
            ch *= fog
            ch += fc
            np.copyto(ch, sky_col[c], where=sky)
            chans.append(ch)
        return cv2.merge(chans)

    # Artificial light is smooth away from edges: evaluate it on every other pixel and upsample (4x cheaper).
    H, W = zb.shape
    half = (slice(None, None, 2), slice(None, None, 2))
    hshape = (len(range(0, H, 2)), len(range(0, W, 2)))
    fh = fcode[half]
    nrm = [np.take(_NORMALS[:, i], fh) for i in range(3)]
    P = tuple(np.ascontiguousarray(c[half]) for c in (px, py, pz))
    Kh = cam.K.copy()
    Kh[:2] /= 2.0
    street = np.zeros(hshape, np.float32)
    head = np.zeros(hshape, np.float32)
    args = (P, nrm, o, R, Kh)
    down = np.array([0.0, 1.0, 0.0])
    for lp in world.street_lights:
        if o[2] - _STREET_RADIUS < lp[2] < o[2] + cfg.render_distance:
            _accumulate_light(street, lp, down, 50.0, _STREET_RADIUS, (0.45, 0.95), *args)
    ego_lamp = o + R @ np.array([0.0, cfg.camera_height - 0.7, 1.0])
    ego_dir = R @ np.array([0.0, 0.06, 1.0])
    _accumulate_light(head, ego_lamp, ego_dir / np.linalg.norm(ego_dir), 45.0, 45.0, (0.88, 0.98), *args)
    for c, vel in zip(car_pos, world.car_velocity, strict=True):
        heading = 1.0 if vel[2] >= 0 else -1.0
        if not (o[2] - 30 < c[2] < o[2] + cfg.render_distance):
            continue
        dirv = np.array([0.0, 0.07, heading])
        _accumulate_light(head, c + np.array([0.0, -0.75, 2.3 * heading]), dirv / np.linalg.norm(dirv), 35.0, 30.0,
                          (0.88, 0.98), *args)
    street = cv2.resize(street, (W, H), interpolation=cv2.INTER_LINEAR)
    head = cv2.resize(head, (W, H), interpolation=cv2.INTER_LINEAR)
    amb = (1.0 - cfg.night_darkness) * np.take(ambient_tab, fcode) * ao
    fog = np.exp(dist * np.float32(-1.0 / 250.0))
    emis_mod = tex[..., 1]
    sl_col = world.street_light_colour
    hd_col = (1.0, 0.97, 0.9)
    for c in range(3):
        irr = amb + street * np.float32(sl_col[c]) + head * np.float32(hd_col[c])
        ch = np.take(attr[3 + c], pid) * alb_mod * irr + np.take(attr[6 + c], pid) * emis_mod
        ch *= fog
        np.copyto(ch, sky_col[c], where=sky)
        chans.append(ch)
    return cv2.merge(chans)


_STREET_RADIUS = 16.0  # streetlight reach (m); the smooth cut-off keeps each light to its screen rect


def _accumulate_light(acc, pos, direction, power, radius, cone, P, nrm, o, R, K) -> None:
    """Add a spot light's irradiance (Lambert, 1/d^2 with a smooth cut-off) inside its screen rect."""
    H, W = acc.shape
    rect = _box_rect(pos - radius, pos + radius, o, R, K, H, W)
    if rect is None:
        return
    sl = (slice(rect[0], rect[1]), slice(rect[2], rect[3]))
    vx = np.float32(pos[0]) - P[0][sl]
    vy = np.float32(pos[1]) - P[1][sl]
    vz = np.float32(pos[2]) - P[2][sl]
    d2 = vx * vx
    d2 += vy * vy
    d2 += vz * vz
    inv_d = 1.0 / np.sqrt(d2 + np.float32(1e-6))
    ndl = nrm[0][sl] * vx
    ndl += nrm[1][sl] * vy
    ndl += nrm[2][sl] * vz
    ndl *= inv_d
    np.maximum(ndl, 0.0, out=ndl)
    if direction[0] == 0 and direction[2] == 0:
        cos_spot = vy * (-np.float32(direction[1]))
    else:
        cos_spot = vx * np.float32(-direction[0])
        cos_spot -= vy * np.float32(direction[1])
        cos_spot -= vz * np.float32(direction[2])
    cos_spot *= inv_d
    spot = np.clip((cos_spot - np.float32(cone[0])) * np.float32(1.0 / (cone[1] - cone[0])), 0.0, 1.0)
    window = np.maximum(1.0 - d2 * np.float32(1.0 / radius**2), 0.0)
    ndl *= spot * spot
    ndl *= window * window
    ndl *= np.float32(power) / (d2 + 1.0)
    acc[sl] += ndl


def _sky(world: _World, D, dn, night: bool) -> list[np.ndarray]:
    s = np.sqrt(np.clip(-D[1] / dn * 2.5, 0.0, 1.0))
    if night:
        horizon, zenith = (0.012, 0.009, 0.007), (0.001, 0.0012, 0.002)  # light pollution at the horizon
    else:
        horizon, zenith = world.sky_horizon, world.sky_zenith
    return [np.float32(horizon[c]) + s * np.float32(zenith[c] - horizon[c]) for c in range(3)]


# --------------------------------------------------------------------------------------
# The sensor: motion blur, glare, gain, noise, tone curve.

_LUT_SIZE = 8192
_LUT_MAX = 8.0  # linear input where the tone curve has saturated
_EXPOSURE = 1.4


@lru_cache(maxsize=1)
def _tone_lut() -> np.ndarray:
    """Tone curve indexed by sqrt(linear): soft shoulder, then gamma 2.2."""
    x = np.linspace(0.0, math.sqrt(_LUT_MAX), _LUT_SIZE) ** 2
    y = np.power(1.0 - np.exp(-_EXPOSURE * x), 1.0 / 2.2)
    return np.clip(y * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _tone(img: np.ndarray) -> np.ndarray:
    idx = np.sqrt(np.clip(img, 0.0, _LUT_MAX)) * np.float32((_LUT_SIZE - 1) / math.sqrt(_LUT_MAX)) + 0.5
    return np.take(_tone_lut(), idx.astype(np.int32))


class _NoiseBank:
    """Gaussian noise read at a random offset of a bank twice a frame's size.

    Drawing fresh normals costs more than shading a frame; offset reads stay uncorrelated
    with scene motion, which is what photometric matching could otherwise exploit.
    """

    def __init__(self, rng: np.random.Generator, shape: tuple[int, ...]):
        self.rng, self.shape = rng, shape
        self.size = int(np.prod(shape))
        self.bank = rng.standard_normal(2 * self.size + 4099, dtype=np.float32)

    def draw(self) -> np.ndarray:
        start = int(self.rng.integers(0, self.bank.size - self.size))
        return self.bank[start : start + self.size].reshape(self.shape)


def _sensor(cfg: SyntheticConfig, frame: _Frame, night: bool, cam: _Camera, speed: float,
            noise: _NoiseBank) -> np.ndarray:
    import cv2

    img = frame.radiance
    H, W = img.shape[:2]
    K = cam.K
    if night and cfg.night_exposure > 0 and speed > 0:
        # Forward motion during the shutter: each pixel gathers along its ray from the focus of expansion.
        dz = speed * cfg.night_exposure / cfg.fps
        z = np.minimum(frame.depth, 1e4)
        acc = img.copy()
        steps = 3
        for k in range(1, steps):
            s = z / (z + np.float32(dz * k / (steps - 1)))
            mx = np.float32(K[0, 2]) + (cam.uu - np.float32(K[0, 2])) * s
            my = np.float32(K[1, 2]) + (cam.vv - np.float32(K[1, 2])) * s
            acc += cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        img = acc * np.float32(1.0 / steps)
    if night:
        img = img * np.float32(cfg.gain)
        if cfg.glare > 0:
            # Bloom of what saturates, at quarter resolution: a tight and a wide halo.
            bright = np.maximum(img - 1.0, 0.0)
            small = cv2.resize(bright, (max(W // 4, 1), max(H // 4, 1)), interpolation=cv2.INTER_AREA)
            halo = cv2.GaussianBlur(small, (0, 0), 1.5) * 0.5 + cv2.GaussianBlur(small, (0, 0), 6.0) * 1.5
            img += np.float32(cfg.glare * 0.08) * cv2.resize(halo, (W, H), interpolation=cv2.INTER_LINEAR)
        if cfg.noise_std > 0 or cfg.shot_noise > 0:
            var = np.maximum(img, 0.0) * np.float32(cfg.shot_noise * cfg.gain)
            var += np.float32((cfg.gain * cfg.noise_std) ** 2)
            img += np.sqrt(var) * noise.draw()
    elif cfg.day_noise_std > 0:
        img = img + np.float32(cfg.day_noise_std) * noise.draw()
    return _tone(img)


# --------------------------------------------------------------------------------------
# Public rendering API

_SPLIT_CODE = {"train": 0, "val": 1, "test": 2}
_DOMAIN_CODE = {"day": 0, "night": 1}


def sequence_name(split: str, domain: str, seq_index: int) -> str:
    return f"{split}_{domain}_{seq_index:04d}"


def render_sequence(cfg: SyntheticConfig, seq_index: int, domain: Domain, seed: int | None = None,
                    split: Split = "train", num_frames: int | None = None) -> RenderedSequence:
    """Render one sequence; the world and noise derive from (seed or cfg.seed, split, domain, index)."""
    if domain not in _DOMAIN_CODE:
        raise ValueError(f"domain must be 'day' or 'night', got {domain!r}")
    if split not in _SPLIT_CODE:
        raise ValueError(f"split must be train, val or test, got {split!r}")
    n = cfg.frames_per_sequence if num_frames is None else num_frames
    root = cfg.seed if seed is None else seed
    ss = np.random.SeedSequence([root & 0xFFFFFFFF, _SPLIT_CODE[split], _DOMAIN_CODE[domain], seq_index])
    world_rng, noise_rng = (np.random.default_rng(s) for s in ss.spawn(2))
    world = _build_world(cfg, world_rng, n)
    night = domain == "night"
    cam = _camera(cfg)
    noise = _NoiseBank(noise_rng, (cfg.height, cfg.width, 3))
    frames = np.empty((n, cfg.height, cfg.width, 3), np.uint8)
    depths = np.empty((n, cfg.height, cfg.width), np.float32)
    dynamic = np.empty((n, cfg.height, cfg.width), bool)
    poses = np.empty((n, 4, 4))
    cars = np.empty((n, len(world.car_start), 3))
    times = np.arange(n) / cfg.fps
    for i, t in enumerate(times):
        poses[i] = _ego_pose(cfg, world, float(t))
        frame, cars[i] = _render_frame(cfg, world, cam, float(t), poses[i], night)
        frames[i] = _sensor(cfg, frame, night, cam, world.speed, noise)
        depths[i] = np.where(frame.depth <= cfg.max_depth, frame.depth, 0.0)
        dynamic[i] = frame.dynamic
    return RenderedSequence(
        name=sequence_name(split, domain, seq_index),
        domain=domain,
        frames=frames,
        depths=depths,
        K=cam.K,
        poses=poses,
        timestamps=times,
        dynamic=dynamic,
        car_positions=cars,
    )


def render_speed(height: int, width: int, n_frames: int) -> float:
    """Frames per second of render_sequence at height x width, half day and half night, one process."""
    cfg = SyntheticConfig(height=height, width=width, frames_per_sequence=max(n_frames, 3))
    _textures()  # built once per process; not part of the per-frame cost
    start = time.perf_counter()
    n_day = n_frames // 2
    if n_day:
        render_sequence(cfg, 0, "day", num_frames=n_day)
    render_sequence(cfg, 0, "night", num_frames=n_frames - n_day)
    return n_frames / (time.perf_counter() - start)
