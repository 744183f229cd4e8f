# Camera calibration written by `nxtform calibrate`; units: pixels, metres.
# rvec, tvec map world (floor, z up) to camera: X_cam = R(rvec) X_world + tvec.
image_size: [640, 360]
camera_matrix:
- [560.0, 0.0, 319.5]
- [0.0, 560.0, 179.5]
- [0.0, 0.0, 1.0]
dist_coeffs: [-0.06, 0.015, 0.0004, -0.0003, 0.0]
rvec: [3.0368728984701354, 0.0, 0.0]
tvec: [-1.9999999999999998, 1.4917828430524098, 1.4520205524001462]
rms_reprojection_px: 0.0
