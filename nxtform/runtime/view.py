"""Live view of a run: annotated frames, an MJPEG server for a browser, a video file sink.

The headless OpenCV wheel opens no window, so the view is served over HTTP on loopback
(`MjpegServer`, open its `.url` in a browser) and/or written to a video file (`VideoSink`).
`ViewAnnotator` draws the robots, their slots, the errors and the target's path on a frame.

Neither sink ever does heavy work on the caller's (control loop's) thread: `publish` and
`write` only hand over a reference to the image, so **do not modify an image after handing it
over** (`ViewAnnotator.draw` returns a fresh image every call). JPEG encoding and video
writing run on daemon threads; frames are dropped, never queued without bound, when the
consumers are slow.
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import queue
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from nxtform.geometry import Array
from nxtform.vision.calibration import CameraCalibration

# BGR colours of the overlay.
SEEN_BGR = (60, 200, 60)  # robot measured in this frame
COAST_BGR = (0, 165, 255)  # robot coasting / not seen (orange)
SLOT_BGR = (255, 255, 0)  # slot cross (cyan)
LINK_BGR = (235, 235, 235)  # robot -> slot line
TARGET_BGR = (255, 80, 200)  # target path
BAR_BGR = (30, 30, 30)  # text bar background
TEXT_BGR = (245, 245, 245)

FONT = cv2.FONT_HERSHEY_SIMPLEX
BAR_H = 24  # text bar height, pixels


def _to_bgr(image: Array) -> Array:
    """A fresh BGR uint8 copy of a grey (H, W) / (H, W, 1) or BGR (H, W, 3) uint8 image."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got dtype {img.dtype}")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        return cv2.cvtColor(img.reshape(img.shape[:2]), cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return img.copy()
    raise ValueError(f"expected a grey (H, W) or BGR (H, W, 3) image, got shape {img.shape}")


class ViewAnnotator:
    """Draws the fleet's state on camera frames.

    Robots are drawn where the camera sees their markers (at their marker heights), slots at
    the marker height of the robot assigned to them (so a robot on its slot covers the cross),
    and the target path at the mean marker height.
    """

    def __init__(self, calib: CameraCalibration, names: list[str], marker_heights: Array,
                 robot_radius_m: float = 0.05, arrow_m: float = 0.12) -> None:
        """`names` and `marker_heights` (N,) are in fleet order (the order of `draw`'s rows)."""
        self.calib = calib
        self.names = [str(n) for n in names]
        self.heights = np.asarray(marker_heights, float).reshape(-1)
        if len(self.heights) != len(self.names):
            raise ValueError(f"got {len(self.names)} names but {len(self.heights)} marker heights")
        self.robot_radius_m = float(robot_radius_m)
        self.arrow_m = float(arrow_m)
        self.target_height = float(self.heights.mean()) if len(self.heights) else 0.0
        self._R = calib.rotation
        self._f = float(calib.camera_matrix[0, 0])
        # Points whose normalized radius is far outside the image are not drawn: the distortion
        # polynomial can fold them back into the picture.
        w, h = calib.image_size
        corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
        r_max = float(np.linalg.norm(calib.normalized(corners), axis=1).max())
        self._r2_max = (1.25 * r_max) ** 2
        self._lim = 4 * max(w, h)  # clip pixel coordinates for cv2's int drawing

    def _project(self, pts: Array) -> tuple[Array, Array, Array]:
        """Pixels (M, 2) int32, drawable mask (M,) and depth (M,) of world points (M, 3)."""
        cam = pts @ self._R.T + self.calib.tvec
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = (cam[:, 0] ** 2 + cam[:, 1] ** 2) / (z * z)
        ok = np.isfinite(pts).all(axis=1) & (z > 1e-6) & (r2 <= self._r2_max)
        uv = np.zeros((len(pts), 2))
        if np.any(ok):
            uv[ok] = self.calib.project(pts[ok])
        ok &= np.isfinite(uv).all(axis=1)
        uv = np.clip(np.nan_to_num(uv), -self._lim, self._lim)
        return np.rint(uv).astype(np.int32), ok, z

    def draw(self, image: Array, poses: Array, seen: Array, slots: Array,
             target_xy_history: Array, errors_m: Array, t: float, status: str) -> Array:
        """A new BGR image: `image` (grey or BGR uint8, not modified) with the overlay.

        `poses` (N, 3) x, y, theta; `seen` (N,) True if measured in this frame (else coasting,
        drawn orange); `slots` (N, 2) each robot's slot in world xy; `target_xy_history` (K, 2)
        the target's recent positions (oldest first); `errors_m` (N,) distance to slot (NaN
        for none). Rows with non-finite values are skipped.
        """
        out = _to_bgr(image)
        h, w = out.shape[:2]
        if (w, h) != self.calib.image_size:
            cw, ch = self.calib.image_size
            raise ValueError(f"frame is {w}x{h} but the camera calibration is for {cw}x{ch}")
        n = len(self.names)
        poses = np.asarray(poses, float).reshape(-1, 3)
        slots = np.asarray(slots, float).reshape(-1, 2)
        seen = np.asarray(seen, bool).reshape(-1)
        errors = np.asarray(errors_m, float).reshape(-1)
        hist = np.asarray(target_xy_history, float).reshape(-1, 2)
        for label, arr in (("poses", poses), ("seen", seen), ("slots", slots),
                           ("errors_m", errors)):
            if len(arr) != n:
                raise ValueError(f"{label}: expected {n} rows (one per robot), got {len(arr)}")

        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        tips = poses[:, :2] + self.arrow_m * np.column_stack([c, s])
        pts = np.concatenate([
            np.column_stack([poses[:, :2], self.heights]),
            np.column_stack([tips, self.heights]),
            np.column_stack([slots, self.heights]),
            np.column_stack([hist, np.full(len(hist), self.target_height)]),
        ])
        uv, ok, z = self._project(pts)
        rob, tip, slot, tgt = (slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n),
                               slice(3 * n, None))
        uv_r, uv_t, uv_s, uv_h = uv[rob], uv[tip], uv[slot], uv[tgt]
        ok_r, ok_t, ok_s, ok_h = ok[rob], ok[tip], ok[slot], ok[tgt]

        # Target path (behind everything else), current target as a dot.
        path = uv_h[ok_h]
        if len(path) >= 2:
            cv2.polylines(out, [path.reshape(-1, 1, 2)], False, TARGET_BGR, 2, cv2.LINE_AA)
        if len(path):
            cv2.circle(out, (int(path[-1, 0]), int(path[-1, 1])), 5, TARGET_BGR, -1, cv2.LINE_AA)

        # Links robot -> slot with the error, then the slots' crosses over them.
        for i in np.flatnonzero(ok_s & ok_r):
            rx, ry, sx, sy = int(uv_r[i, 0]), int(uv_r[i, 1]), int(uv_s[i, 0]), int(uv_s[i, 1])
            cv2.line(out, (rx, ry), (sx, sy), LINK_BGR, 1, cv2.LINE_AA)
            if math.isfinite(errors[i]):
                _label(out, f"{errors[i] * 100:.1f} cm", ((rx + sx) // 2 + 6, (ry + sy) // 2 - 4),
                       LINK_BGR)
        for i in np.flatnonzero(ok_s):
            cv2.drawMarker(out, (int(uv_s[i, 0]), int(uv_s[i, 1])), SLOT_BGR, cv2.MARKER_CROSS,
                           14, 2, cv2.LINE_8)

        # Robots: a ring with a filled centre and a heading arrow, name above.
        for i in range(n):
            if not ok_r[i]:
                continue
            col = SEEN_BGR if seen[i] else COAST_BGR
            rx, ry = int(uv_r[i, 0]), int(uv_r[i, 1])
            rad = max(4, round(self.robot_radius_m * self._f / z[i]))
            cv2.circle(out, (rx, ry), rad, col, 2, cv2.LINE_AA)
            cv2.circle(out, (rx, ry), 3, col, -1, cv2.LINE_8)
            if ok_t[i]:
                cv2.arrowedLine(out, (rx, ry), (int(uv_t[i, 0]), int(uv_t[i, 1])), col, 2,
                                cv2.LINE_AA, tipLength=0.3)
            _label(out, self.names[i], (rx - rad, ry - rad - 4), col)

        # Text bar.
        fin = np.isfinite(errors)
        if np.any(fin):
            k = int(np.argmax(np.where(fin, errors, -np.inf)))
            err = (f"mean {errors[fin].mean() * 100:.1f} cm | worst {errors[k] * 100:.1f} cm "
                   f"({self.names[k]})")
        else:
            err = "mean -- | worst --"
        text = f"t {t:8.2f} s | {status} | {err} | seen {int(seen.sum())}/{n}"
        cv2.rectangle(out, (0, 0), (w - 1, BAR_H - 1), BAR_BGR, -1)
        cv2.putText(out, text, (6, BAR_H - 7), FONT, 0.5, TEXT_BGR, 1, cv2.LINE_AA)
        return out


def _label(img: Array, text: str, org: tuple[int, int], colour: tuple[int, int, int]) -> None:
    """Small text with a dark outline, legible on any floor."""
    cv2.putText(img, text, org, FONT, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, FONT, 0.45, colour, 1, cv2.LINE_AA)


# ---------------------------------------------------------------------- MJPEG over HTTP

BOUNDARY = "frame"
_PAGE = (
    b"<!doctype html><html><head><meta charset='utf-8'><title>nxtform live view</title></head>"
    b"<body style='margin:0;background:#222'>"
    b"<img src='/stream' style='display:block;max-width:100%;margin:auto' alt='live view'>"
    b"</body></html>"
)
_WAIT_S = 0.25  # poll period of every wait, so that close() is noticed quickly


def _loopback(host: str) -> tuple[str, int]:
    """(address, family) of a loopback `host`, or ValueError naming the host."""
    if host == "localhost":
        return "127.0.0.1", socket.AF_INET
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(
            f"MjpegServer: host {host!r} is not a loopback address; the live view is served "
            "on loopback only (127.0.0.1, ::1 or localhost)"
        ) from None
    if not ip.is_loopback:
        raise ValueError(
            f"MjpegServer: refusing to bind {host!r}: not a loopback address (use 127.0.0.1, "
            "::1 or localhost; reach it from elsewhere through an SSH tunnel)"
        )
    return str(ip), socket.AF_INET6 if ip.version == 6 else socket.AF_INET


class _HttpServer(ThreadingHTTPServer):
    """The HTTP server of one MjpegServer; handler threads are daemons, never joined."""

    daemon_threads = True
    block_on_close = False
    allow_reuse_address = True
    owner: MjpegServer


class _Handler(BaseHTTPRequestHandler):
    """GET /, /stream and /frame.jpg."""

    server: _HttpServer
    timeout = 5.0  # socket timeout: a stalled client is dropped after this
    protocol_version = "HTTP/1.0"

    def setup(self) -> None:
        """Register the connection so that close() can cut it."""
        super().setup()
        self.server.owner._track(self.connection, True)

    def finish(self) -> None:
        """Unregister the connection."""
        self.server.owner._track(self.connection, False)
        with contextlib.suppress(OSError):
            super().finish()

    def log_message(self, format: str, *args: object) -> None:
        """Silence the per-request log on stderr."""

    def do_GET(self) -> None:
        """Route a GET."""
        path = self.path.split("?", 1)[0]
        try:
            if path in ("/", "/index.html"):
                self._send(200, "text/html; charset=utf-8", _PAGE)
            elif path == "/frame.jpg":
                jpeg = self.server.owner._latest_jpeg()
                if jpeg is None:
                    self._send(503, "text/plain; charset=utf-8", b"no frame published yet\n")
                else:
                    self._send(200, "image/jpeg", jpeg)
            elif path == "/stream":
                self._stream()
            else:
                self._send(404, "text/plain; charset=utf-8", b"not found\n")
        except (OSError, ValueError):  # client gone, timed out, or the socket was cut on close
            self.close_connection = True

    def _send(self, code: int, ctype: str, body: bytes) -> None:
        """A whole response."""
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _stream(self) -> None:
        """multipart/x-mixed-replace of JPEG parts, the newest frame each time."""
        owner = self.server.owner
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        owner._client(+1)
        try:
            last = -1
            while True:
                item = owner._next_jpeg(last)
                if item is None:
                    return
                seq, jpeg = item
                if seq == last:
                    continue
                head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                        f"Content-Length: {len(jpeg)}\r\n\r\n").encode()
                self.wfile.write(head + jpeg + b"\r\n")
                last = seq
        finally:
            owner._client(-1)


class MjpegServer:
    """Serves the newest published frame as MJPEG over HTTP on a loopback address.

    `GET /` is a page showing the stream, `GET /stream` the multipart/x-mixed-replace stream
    (at most `max_fps` frames a second, slow clients skip frames), `GET /frame.jpg` the latest
    frame (503 before the first one). Frames are JPEG-encoded on an encoder thread (only while
    a stream client is connected) or on the HTTP thread that asks for /frame.jpg.
    """

    def __init__(self, port: int = 0, host: str = "127.0.0.1", quality: int = 80,
                 max_fps: float = 15) -> None:
        """Check the settings; nothing is bound before `start()`."""
        self._addr, self._family = _loopback(host)
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"MjpegServer: port must be 0..65535, got {port}")
        if not 1 <= int(quality) <= 100:
            raise ValueError(f"MjpegServer: quality must be 1..100, got {quality}")
        if not max_fps > 0:
            raise ValueError(f"MjpegServer: max_fps must be > 0, got {max_fps}")
        self.host = host
        self._want_port = int(port)
        self.quality = int(quality)
        self.max_fps = float(max_fps)
        self._lock = threading.Lock()
        self._raw_cond = threading.Condition(self._lock)  # new raw frame / client joined
        self._jpeg_cond = threading.Condition(self._lock)  # new JPEG
        self._encode_lock = threading.Lock()
        self._raw: Array | None = None
        self._raw_seq = 0
        self._jpeg: bytes | None = None
        self._jpeg_seq = 0
        self._clients = 0
        self._conns: set[socket.socket] = set()
        self._closing = False
        self._stop = threading.Event()
        self._httpd: _HttpServer | None = None
        self._threads: list[threading.Thread] = []
        self.frames_published = 0
        self.frames_encoded = 0

    # ------------------------------------------------------------------ public
    @property
    def port(self) -> int:
        """The bound port (the one chosen by the OS when 0 was asked)."""
        if self._httpd is None:
            raise RuntimeError("MjpegServer: not started")
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        """Address of the page, e.g. http://127.0.0.1:8080/."""
        host = f"[{self._addr}]" if self._family == socket.AF_INET6 else self._addr
        return f"http://{host}:{self.port}/"

    @property
    def clients(self) -> int:
        """Stream clients connected now."""
        with self._lock:
            return self._clients

    def start(self) -> MjpegServer:
        """Bind and serve on daemon threads; returns self."""
        if self._httpd is not None:
            raise RuntimeError("MjpegServer: already started")
        if self._closing:
            raise RuntimeError("MjpegServer: closed")
        cls = type("_HttpServerFamily", (_HttpServer,), {"address_family": self._family})
        try:
            httpd = cls((self._addr, self._want_port), _Handler)
        except OSError as e:
            raise OSError(e.errno, f"MjpegServer: cannot bind {self._addr}:{self._want_port}: "
                                   f"{e.strerror}") from e
        httpd.owner = self
        self._httpd = httpd
        self._threads = [
            threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": _WAIT_S},
                             name="mjpeg-http", daemon=True),
            threading.Thread(target=self._encoder, name="mjpeg-encoder", daemon=True),
        ]
        for th in self._threads:
            th.start()
        return self

    def publish(self, image: Array) -> None:
        """Make `image` (grey or BGR uint8) the newest frame. Never blocks, never encodes;
        keeps a reference, so do not modify the image afterwards. Ignored after close()."""
        if (not isinstance(image, np.ndarray) or image.dtype != np.uint8
                or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3)))):
            raise ValueError("MjpegServer.publish: expected a grey (H, W) or BGR (H, W, 3) "
                             f"uint8 array, got {getattr(image, 'shape', type(image))}")
        with self._lock:
            if self._closing:
                return
            self._raw = image
            self._raw_seq += 1
            self.frames_published += 1
            self._raw_cond.notify_all()

    def close(self, timeout: float = 2.0) -> None:
        """Stop serving, cut the client connections, join the threads (bounded by `timeout`)."""
        with self._lock:
            self._closing = True
            self._raw_cond.notify_all()
            self._jpeg_cond.notify_all()
            conns = list(self._conns)
        self._stop.set()
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
        deadline = time.monotonic() + timeout
        httpd = self._httpd
        if httpd is not None and self._threads:
            # shutdown() waits without a timeout for serve_forever to notice: run it aside.
            stopper = threading.Thread(target=httpd.shutdown, name="mjpeg-stop", daemon=True)
            stopper.start()
            stopper.join(max(0.0, deadline - time.monotonic()))
            with contextlib.suppress(OSError):
                httpd.server_close()
        for th in self._threads:
            th.join(max(0.0, deadline - time.monotonic()))

    def __enter__(self) -> MjpegServer:
        """Start if not started."""
        return self.start() if self._httpd is None else self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close."""
        self.close()

    # ------------------------------------------------------------------ server side
    def _track(self, conn: socket.socket, add: bool) -> None:
        """Remember / forget an open client connection."""
        with self._lock:
            if add:
                self._conns.add(conn)
                if self._closing:  # raced with close(): cut it now
                    with contextlib.suppress(OSError):
                        conn.shutdown(socket.SHUT_RDWR)
            else:
                self._conns.discard(conn)

    def _client(self, delta: int) -> None:
        """A stream client joined (+1) or left (-1)."""
        with self._lock:
            self._clients += delta
            self._raw_cond.notify_all()

    def _encode(self) -> bytes | None:
        """JPEG of the newest raw frame (cached per frame); None before the first frame."""
        if not self._encode_lock.acquire(timeout=5.0):
            with self._lock:
                return self._jpeg
        try:
            with self._lock:
                img, seq = self._raw, self._raw_seq
                if img is None or seq == self._jpeg_seq:
                    return self._jpeg
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            if not ok:
                return None
            data = buf.tobytes()
            with self._lock:
                self._jpeg, self._jpeg_seq = data, seq
                self.frames_encoded += 1
                self._jpeg_cond.notify_all()
            return data
        finally:
            self._encode_lock.release()

    def _latest_jpeg(self) -> bytes | None:
        """For /frame.jpg: the newest frame as JPEG."""
        return self._encode()

    def _next_jpeg(self, last: int) -> tuple[int, bytes] | None:
        """The JPEG after sequence `last` (or the same one after a poll period); None once
        closing."""
        with self._lock:
            self._jpeg_cond.wait_for(
                lambda: self._closing or (self._jpeg is not None and self._jpeg_seq != last),
                timeout=_WAIT_S,
            )
            if self._closing:
                return None
            if self._jpeg is None:
                return last, b""
            return self._jpeg_seq, self._jpeg

    def _encoder(self) -> None:
        """Encode the newest frame at most max_fps times a second while clients watch."""
        period = 1.0 / self.max_fps
        next_t = 0.0
        while not self._stop.is_set():
            with self._lock:
                ready = self._raw_cond.wait_for(
                    lambda: self._closing or (self._clients > 0 and self._raw is not None
                                              and self._raw_seq != self._jpeg_seq),
                    timeout=_WAIT_S,
                )
                if self._closing:
                    return
            if not ready:
                continue
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)  # then take whatever is newest by then
                continue
            next_t = time.monotonic() + period
            with contextlib.suppress(cv2.error):
                self._encode()


# ---------------------------------------------------------------------- video file

CODECS = {".avi": "MJPG", ".mkv": "FFV1", ".mp4": "mp4v"}


class VideoSinkError(OSError):
    """The video file cannot be written; the message names the file."""


class VideoSink:
    """Writes frames to a video file on a daemon thread through a bounded queue.

    The codec follows the extension: .avi MJPG, .mkv FFV1 (lossless), .mp4 mp4v. `write`
    never blocks: when the queue is full the frame is dropped and counted in `dropped`.
    Grey frames are converted to BGR on the writer thread.
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int],
                 queue_size: int = 16) -> None:
        """Open the writer now (errors here name the file); `size` is (width, height)."""
        self.path = Path(path)
        ext = self.path.suffix.lower()
        if ext not in CODECS:
            raise ValueError(f"{self.path}: unknown video extension {ext!r}; "
                             f"expected one of {', '.join(CODECS)}")
        if not fps > 0:
            raise ValueError(f"{self.path}: fps must be > 0, got {fps}")
        self.size = (int(size[0]), int(size[1]))
        if self.size[0] < 1 or self.size[1] < 1:
            raise ValueError(f"{self.path}: size must be (width, height) >= 1, got {size}")
        self.fps = float(fps)
        self.codec = CODECS[ext]
        if not self.path.parent.is_dir():
            raise VideoSinkError(f"{self.path}: cannot write the video: folder "
                                 f"{self.path.parent} does not exist")
        if self.path.is_dir():
            raise VideoSinkError(f"{self.path}: cannot write the video: it is a folder")
        self._writer = self._open()
        self._queue: queue.Queue[Array] = queue.Queue(maxsize=max(1, int(queue_size)))
        self._closing = threading.Event()
        self._abort = threading.Event()
        self._error: BaseException | None = None
        self._count_lock = threading.Lock()
        self.written = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name=f"video-{self.path.name}",
                                        daemon=True)
        self._thread.start()

    def _open(self) -> cv2.VideoWriter:
        """The OpenCV writer, FFmpeg first (OpenCV's own MJPEG writer as a fallback for .avi)."""
        fourcc = cv2.VideoWriter_fourcc(*self.codec)
        apis = [cv2.CAP_FFMPEG]
        if self.codec == "MJPG":
            apis.append(cv2.CAP_OPENCV_MJPEG)
        for api in apis:
            try:
                wr = cv2.VideoWriter(str(self.path), api, fourcc, self.fps, self.size, True)
            except cv2.error:
                continue
            if wr.isOpened():
                return wr
            wr.release()
        raise VideoSinkError(
            f"{self.path}: OpenCV cannot open a video writer ({self.codec}, "
            f"{self.size[0]}x{self.size[1]} at {self.fps:g} fps): check that the folder is "
            "writable and that this OpenCV build has the codec"
        )

    def write(self, image: Array) -> bool:
        """Queue a frame (grey or BGR uint8 of `size`); False if it was dropped. Keeps a
        reference, so do not modify the image afterwards."""
        if self._closing.is_set():
            raise RuntimeError(f"{self.path}: VideoSink is closed")
        h, w = image.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"{self.path}: frame is {w}x{h} but the video is "
                             f"{self.size[0]}x{self.size[1]}")
        try:
            self._queue.put_nowait(image)
        except queue.Full:
            with self._count_lock:
                self.dropped += 1
            return False
        return True

    @property
    def pending(self) -> int:
        """Frames queued, not yet written."""
        return self._queue.qsize()

    def _run(self) -> None:
        """Writer thread: write queued frames until closed and drained; release the file."""
        try:
            while True:
                try:
                    img = self._queue.get(timeout=_WAIT_S)
                except queue.Empty:
                    if self._closing.is_set():
                        return
                    continue
                if self._abort.is_set() or self._error is not None:
                    with self._count_lock:
                        self.dropped += 1
                    continue
                try:
                    self._writer.write(_to_bgr(img) if img.ndim == 2 or img.shape[2] != 3
                                       else img)
                    self.written += 1
                except (cv2.error, ValueError) as e:
                    self._error = e
                    with self._count_lock:
                        self.dropped += 1
        finally:
            self._writer.release()

    def close(self, timeout: float = 5.0) -> None:
        """Write what is queued (for at most `timeout`, then drop the rest) and release the
        file. Raises VideoSinkError if a frame could not be written."""
        self._closing.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            self._abort.set()  # drop the rest; the thread releases the file
            self._thread.join(1.0)
        if self._error is not None:
            err, self._error = self._error, None
            raise VideoSinkError(f"{self.path}: writing a frame failed: {err}") from err

    def __enter__(self) -> VideoSink:
        """Use as a context manager."""
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close."""
        self.close()


class ViewFeeder:
    """Annotates and publishes the live view on its own thread, from a one-slot mailbox.

    The loop thread calls `offer(...)` with references to what it already has (the frame and a
    few small arrays); the newest offer wins, so annotation (a few ms) and JPEG or video
    encoding never run on the loop thread and never hold it up. `max_fps` caps the work.
    On held time (`held_every=n`, `--fast`) the view is paced by the loop instead: every n-th
    offer (a tick on held time is never late, so that is one every n periods of simulated
    time, counted, not compared), none dropped (an offer waits, bounded, for the one before to
    be taken: time stands still meanwhile), so a video at the loop's rate / n plays at true
    speed.
    """

    def __init__(
        self,
        annotator: ViewAnnotator,
        server: MjpegServer | None = None,
        video: VideoSink | None = None,
        max_fps: float = 15.0,
        trail: int = 300,
        held_every: int = 0,
    ) -> None:
        self.annotator = annotator
        self.server = server
        self.video = video
        self.period = 1.0 / max_fps
        self._trail: list[tuple[float, float]] = []
        self._trail_len = trail
        self._slot: tuple[object, ...] | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.drawn = 0
        self.errors = 0
        if held_every < 0:
            raise ValueError(f"held_every: expected 0 (wall time) or a count >= 1, got "
                             f"{held_every}")
        self.held_every = held_every
        self.held_time = held_every > 0
        self._offers = 0  # held time: offers made, every held_every-th is taken
        self._taken = threading.Event()
        self._taken.set()
        self._thread = threading.Thread(target=self._run, name="view", daemon=True)

    def start(self) -> ViewFeeder:
        self._thread.start()
        return self

    def offer(self, image: Array, poses: Array, seen: Array, slots: Array,
              target_xy: tuple[float, float], errors_m: Array, t: float, status: str) -> None:
        """Hand over the newest state (never blocks; an unread older offer is replaced)."""
        if self.held_time:
            k, self._offers = self._offers, self._offers + 1
            if k % self.held_every:
                return
            self._taken.wait(1.0)  # held time: waiting costs no simulated time
            self._taken.clear()
        with self._lock:
            self._slot = (image, poses.copy(), seen.copy(), slots.copy(), target_xy,
                          errors_m.copy(), t, status)
        self._wake.set()

    def _run(self) -> None:
        next_t = 0.0
        while not self._stop.is_set():
            if not self._wake.wait(0.5):
                continue
            self._wake.clear()
            now = time.monotonic()
            if now < next_t and not self.held_time:
                self._stop.wait(next_t - now)
            with self._lock:
                item, self._slot = self._slot, None
            if item is None:
                continue
            next_t = time.monotonic() + self.period
            image, poses, seen, slots, target, errors, t, status = item
            self._trail.append(target)  # type: ignore[arg-type]
            del self._trail[: -self._trail_len]
            try:
                frame = self.annotator.draw(image, poses, seen, slots,  # type: ignore[arg-type]
                                            np.asarray(self._trail), errors, t, status)
                if self.server is not None:
                    self.server.publish(frame)
                if self.video is not None:
                    self.video.write(frame)
                self.drawn += 1
            except Exception:  # a bad frame must not end the view, nor the flight
                self.errors += 1
            finally:
                self._taken.set()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread, then the server and the video (each bounded in time)."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self.server is not None:
            self.server.close()
        if self.video is not None:
            self.video.close(timeout)
