# Camera calibration written by `nxtform calibrate`; units: pixels, metres.
# rvec, tvec map world (floor, z up) to camera: X_cam = R(rvec) X_world + tvec.
image_size: [1280, 720]
camera_matrix:
- [650.0, 0.0, 639.5]
- [0.0, 650.0, 359.5]
- [0.0, 0.0, 1.0]
dist_coeffs: [-0.06, 0.015, 0.0004, -0.0003, 0.0]
rvec: [3.124139361069852, 0.0, 0.0]
tvec: [-2.0, 1.499771542734587, 2.874263141671407]
rms_reprojection_px: 0.0
