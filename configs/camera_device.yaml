# The overhead camera as a device (hardware runs; a dry run's camera is the world's).
# nxtform fly reads this with calibration/camera.yaml: width and height must be the size the
# camera was calibrated at. NXTFORM_CAMERA_INDEX overrides `index`.
index: 0          # /dev/video<index>
width: 1280
height: 720
fps: 30
fourcc: MJPG      # most USB cameras give 30 fps at 720p only as MJPG
# Fixed settings keep marker edges stable from frame to frame (docs/vision.md). Leave a key
# out, or null, to keep the driver's automatic setting.
exposure: null    # driver units (V4L2: 100 us steps), e.g. 40 for 4 ms: short, less blur
gain: null
focus: null       # a fixed focus, e.g. 0 for infinity on many webcams
