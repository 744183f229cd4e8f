"""The synthetic camera's fast paths draw exactly what the straightforward code draws.

The reference is computed here, not stored: the sprite sampled by one plain 2-channel
cv2.remap on the float texel coordinates, and the ground truth's corners projected eagerly.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hw_mock import camera as camera_mod
from hw_mock.camera import CameraEffects, SyntheticCamera, accuracy_camera, mixed_fleet
from nxtform.config import load_arena
from nxtform.geometry import integrate_unicycle

ARENA = load_arena("configs/arena.yaml")


def _plain_remap(sp: camera_mod._RobotSprite, tc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The computation _sample_sprite replaces: one 2-channel remap, as its two planes."""
    both = cv2.remap(sp.texture, tc, None, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return np.ascontiguousarray(both[..., 0]), np.ascontiguousarray(both[..., 1])


def _plain_patch(cam: SyntheticCamera, sp: camera_mod._RobotSprite, pose: np.ndarray,
                 vel: np.ndarray, exposure_s: float, gain: float):
    """The straightforward drawing of one robot's patch, robot by robot, with the plain
    2-channel remap: what `SyntheticCamera._robot_patches` computes for all robots at once."""
    blur_px = (abs(vel[0]) + abs(vel[1]) * sp.side_m / 2) * exposure_s * sp.px_per_m
    k = int(min(12, 1 + np.ceil(blur_px * 2.0)))
    if k > 1:
        dts = np.linspace(-exposure_s / 2, exposure_s / 2, k)
        sub = integrate_unicycle(np.repeat(pose[None], k, 0), np.full(k, vel[0]),
                                 np.full(k, vel[1]), dts)  # type: ignore[arg-type]
        ends = sub[[0, -1]]
    else:
        sub = ends = pose[None]
    c, s = np.cos(ends[:, 2]), np.sin(ends[:, 2])
    h2 = sp.side_m / 2
    sq = np.array([[-h2, -h2], [h2, -h2], [h2, h2], [-h2, h2]])
    wx = ends[:, None, 0] + c[:, None] * sq[None, :, 0] - s[:, None] * sq[None, :, 1]
    wy = ends[:, None, 1] + s[:, None] * sq[None, :, 0] + c[:, None] * sq[None, :, 1]
    uv = cam.calib.project(np.stack([wx.ravel(), wy.ravel(), np.full(wx.size, sp.height_m)],
                                    axis=1))
    if not np.all(np.isfinite(uv)):
        return None
    x0, y0 = max(int(uv[:, 0].min()) - 2, 0), max(int(uv[:, 1].min()) - 2, 0)
    x1 = min(int(uv[:, 0].max()) + 4, cam.width)
    y1 = min(int(uv[:, 1].max()) + 4, cam.height)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    ss = cam.ss
    nm = cam._nmap[y0 * ss:y1 * ss, x0 * ss:x1 * ss]
    value = alpha = None
    for p in sub:
        a = p[2] - np.pi / 2
        ca, sa = np.cos(a), np.sin(a)
        local = np.array([[ca, sa, -(ca * p[0] + sa * p[1])],
                          [-sa, ca, sa * p[0] - ca * p[1]],
                          [0.0, 0.0, 1.0]])
        v, a = _plain_remap(sp, cv2.perspectiveTransform(nm, sp.tex_from_local @ local @ sp.hinv))
        if value is None:
            value, alpha = v, a
        else:
            cv2.add(value, v, dst=value)
            cv2.add(alpha, a, dst=alpha)
    if len(sub) > 1:
        value *= 1.0 / len(sub)
        alpha *= 1.0 / len(sub)
    size, blur = (x1 - x0, y1 - y0), cam.effects.optics_blur_px
    value = cv2.GaussianBlur(cv2.resize(value, size, interpolation=cv2.INTER_AREA), (0, 0), blur)
    alpha = cv2.GaussianBlur(cv2.resize(alpha, size, interpolation=cv2.INTER_AREA), (0, 0), blur)
    return (y0, y1, x0, x1), alpha, value * (cam._vignette[y0:y1, x0:x1] * gain)


def _cases(n: int, count: int) -> list[tuple]:
    """Poses over the view (some half out of it), speeds from still to blurred, exposures."""
    rng = np.random.default_rng(11)
    out = []
    for k in range(count):
        poses = np.column_stack([rng.uniform(0.5, 3.5, n), rng.uniform(0.6, 2.4, n),
                                 rng.uniform(-4, 4, n)])
        if k % 7 == 0:
            poses[0, :2] = [0.62, 0.75]  # at the image edge: a clipped patch
        speed = [0.0, 0.05, 0.3, 1.5][k % 4]
        vel = np.column_stack([rng.uniform(-speed, speed, n), rng.uniform(-3, 3, n) * speed])
        exposure = [0.002, 0.004, 0.016][k % 3]
        visible = rng.random(n) > 0.15
        out.append((poses, 0.1 * k, vel, exposure, visible))
    return out


@pytest.fixture(scope="module")
def cam() -> SyntheticCamera:
    return SyntheticCamera(accuracy_camera(), mixed_fleet(5), ARENA,
                           CameraEffects(occlusion_prob=0.1), seed=3)


def _render_all(cam: SyntheticCamera, cases: list[tuple]) -> list[tuple]:
    cam.rng = np.random.default_rng(5)
    cam._occluder_rng = np.random.default_rng(6)
    return [cam.render(p, t, v, exposure_s=e, visible=vis) for p, t, v, e, vis in cases]


def test_frames_are_byte_identical_to_the_plain_remap(cam: SyntheticCamera,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    cases = _cases(5, 60)
    fast = _render_all(cam, cases)
    monkeypatch.setattr(camera_mod, "_sample_sprite", _plain_remap)
    plain = _render_all(cam, cases)
    drawn = 0
    for (a, _), (b, _) in zip(fast, plain, strict=True):
        assert a.dtype == b.dtype == np.uint8 and a.tobytes() == b.tobytes()
        drawn += int((a != cam._background_u8).any())
    assert drawn == len(cases)


def test_noise_on_the_drawn_pixels_is_noise_on_the_whole_finished_frame(
        cam: SyntheticCamera) -> None:
    """compose puts the noise on the pixels robots and occluders cover; the reference draws
    them on the clean floor and puts the noise on the whole frame afterwards."""
    cases = _cases(5, 40)
    for k, (poses, t, vel, exposure, visible) in enumerate(cases):
        if k % 5 == 0:  # two robots on top of each other: their boxes overlap
            poses[1] = poses[0] + [0.03, 0.02, 0.5]
        prep = cam.prepare(t)
        assert prep.noise is not None
        ref = prep.clean.copy()
        occluder_state = cam._occluder_rng.bit_generator.state
        for i, sp in enumerate(cam._sprites):
            cam._paste(ref, _plain_patch(cam, sp, poses[i], vel[i], exposure, prep.gain))
        for i in np.flatnonzero(~visible | prep.occluded):
            cam._draw_occluder(ref, poses[i], cam._sprites[i])
        ref = cv2.subtract(cv2.add(ref, prep.noise[0]), prep.noise[1])
        cam._occluder_rng.bit_generator.state = occluder_state
        img, _ = cam.compose(prep, poses, vel, exposure, visible)
        assert img.tobytes() == ref.tobytes()


def test_sampling_alone_is_bit_identical(cam: SyntheticCamera) -> None:
    rng = np.random.default_rng(2)
    for sp in cam._sprites:
        side = sp.texture.shape[0]
        # Coordinates over and around the sprite, with fractions of every 1/32 texel step.
        tc = rng.uniform(-3, side + 3, (97, 131, 2)).astype(np.float32)
        tc[:4] = np.round(tc[:4] * 32) / 32 + 1 / 64
        for a, b in zip(camera_mod._sample_sprite(sp, tc), _plain_remap(sp, tc), strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_lazy_truth_equals_the_eager_truth(cam: SyntheticCamera) -> None:
    cases = _cases(5, 20)
    for (poses, t, _, _, vis), (_, truth) in zip(cases, _render_all(cam, cases), strict=True):
        corners = cam.marker_corners(poses)
        w, h = cam.width, cam.height
        inside = np.all((corners[..., 0] >= 2) & (corners[..., 0] <= w - 3)
                        & (corners[..., 1] >= 2) & (corners[..., 1] <= h - 3), axis=1)
        poses[:] = 0.0  # the truth keeps its own copy of the poses
        assert truth.t == t and truth.corners_px.tobytes() == corners.tobytes()
        assert np.array_equal(truth.visible, inside & ~truth.occluded)
        assert truth.occluded[~vis].all()


def _map_2d(calib, ss: int) -> np.ndarray:
    """The undistortion map as the plain 2-D bilinear interpolation of the 2 px grid."""
    w, h = calib.image_size
    gu = np.arange(-4.0, w + 5.0, 2.0)
    gv = np.arange(-4.0, h + 5.0, 2.0)
    pts = np.stack(np.meshgrid(gu, gv), axis=-1).reshape(-1, 1, 2)
    grid = cv2.undistortPoints(pts, calib.camera_matrix, calib.dist_coeffs,
                               criteria=camera_mod.UNDISTORT_CRITERIA).reshape(len(gv), len(gu), 2)
    fu = ((np.arange(w * ss) + 0.5) / ss - 0.5 - gu[0]) / 2.0
    fv = ((np.arange(h * ss) + 0.5) / ss - 0.5 - gv[0]) / 2.0
    iu, iv = np.floor(fu).astype(int), np.floor(fv).astype(int)
    au, av = (fu - iu)[None, :, None], (fv - iv)[:, None, None]
    top = grid[iv][:, iu] * (1 - au) + grid[iv][:, iu + 1] * au
    bottom = grid[iv + 1][:, iu] * (1 - au) + grid[iv + 1][:, iu + 1] * au
    return (top * (1 - av) + bottom * av).astype(np.float32)


@pytest.mark.parametrize("ss", [1, 2, 3])
def test_the_separable_undistortion_map_equals_the_2d_one(ss: int) -> None:
    from nxtform.vision.calibration import default_camera

    calib = default_camera(image_size=(203, 117), f_px=180.0, tilt_deg=8.0)
    fast, plain = camera_mod._normalized_map(calib, ss), _map_2d(calib, ss)
    assert fast.shape == plain.shape == (117 * ss, 203 * ss, 2)
    assert fast.tobytes() == plain.tobytes()


def test_all_robots_at_once_is_robot_by_robot_bit_for_bit(cam: SyntheticCamera) -> None:
    """The patches of every robot worked out together are the straightforward per-robot
    drawing's, every box and every float (still, slow, blurred, clipped and out of view)."""
    cases = _cases(5, 80)
    cases.append((np.array([[-9.0, -9.0, 0.0], [2.0, 1.5, 1.0], [50.0, 1.0, 0.0],
                            [2.1, 1.6, -2.0], [1.0, 1.0, 3.0]]), 0.0, np.zeros((5, 2)), 0.004,
                  np.ones(5, bool)))  # two robots far out of the view
    drawn = 0
    for poses, _, vel, exposure, _ in cases:
        got = cam._robot_patches(poses, vel, exposure, 1.07)
        for i, sp in enumerate(cam._sprites):
            ref = _plain_patch(cam, sp, poses[i], vel[i], exposure, 1.07)
            assert (got[i] is None) == (ref is None)
            if ref is not None:
                assert got[i][0] == ref[0]
                for a, b in zip(got[i][1:], ref[1:], strict=True):
                    assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
                drawn += 1
    assert drawn > 300
