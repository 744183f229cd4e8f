"""A synthetic overhead camera: renders the floor, reference markers and robot markers as a
real pinhole camera with lens distortion would see them, with noise, blur and occlusion.

Geometry is exact: every (super-)sample pixel is turned into an undistorted ray (a map computed
once, iterated to convergence) and intersected with the plane it looks at (the floor, or the top
plate of a robot at its marker height); the texture is sampled there. The static floor is drawn
once; each frame only redraws small patches around the robots, with motion blur from several
sub-exposure poses along each robot's (v, w) arc. Ground truth comes with every frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from hw_mock.camera_cache import cached
from nxtform.config import ArenaConfig, FleetConfig
from nxtform.geometry import Array, integrate_unicycle, wrap
from nxtform.vision.calibration import UNDISTORT_CRITERIA, CameraCalibration
from nxtform.vision.markers import MODULES, QUIET_MODULES, marker_image

SS = 2  # supersampling per axis
_ToTexel = Callable[..., tuple[float, float]]  # world (x, y) -> floor texture (col, row)
_MODULE_TEX = 8  # texels per marker module in robot textures
_MAP_ROWS = 32  # output rows interpolated at a time (stays in cache)
NOISE_IMAGES = 3  # noise images a camera keeps; each frame crops one at a random offset
OCCLUDER_STREAM = 7  # the occluders' generator: seeded (seed, this)
Box = tuple[int, int, int, int]  # pixels y0, y1, x0, x1 (ends excluded)
# A plate's corners from its centre, in half sides (the order its box is worked out in).
_CORNER_SIGNS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
_Patch = tuple[Box, "Array", "Array"]  # a robot sampled: its box, alpha, premultiplied value


@dataclass(frozen=True)
class CameraEffects:
    """Image degradations of the synthetic camera; all zero/one gives an ideal camera."""

    noise_std: float = 2.0  # grey levels, Gaussian
    optics_blur_px: float = 0.5  # Gaussian sigma of the lens (defocus), pixels
    brightness_amp: float = 0.08  # slow gain drift, fraction
    brightness_period_s: float = 7.0
    flicker: float = 0.01  # per-frame gain jitter, fraction
    vignetting: float = 0.15  # fractional darkening at the image corners
    occlusion_prob: float = 0.0  # chance per robot per frame of a random occluder
    clutter: int = 60  # tape, scraps and stains on the floor
    distractors: int = 16  # black squares and square-ish shapes of marker size on the floor


@dataclass
class FramePrep:
    """A frame's part that no pose changes, drawn ahead (`SyntheticCamera.prepare`)."""

    t: float  # mid-exposure time
    occluded: Array  # (N,) bool: covered by chance (`CameraEffects.occlusion_prob`)
    gain: float  # brightness drift and flicker
    clean: Array  # the floor at this gain (uint8); the robots are drawn into it
    noisy: Array  # the same with the sensor noise (`clean` itself when there is none)
    noise: tuple[Array, Array] | None  # the noise's frame-sized (positive, negative) crops


@dataclass
class FrameTruth:
    """What the camera saw: true marker poses (x, y, theta at mid-exposure) per robot.

    The corners (and `visible`, which needs them) are projected when first read: the world
    process throws the truth away, so it should not pay for it every frame.
    """

    t: float
    names: list[str]
    marker_ids: Array
    poses: Array  # (N, 3) marker centre x, y and heading theta (top edge direction)
    occluded: Array
    _corners_of: Callable[[], Array] = field(repr=False, compare=False)
    _image_size: tuple[int, int] = field(repr=False, compare=False)

    @cached_property
    def corners_px(self) -> Array:
        """(N, 4, 2) true corners (ArUco order) at mid-exposure."""
        return self._corners_of()

    @cached_property
    def visible(self) -> Array:
        """(N,) bool: not occluded and fully inside the image."""
        corners, (w, h) = self.corners_px, self._image_size
        inside = np.all((corners[..., 0] >= 2) & (corners[..., 0] <= w - 3)
                        & (corners[..., 1] >= 2) & (corners[..., 1] <= h - 3), axis=1)
        return inside & ~self.occluded


def _marker_corners(calib: CameraCalibration, robots: tuple | list, poses: Array) -> Array:
    """True pixel corners (N, 4, 2) in ArUco order of each robot's marker at `poses`."""
    out = np.zeros((len(robots), 4, 2))
    for i, (rob, pose) in enumerate(zip(robots, poses, strict=True)):
        s = rob.marker_size_m / 2
        local = np.array([[-s, s], [s, s], [s, -s], [-s, -s]])
        c, si = np.cos(pose[2] - np.pi / 2), np.sin(pose[2] - np.pi / 2)
        world = local @ np.array([[c, si], [-si, c]]) + pose[:2]
        pts = np.column_stack([world, np.full(4, rob.marker_height_m)])
        out[i] = calib.project(pts)
    return out


def _normalized_map(calib: CameraCalibration, ss: int) -> Array:
    """Undistorted normalized coords (H*ss, W*ss, 2) float32 at every supersample centre.

    Exact undistortion (iterated to convergence) on a 2 px grid, then bilinear interpolation in
    float64: the distortion is smooth, the interpolation error stays under 0.001 px. The
    interpolation is separable: along u once per grid row, then along v a block of output rows
    at a time (the same float64 operations as the 2-D form, a seventh of its time).
    """
    w, h = calib.image_size
    step = 2.0
    gu = np.arange(-2 * step, w + 2 * step + 1, step)
    gv = np.arange(-2 * step, h + 2 * step + 1, step)
    pts = np.stack(np.meshgrid(gu, gv), axis=-1).reshape(-1, 1, 2)
    n = cv2.undistortPoints(pts, calib.camera_matrix, calib.dist_coeffs,
                            criteria=UNDISTORT_CRITERIA)
    grid = n.reshape(len(gv), len(gu), 2)
    us = (np.arange(w * ss, dtype=np.float64) + 0.5) / ss - 0.5
    vs = (np.arange(h * ss, dtype=np.float64) + 0.5) / ss - 0.5
    fu, fv = (us - gu[0]) / step, (vs - gv[0]) / step
    iu, iv = np.floor(fu).astype(int), np.floor(fv).astype(int)
    au, av = (fu - iu)[None, :, None], (fv - iv)[:, None, None]
    along_u = grid[:, iu] * (1 - au) + grid[:, iu + 1] * au
    out = np.empty((h * ss, w * ss, 2), np.float32)
    for r0 in range(0, h * ss, _MAP_ROWS):
        rows = slice(r0, min(r0 + _MAP_ROWS, h * ss))
        a = av[rows]
        out[rows] = along_u[iv[rows]] * (1 - a) + along_u[iv[rows] + 1] * a
    return out


def rng_state_words(rng: np.random.Generator) -> Array:
    """A PCG64 generator's whole state as 6 uint64 words (state and increment, 128 bits each,
    low word first; the buffered 32-bit half and its flag)."""
    st = rng.bit_generator.state
    if st["bit_generator"] != "PCG64":
        raise ValueError(f"expected a PCG64 generator, got {st['bit_generator']}")
    mask = (1 << 64) - 1
    s, inc = st["state"]["state"], st["state"]["inc"]
    return np.array([s & mask, s >> 64, inc & mask, inc >> 64, st["has_uint32"],
                     st["uinteger"]], dtype=np.uint64)


def set_rng_state_words(rng: np.random.Generator, words: Array) -> None:
    """Put a PCG64 generator in the state `rng_state_words` gave."""
    w = [int(x) for x in words]
    rng.bit_generator.state = {"bit_generator": "PCG64",
                               "state": {"state": w[0] | w[1] << 64, "inc": w[2] | w[3] << 64},
                               "has_uint32": w[4], "uinteger": w[5]}


def _sample_sprite(sp: _RobotSprite, tc: Array) -> tuple[Array, Array]:
    """cv2.remap of the 2-channel sprite at float texel coords `tc`, bit for bit, but faster,
    as its two planes (value, alpha).

    OpenCV remaps a 2-channel float image through fixed-point maps (coords in 1/32 texel) on a
    slow generic path. Converting the maps to that same fixed point once (CV_16SC2) and
    remapping each channel alone does the same arithmetic on the fast 1-channel path
    (tests/world/test_render_exact.py checks it against the plain 2-channel remap).
    """
    m1, m2 = cv2.convertMaps(tc, None, cv2.CV_16SC2)
    value = cv2.remap(sp.channels[0], m1, m2, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = cv2.remap(sp.channels[1], m1, m2, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return value, alpha


def plane_homography(r_plane: Array, t_plane: Array) -> Array:
    """Homography from plane coords (X, Y, 1) to normalized image coords, for a plane whose
    frame maps into the camera by X_cam = r_plane @ (X, Y, 0) + t_plane."""
    return np.column_stack([r_plane[:, 0], r_plane[:, 1], t_plane])


def _prefilter(texture: Array, texels_per_sample: float) -> Array:
    """Blur a texture so that sampling it every `texels_per_sample` texels does not alias."""
    sigma = 0.5 * texels_per_sample
    if sigma < 0.3:
        return texture
    return cv2.GaussianBlur(texture, (0, 0), sigma)


def render_plane(
    calib: CameraCalibration,
    texture: Array,
    tex_from_plane: Array,
    r_plane: Array,
    t_plane: Array,
    background: float = 0.0,
    nmap: Array | None = None,
) -> Array:
    """Full-frame float32 image of a textured plane (e.g. a ChArUco board held in view).

    `tex_from_plane` (3x3) maps plane coords (X, Y, 1) to texel (col, row, 1).
    """
    nm = _normalized_map(calib, SS) if nmap is None else nmap
    m = tex_from_plane @ np.linalg.inv(plane_homography(r_plane, t_plane))
    tc = cv2.perspectiveTransform(nm, m)
    img = cv2.remap(
        texture.astype(np.float32), tc, None, cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=background,
    )
    w, h = calib.image_size
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


@dataclass
class _RobotSprite:
    """A robot's top plate (dark) with its marker and quiet zone, as a premultiplied texture."""

    texture: Array  # (S, S, 2) float32: value*alpha, alpha
    texel_m: float
    side_m: float
    height_m: float
    marker_size_m: float
    px_per_m: float  # image scale at the sprite's height, for motion-blur sampling
    hinv: Array  # normalized image coords -> world (X, Y) on the plane z = height
    tex_from_local: Array  # robot-local (mx, my) -> texel (col, row)
    channels: tuple[Array, Array] = ()  # type: ignore[assignment]  # texture's two planes

    def __post_init__(self) -> None:
        self.channels = (np.ascontiguousarray(self.texture[..., 0]),
                         np.ascontiguousarray(self.texture[..., 1]))


class SyntheticCamera:
    """Renders what an overhead camera sees of the arena and the robots, with ground truth."""

    def __init__(
        self,
        calib: CameraCalibration,
        fleet: FleetConfig,
        arena: ArenaConfig,
        effects: CameraEffects | None = None,
        seed: int = 0,
        supersample: int = SS,
    ) -> None:
        self.calib = calib
        self.ss = int(supersample)
        self.fleet = fleet
        self.arena = arena
        self.effects = effects or CameraEffects()
        self.rng = np.random.default_rng(seed)
        self._occluder_rng = np.random.default_rng([seed, OCCLUDER_STREAM])
        self._seed = seed
        self.width, self.height = calib.image_size
        self._R = calib.rotation
        lens = {"camera": calib.to_dict(), "supersample": self.ss}
        self._nmap = cached("lens-map", lens, lambda: _normalized_map(calib, self.ss))
        self._sprites = [self._make_sprite(r.marker_id, r.marker_size_m, r.marker_height_m)
                         for r in fleet.robots]
        self._side_m = np.array([sp.side_m for sp in self._sprites])
        self._px_per_m = np.array([sp.px_per_m for sp in self._sprites])
        self._height_m = np.array([sp.height_m for sp in self._sprites])
        self._vignette = self._make_vignette()
        floor = {**lens, "arena": dataclasses.asdict(arena), "seed": seed,
                 "effects": dataclasses.asdict(self.effects)}
        self.background = cached("floor-view", floor, self._render_background)
        self._background_u8 = np.clip(self.background + 0.5, 0, 255).astype(np.uint8)
        self._noise = self._make_noise()

    # ------------------------------------------------------------------ static content
    def _make_sprite(self, marker_id: int, size_m: float, height_m: float) -> _RobotSprite:
        """Texture of a robot's top: dark plate, white quiet zone, the marker."""
        module_m = size_m / MODULES
        texel = module_m / _MODULE_TEX
        marker = marker_image(marker_id, _MODULE_TEX, QUIET_MODULES).astype(np.float32)
        marker = 20.0 + marker * (225.0 / 255.0)  # print: black ink ~20, paper ~245
        plate_pad = round(0.3 * size_m / texel)
        value = cv2.copyMakeBorder(marker, *(plate_pad,) * 4, cv2.BORDER_CONSTANT, value=55.0)
        alpha = np.ones_like(value)
        depth = self.calib.centre[2] - height_m
        f = float(self.calib.camera_matrix[0, 0])
        texels_per_sample = depth / f / texel / self.ss
        tex = np.dstack([value * alpha, alpha]).astype(np.float32)
        tex = _prefilter(tex, texels_per_sample)
        side = value.shape[0] * texel
        r = self._R
        hinv = np.linalg.inv(plane_homography(r, height_m * r[:, 2] + self.calib.tvec))
        half_t = value.shape[0] / 2
        tex_from_local = np.array([[1 / texel, 0, half_t - 0.5],
                                   [0, -1 / texel, half_t - 0.5],
                                   [0, 0, 1.0]])
        return _RobotSprite(tex, texel, side, height_m, size_m, f / depth, hinv, tex_from_local)

    def _make_floor(self) -> tuple[Array, Array]:
        """Floor texture over the arena with a wide margin, with clutter and reference markers."""
        a, fx = self.arena, self.effects
        texel = 0.002
        margin = 2.5
        x0, y1 = a.x_min - margin, a.y_max + margin
        w = int((a.x_max - a.x_min + 2 * margin) / texel)
        h = int((a.y_max - a.y_min + 2 * margin) / texel)
        rng = np.random.default_rng(self._seed + 1000)
        low = rng.normal(0, 1, (h // 64 + 2, w // 64 + 2)).astype(np.float32)
        low = cv2.resize(low, (w, h), interpolation=cv2.INTER_CUBIC)
        fine = rng.normal(0, 1, (h // 4 + 1, w // 4 + 1)).astype(np.float32)
        fine = cv2.resize(fine, (w, h), interpolation=cv2.INTER_LINEAR)
        # 150 + 10 low + 4 fine, in place: the same float32 operations, no 70 MB temporaries
        floor = low * 10.0
        floor += 150.0
        fine *= 4.0
        floor += fine

        def px(x: float, y: float, exact: bool = False) -> tuple[float, float]:
            """Texture coords of a world point (texel i spans [i, i+1) texels from x0)."""
            col, row = (x - x0) / texel - 0.5, (y1 - y) / texel - 0.5
            return (col, row) if exact else (round(col), round(row))

        # Arena boundary tape.
        cv2.rectangle(floor, px(a.x_min, a.y_max), px(a.x_max, a.y_min), 200.0,
                      int(0.03 / texel))
        for _ in range(fx.clutter):
            kind = rng.integers(0, 3)
            cx = rng.uniform(a.x_min - 0.5, a.x_max + 0.5)
            cy = rng.uniform(a.y_min - 0.5, a.y_max + 0.5)
            shade = float(rng.choice([60.0, 100.0, 200.0, 230.0]))
            if kind == 0:  # tape strip
                ang = rng.uniform(0, np.pi)
                ln = rng.uniform(0.1, 0.6)
                p0 = px(cx - ln / 2 * np.cos(ang), cy - ln / 2 * np.sin(ang))
                p1 = px(cx + ln / 2 * np.cos(ang), cy + ln / 2 * np.sin(ang))
                cv2.line(floor, p0, p1, shade, max(1, int(rng.uniform(0.005, 0.03) / texel)),
                         cv2.LINE_AA)
            elif kind == 1:  # stain
                r = int(rng.uniform(0.02, 0.12) / texel)
                cv2.circle(floor, px(cx, cy), r, float(140 + rng.uniform(-30, 30)), -1,
                           cv2.LINE_AA)
            else:  # paper scrap
                box = ((float((cx - x0) / texel), float((y1 - cy) / texel)),
                       (float(rng.uniform(0.03, 0.2) / texel),
                        float(rng.uniform(0.03, 0.2) / texel)),
                       float(rng.uniform(0, 180)))
                pts = cv2.boxPoints(box).astype(np.int32)
                cv2.fillConvexPoly(floor, pts, shade, cv2.LINE_AA)
        for _ in range(fx.distractors):
            self._draw_distractor(floor, rng, px, texel)
        for m in a.reference_markers:
            self._draw_floor_marker(floor, m.marker_id, m.x, m.y, m.size_m, m.yaw, px, texel)
        tex_from_world = np.array([[1 / texel, 0, -x0 / texel - 0.5],
                                   [0, -1 / texel, y1 / texel - 0.5],
                                   [0, 0, 1.0]])
        return floor, tex_from_world

    def _draw_distractor(self, floor: Array, rng: np.random.Generator, px: _ToTexel,
                         texel: float) -> None:
        """A square of marker size that is not a marker: solid, a frame, a checker, or a grid."""
        a = self.arena
        side = rng.uniform(0.04, 0.12)
        cx = rng.uniform(a.x_min + 0.2, a.x_max - 0.2)
        cy = rng.uniform(a.y_min + 0.2, a.y_max - 0.2)
        n = int(side / texel)
        kind = rng.integers(0, 4)
        patch = np.full((n, n), 25.0, np.float32)
        b = max(1, n // 6)
        if kind == 1:
            patch[b:-b, b:-b] = 240.0
        elif kind == 2:
            h2 = n // 2
            patch[b:h2, h2:-b] = 240.0
            patch[h2:-b, b:h2] = 240.0
        elif kind == 3:
            patch[b:-b, b:-b] = 240.0
            patch[2 * b:-2 * b, 2 * b:-2 * b] = 25.0
        quiet = cv2.copyMakeBorder(patch, b, b, b, b, cv2.BORDER_CONSTANT, value=240.0)
        self._paste_rotated(floor, quiet, cx, cy, rng.uniform(0, 2 * np.pi), px)

    def _draw_floor_marker(self, floor: Array, marker_id: int, x: float, y: float,
                           size_m: float, yaw: float, px: _ToTexel, texel: float) -> None:
        """A reference marker flat on the floor, top edge toward +y rotated by yaw."""
        module_px = max(2, round(size_m / MODULES / texel * 4))
        img = marker_image(marker_id, module_px).astype(np.float32)
        img = 20.0 + img * (225.0 / 255.0)
        scale = (size_m / MODULES) / texel / module_px
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        self._paste_rotated(floor, img, x, y, yaw, px, exact_side=(size_m * 8 / 6) / texel)

    @staticmethod
    def _paste_rotated(floor: Array, patch: Array, cx: float, cy: float, yaw: float,
                       px: _ToTexel, exact_side: float | None = None) -> None:
        """Warp `patch` onto the floor texture centred at (cx, cy), rotated by yaw (CCW)."""
        ph, pw = patch.shape
        side = exact_side if exact_side is not None else float(pw)
        s = side / pw
        ccol, crow = px(cx, cy, exact=True)
        # texture rows go down = -y: a CCW world rotation is clockwise in texture rows.
        c, si = np.cos(yaw), np.sin(yaw)
        # maps patch (u, v) to floor (col, row)
        m = np.array([[s * c, s * si, 0.0], [-s * si, s * c, 0.0]])
        centre_patch = np.array([(pw - 1) / 2, (ph - 1) / 2])
        m[:, 2] = np.array([ccol, crow]) - m[:, :2] @ centre_patch
        mask = np.ones_like(patch)
        h, w = floor.shape
        reach = int(np.ceil(side * 0.75)) + 2
        x0, y0 = max(int(ccol) - reach, 0), max(int(crow) - reach, 0)
        x1, y1 = min(int(ccol) + reach, w), min(int(crow) + reach, h)
        if x1 <= x0 or y1 <= y0:
            return
        m[:, 2] -= (x0, y0)
        size = (x1 - x0, y1 - y0)
        warped = cv2.warpAffine(patch, m, size, flags=cv2.INTER_AREA)
        wmask = cv2.warpAffine(mask, m, size, flags=cv2.INTER_LINEAR)
        roi = floor[y0:y1, x0:x1]
        roi[...] = roi * (1 - wmask) + warped * wmask

    def _vignette_factors(self) -> Array:
        """1 - vignetting * r^2 at every pixel (float32), r the distance to the image centre
        over the half diagonal."""
        w, h = self.width, self.height
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        return 1.0 - self.effects.vignetting * r2

    def _make_vignette(self) -> Array:
        return self._vignette_factors().astype(np.float32)

    def _render_background(self) -> Array:
        """The static floor as the camera sees it, with vignetting and lens blur (float32)."""
        floor, tex_from_world = self._make_floor()
        depth = float(self.calib.centre[2])
        f = float(self.calib.camera_matrix[0, 0])
        texture = _prefilter(floor, depth / f / 0.002 / self.ss)  # to the camera's sampling
        del floor
        img = render_plane(self.calib, texture, tex_from_world, self._R, self.calib.tvec, 40.0,
                           self._nmap)
        img *= self._vignette_factors()
        if self.effects.optics_blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.effects.optics_blur_px)
        return img.astype(np.float32)

    def _make_noise(self) -> list[tuple[Array, Array]]:
        """A few large noise images split in positive/negative parts, cropped per frame. They
        come from the cache with the state the camera's generator had after drawing them
        (0.3 s of a world's start-up), so every frame after is the one drawn without it."""
        shape = (NOISE_IMAGES, 2, self.height + 32, self.width + 32)
        inputs = {"rng": rng_state_words(self.rng), "shape": shape,
                  "std": self.effects.noise_std}
        packed = cached("noise", inputs, lambda: self._draw_noise(shape))
        split = int(np.prod(shape))
        set_rng_state_words(self.rng, packed[split:].view(np.uint64))
        images = packed[:split].reshape(shape)
        return [(images[k, 0], images[k, 1]) for k in range(NOISE_IMAGES)]

    def _draw_noise(self, shape: tuple[int, int, int, int]) -> Array:
        """The noise images drawn from the camera's generator, packed (uint8, flat) with the
        generator's state after them (`rng_state_words`, as bytes)."""
        std = self.effects.noise_std
        images = np.empty(shape, np.uint8)
        for k in range(shape[0]):
            n = self.rng.normal(0, std, shape[2:])
            images[k, 0] = np.clip(np.round(n), 0, 255).astype(np.uint8)
            images[k, 1] = np.clip(np.round(-n), 0, 255).astype(np.uint8)
        state = rng_state_words(self.rng).view(np.uint8)
        return np.concatenate([images.ravel(), state])

    # ------------------------------------------------------------------ per frame
    def marker_corners(self, poses: Array) -> Array:
        """True pixel corners (N, 4, 2) in ArUco order of each robot's marker at `poses`."""
        return _marker_corners(self.calib, self.fleet.robots, poses)

    def render(
        self,
        poses: Array,
        t: float,
        velocities: Array | None = None,
        exposure_s: float = 0.004,
        visible: Array | None = None,
    ) -> tuple[Array, FrameTruth]:
        """One grey uint8 frame of robots at `poses` (N, 3) at mid-exposure time `t`.

        `velocities` (N, 2) of (v, w) smear each marker along its arc during the exposure;
        robots with `visible` False are hidden under an occluder.
        """
        return self.compose(self.prepare(t), poses, velocities, exposure_s, visible)

    def prepare(self, t: float) -> FramePrep:
        """The part of the frame at `t` that no pose changes: its random draws (occlusions,
        flicker, where the noise is cropped), the floor at its gain and that floor with the
        sensor noise on it. A world draws it for the next frame while the controller
        computes (`hw_mock.process`); frames are drawn from the camera's generator in order."""
        fx, n = self.effects, len(self.fleet.robots)
        occluded = np.zeros(n, bool)
        if fx.occlusion_prob > 0:
            occluded = self.rng.random(n) < fx.occlusion_prob
        gain = 1.0 + fx.brightness_amp * np.sin(2 * np.pi * t / fx.brightness_period_s)
        gain = float(gain + fx.flicker * self.rng.standard_normal())
        lut = np.clip(np.arange(256) * gain + 0.5, 0, 255).astype(np.uint8)
        clean = cv2.LUT(self._background_u8, lut)
        if fx.noise_std <= 0:
            return FramePrep(t, occluded, gain, clean, clean, None)
        pos, neg = self._noise[int(self.rng.integers(len(self._noise)))]
        oy, ox = self.rng.integers(0, 32, 2)
        sl = (slice(oy, oy + self.height), slice(ox, ox + self.width))
        noise = (pos[sl], neg[sl])
        noisy = cv2.add(clean, noise[0])
        cv2.subtract(noisy, noise[1], dst=noisy)
        return FramePrep(t, occluded, gain, clean, noisy, noise)

    def compose(
        self,
        prep: FramePrep,
        poses: Array,
        velocities: Array | None = None,
        exposure_s: float = 0.004,
        visible: Array | None = None,
    ) -> tuple[Array, FrameTruth]:
        """The frame `prep` began, with the robots at `poses` drawn in (as `render`); `prep`
        is used up. The robots go onto the floor without noise, then the noise goes onto
        the pixels they cover: the same pixels as noise put on the whole finished frame."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        n = len(self.fleet.robots)
        if len(poses) != n:
            raise ValueError(f"expected {n} poses (one per robot), got {len(poses)}")
        vel = np.zeros((n, 2)) if velocities is None else np.asarray(velocities, float)
        vis = np.ones(n, bool) if visible is None else np.asarray(visible, bool)
        occluded = ~vis | prep.occluded
        frame = prep.clean
        drawn = [self._paste(frame, patch)
                 for patch in self._robot_patches(poses, vel, exposure_s, prep.gain)]
        drawn += [self._draw_occluder(frame, poses[i], self._sprites[i])
                  for i in np.flatnonzero(occluded)]
        img = prep.noisy
        if prep.noise is not None:
            pos, neg = prep.noise
            for box in drawn:
                if box is not None:
                    y0, y1, x0, x1 = box
                    roi = cv2.add(frame[y0:y1, x0:x1], pos[y0:y1, x0:x1])
                    img[y0:y1, x0:x1] = cv2.subtract(roi, neg[y0:y1, x0:x1])
        calib, robots, at = self.calib, self.fleet.robots, poses.copy()
        truth = FrameTruth(
            t=prep.t,
            names=self.fleet.names(),
            marker_ids=np.array([r.marker_id for r in self.fleet.robots]),
            poses=np.column_stack([poses[:, :2], wrap(poses[:, 2])]),
            occluded=occluded,
            _corners_of=lambda: _marker_corners(calib, robots, at),
            _image_size=(self.width, self.height),
        )
        return img, truth

    def _paste(self, frame: Array, patch: _Patch | None) -> Box | None:
        """Composite a sampled patch into `frame` over what is there; returns its box."""
        if patch is None:
            return None
        box, alpha, val = patch
        y0, y1, x0, x1 = box
        roi = frame[y0:y1, x0:x1]
        comp = roi * (1.0 - alpha) + val
        roi[...] = np.clip(comp + 0.5, 0, 255).astype(np.uint8)
        return box

    def _robot_patches(self, poses: Array, vel: Array, exposure_s: float, gain: float
                       ) -> list[_Patch | None]:
        """Every robot's top plate sampled over its sub-exposure poses, without reading the
        frame: per robot its box, coverage (alpha) and premultiplied value (None: not in view).
        The poses and boxes of all robots are worked out together (their small numpy was a
        third of the drawing, robot by robot); each robot is then sampled on its own."""
        subs = self._subposes(poses, vel, exposure_s)
        return [None if box is None else self._sample_patch(sp, sub, box, gain)
                for sp, sub, box in zip(self._sprites, subs, self._boxes(subs), strict=True)]

    def _subposes(self, poses: Array, vel: Array, exposure_s: float) -> list[Array]:
        """Each robot's poses over the exposure (k, 3): more the more its plate smears."""
        blur_px = (np.abs(vel[:, 0]) + np.abs(vel[:, 1]) * self._side_m / 2) * exposure_s \
            * self._px_per_m
        ks = np.minimum(12, 1 + np.ceil(blur_px * 2.0)).astype(int)
        moving = np.flatnonzero(ks > 1)
        out = [poses[i][None] for i in range(len(poses))]
        if len(moving):
            k = ks[moving]
            dts = np.concatenate([np.linspace(-exposure_s / 2, exposure_s / 2, n) for n in k])
            sub = integrate_unicycle(np.repeat(poses[moving], k, 0),
                                     np.repeat(vel[moving, 0], k), np.repeat(vel[moving, 1], k),
                                     dts)  # type: ignore[arg-type]
            for i, part in zip(moving, np.split(sub, np.cumsum(k)[:-1]), strict=True):
                out[i] = part
        return out

    def _boxes(self, subs: list[Array]) -> list[Box | None]:
        """The pixels each robot's plate may cover over its exposure (None: not in view)."""
        ends = [sub[[0, -1]] if len(sub) > 1 else sub for sub in subs]
        counts = [len(e) for e in ends]
        e = np.concatenate(ends)
        c, s = np.cos(e[:, 2]), np.sin(e[:, 2])
        h2 = np.repeat(self._side_m / 2, counts)
        sq = h2[:, None, None] * _CORNER_SIGNS[None]
        wx = e[:, None, 0] + c[:, None] * sq[:, :, 0] - s[:, None] * sq[:, :, 1]
        wy = e[:, None, 1] + s[:, None] * sq[:, :, 0] + c[:, None] * sq[:, :, 1]
        z = np.repeat(np.repeat(self._height_m, counts), 4)
        uvs = self.calib.project(np.stack([wx.ravel(), wy.ravel(), z], axis=1))
        out: list[Box | None] = []
        m = 2
        for uv in np.split(uvs, 4 * np.cumsum(counts)[:-1]):
            if not np.all(np.isfinite(uv)):
                out.append(None)
                continue
            x0 = max(int(uv[:, 0].min()) - m, 0)
            y0 = max(int(uv[:, 1].min()) - m, 0)
            x1 = min(int(uv[:, 0].max()) + m + 2, self.width)
            y1 = min(int(uv[:, 1].max()) + m + 2, self.height)
            out.append(None if x1 - x0 < 2 or y1 - y0 < 2 else (y0, y1, x0, x1))
        return out

    def _sample_patch(self, sp: _RobotSprite, sub: Array, box: Box, gain: float) -> _Patch:
        """One robot's plate sampled at its sub-exposure poses `sub` over the pixels `box`."""
        y0, y1, x0, x1 = box
        ss = self.ss
        nm = self._nmap[y0 * ss:y1 * ss, x0 * ss:x1 * ss]
        value = alpha = None
        for p in sub:
            # world (X, Y) -> robot local (mx, my), +y to the front -> texel (col, row)
            a = p[2] - np.pi / 2
            ca, sa = np.cos(a), np.sin(a)
            local = np.array([[ca, sa, -(ca * p[0] + sa * p[1])],
                              [-sa, ca, sa * p[0] - ca * p[1]],
                              [0.0, 0.0, 1.0]])
            tc = cv2.perspectiveTransform(nm, sp.tex_from_local @ local @ sp.hinv)
            v, a = _sample_sprite(sp, tc)
            if value is None or alpha is None:
                value, alpha = v, a
            else:
                cv2.add(value, v, dst=value)
                cv2.add(alpha, a, dst=alpha)
        assert value is not None and alpha is not None
        if len(sub) > 1:
            value *= 1.0 / len(sub)
            alpha *= 1.0 / len(sub)
        # Down to pixels and through the lens plane by plane: OpenCV's one-channel paths are
        # the quick ones (their sums agree with the two-channel paths' to a unit in the last
        # place of a float32, far below a grey level).
        size, blur = (x1 - x0, y1 - y0), self.effects.optics_blur_px
        value = cv2.resize(value, size, interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, size, interpolation=cv2.INTER_AREA)
        if blur > 0:
            value = cv2.GaussianBlur(value, (0, 0), blur)
            alpha = cv2.GaussianBlur(alpha, (0, 0), blur)
        val = value * (self._vignette[y0:y1, x0:x1] * gain)
        return (y0, y1, x0, x1), alpha, val

    def _draw_occluder(self, frame: Array, pose: Array, sp: _RobotSprite) -> Box | None:
        """Something (a hand, a cable) between camera and marker: a dark blob over it; returns
        the pixels it may have changed. Its angle comes from a generator of its own, so a
        robot covered by a mission does not shift the frames' random draws."""
        uv = self.calib.project(np.array([[pose[0], pose[1], sp.height_m]]))[0]
        if not np.all(np.isfinite(uv)):
            return None
        f = float(self.calib.camera_matrix[0, 0])
        r = int(sp.marker_size_m * 0.9 * f / (self.calib.centre[2] - sp.height_m))
        ang = float(self._occluder_rng.uniform(0, 180))
        cx, cy = int(uv[0]), int(uv[1])
        cv2.ellipse(frame, (cx, cy), (r, int(r * 0.7)), ang, 0, 360, 70.0, -1)
        y0, y1 = max(cy - r - 2, 0), min(cy + r + 3, self.height)
        x0, x1 = max(cx - r - 2, 0), min(cx + r + 3, self.width)
        return (y0, y1, x0, x1) if y1 > y0 and x1 > x0 else None


# ---------------------------------------------------------------------- test and bench scenes

def accuracy_camera() -> CameraCalibration:
    """The camera of the accuracy figures: 1280x720, f = 1000 px, 2.2 m above the floor,
    tilted 8 degrees, the default lens distortion; it sees about 2.7 x 1.5 m of the arena."""
    from nxtform.vision.calibration import default_camera

    return default_camera(arena_centre=(2.0, 1.5), height_m=2.2, f_px=1000.0, tilt_deg=8.0)


@dataclass(frozen=True)
class CircleScene:
    """Robots each driving a circle of `radius_m` about a grid point at speed `speed_mps`
    (0 for still robots, which then keep their start heading)."""

    centres: Array  # (N, 2)
    phase: Array  # (N,) start angle on the circle
    radius_m: float = 0.15
    speed_mps: float = 0.3

    @staticmethod
    def grid(n: int, x: tuple[float, float], y: tuple[float, float], rows: int = 2,
             seed: int = 0, **kw: float) -> CircleScene:
        """n circles on a grid of `rows` rows over the box x, y."""
        rng = np.random.default_rng(seed)
        cols = int(np.ceil(n / rows))
        gx, gy = np.meshgrid(np.linspace(*x, cols), np.linspace(*y, rows))
        centres = np.column_stack([gx.ravel(), gy.ravel()])[:n]
        return CircleScene(centres, rng.uniform(-np.pi, np.pi, n), **kw)  # type: ignore[arg-type]

    def poses(self, t: float) -> Array:
        """Poses (N, 3) at time t (heading along the circle, counter-clockwise)."""
        w = self.speed_mps / self.radius_m
        a = self.phase + w * t
        pos = self.centres + self.radius_m * np.column_stack([np.cos(a), np.sin(a)])
        return np.column_stack([pos, wrap(a + np.pi / 2)])

    def velocities(self) -> Array:
        """(v, w) (N, 2) of every robot."""
        n = len(self.centres)
        return np.tile([self.speed_mps, self.speed_mps / self.radius_m], (n, 1))


def mixed_fleet(n: int = 10) -> FleetConfig:
    """n mock robots alternating 8 cm and 5 cm markers, all at 0.12 m (the accuracy set-up)."""
    import dataclasses

    from nxtform.config import mock_fleet

    base = mock_fleet(n)
    robots = tuple(
        dataclasses.replace(r, marker_size_m=0.08 if i % 2 == 0 else 0.05)
        for i, r in enumerate(base.robots)
    )
    return dataclasses.replace(base, robots=robots)


# ---------------------------------------------------------------------- ChArUco board views

class BoardViews:
    """Renders a ChArUco board held in front of a camera at poses that cover the image."""

    def __init__(self, calib: CameraCalibration, board: cv2.aruco.CharucoBoard,
                 effects: CameraEffects | None = None, seed: int = 0, px_per_square: int = 80):
        self.calib = calib
        self.board = board
        self.effects = effects or CameraEffects()
        self.rng = np.random.default_rng(seed)
        cols, rows = board.getChessboardSize()
        self.square_m = float(board.getSquareLength())
        self.margin_px = px_per_square // 2
        m2 = 2 * self.margin_px
        size = (cols * px_per_square + m2, rows * px_per_square + m2)
        tex = board.generateImage(size, marginSize=self.margin_px).astype(np.float32)
        self.texture = 20.0 + tex * (225.0 / 255.0)
        self.texel_m = self.square_m / px_per_square
        self.size_m = (cols * self.square_m, rows * self.square_m)
        self._nmap = _normalized_map(calib, SS)

    def pose_for(self, u: float, v: float, distance: float, tilt: tuple[float, float, float]
                 ) -> tuple[Array, Array]:
        """Board pose (R board->camera, t) with its centre on the ray of pixel (u, v)."""
        n = self.calib.normalized(np.array([[u, v]]))[0]
        ray = np.array([n[0], n[1], 1.0])
        centre = ray / np.linalg.norm(ray) * distance
        r, _ = cv2.Rodrigues(np.asarray(tilt, float))
        offset = r @ np.array([self.size_m[0] / 2, self.size_m[1] / 2, 0.0])
        return r, centre - offset

    def render(self, r_board: Array, t_board: Array) -> Array:
        """A grey uint8 image of the board at that pose, with the camera's noise and blur."""
        m = self.margin_px
        tex_from_board = np.array([[1 / self.texel_m, 0, m - 0.5],
                                   [0, 1 / self.texel_m, m - 0.5],
                                   [0, 0, 1.0]])
        img = render_plane(self.calib, _prefilter(self.texture, 1.0), tex_from_board,
                           r_board, t_board, 120.0, self._nmap)
        if self.effects.optics_blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.effects.optics_blur_px)
        img += self.rng.normal(0, self.effects.noise_std, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def covering_views(self, count: int, distance: tuple[float, float] = (0.45, 0.8),
                       max_tilt_deg: float = 35.0) -> list[Array]:
        """`count` views with board centres spread over the whole image, tilted at random."""
        w, h = self.calib.image_size
        gx = int(np.ceil(np.sqrt(count * w / h)))
        gy = int(np.ceil(count / gx))
        us = np.linspace(0.12 * w, 0.88 * w, gx)
        vs = np.linspace(0.15 * h, 0.85 * h, gy)
        out = []
        for k in range(count):
            u, v = us[k % gx], vs[(k // gx) % gy]
            tilt = np.radians(self.rng.uniform(-max_tilt_deg, max_tilt_deg, 3) * [1, 1, 0.5])
            d = self.rng.uniform(*distance)
            out.append(self.render(*self.pose_for(u, v, d, tuple(tilt))))
        return out
