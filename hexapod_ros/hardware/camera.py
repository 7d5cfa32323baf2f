"""Camera backends behind one small interface: ``grab() -> (stamp_ns, image)`` of 8-bit grey frames.

- :class:`OpenCVCamera`: ``cv2.VideoCapture`` (a USB or GigE camera OpenCV can open, or a video file).
- :class:`FolderCamera`: the images of a folder, in name order (recorded frames, the calibration views).
- :class:`PylonCamera`: a Basler camera through ``pypylon`` (an optional extra: ``pip install pypylon``).
- :class:`SyntheticCamera`: the fake. It renders the ChArUco board at the platform's pose through a pinhole model
  with distortion (``T_P/B`` from a pose source, the camera at ``T_Cam/B``, the board at ``T_Ch/P``), then adds
  blur and noise. Every pixel looks up the board's texture where its (distorted) ray meets the board's plane.

:func:`open_camera` opens one by its name (the tracker node's ``backend`` parameter).
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from hexapod_ros.core.tracking import BoardSpec, Camera, invert

__all__ = ["CameraBackend", "CameraError", "OpenCVCamera", "FolderCamera", "PylonCamera", "SyntheticCamera",
           "render_board", "NoiseBank", "open_camera", "BACKENDS"]

#: the backends :func:`open_camera` knows
BACKENDS = ("opencv", "folder", "pylon", "synthetic")


class CameraError(RuntimeError):
    """A camera that cannot be opened or read; the message says which and why."""


class CameraBackend:
    def grab(self) -> tuple[int, np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass


def _grey(im: np.ndarray) -> np.ndarray:
    return im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)


class OpenCVCamera(CameraBackend):
    def __init__(self, source=0):
        self.cap = cv2.VideoCapture(source)
        if not self.cap.isOpened():
            raise CameraError(f"OpenCV cannot open camera {source!r}")

    def grab(self):
        ok, im = self.cap.read()
        if not ok:
            raise CameraError("the camera returned no frame")
        return time.time_ns(), _grey(im)

    def close(self):
        self.cap.release()


class FolderCamera(CameraBackend):
    def __init__(self, folder, pattern: str = "*.png"):
        self.files = sorted(Path(folder).glob(pattern))
        if not self.files:
            raise CameraError(f"no {pattern} images in {folder}")
        self.i = 0

    def grab(self):
        if self.i >= len(self.files):
            raise CameraError(f"{len(self.files)} images of the folder all read")
        f = self.files[self.i]
        self.i += 1
        im = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if im is None:
            raise CameraError(f"{f}: not an image OpenCV can read")
        return time.time_ns(), im


class PylonCamera(CameraBackend):  # pragma: no cover - needs a Basler camera
    def __init__(self, serial: str = ""):
        try:
            from pypylon import pylon  # optional: only a Basler camera needs it (pip install pypylon)
        except ImportError as exc:
            raise CameraError("pypylon is not installed (pip install pypylon) for a Basler camera") from exc
        factory = pylon.TlFactory.GetInstance()
        devices = [d for d in factory.EnumerateDevices() if not serial or d.GetSerialNumber() == serial]
        if not devices:
            raise CameraError(f"no Basler camera{' ' + serial if serial else ''} found")
        self._pylon = pylon
        self.cam = pylon.InstantCamera(factory.CreateDevice(devices[0]))
        self.cam.Open()
        self.cam.StartGrabbing(pylon.GrabStrategy_LatestImageOnly)

    def grab(self):
        r = self.cam.RetrieveResult(1000, self._pylon.TimeoutHandling_ThrowException)
        try:
            if not r.GrabSucceeded():
                raise CameraError(f"Basler grab failed: {r.ErrorDescription}")
            return time.time_ns(), _grey(r.Array)
        finally:
            r.Release()

    def close(self):
        self.cam.StopGrabbing()
        self.cam.Close()


class _Texture:
    """The printed board as an image, ``px_per_m`` pixels per metre, white margin around the pattern."""

    def __init__(self, spec: BoardSpec, px_per_square: int = 60, margin_squares: float = 0.5,
                 prefilter_px: float = 0.6):
        self.spec = spec
        self.px_per_m = px_per_square / spec.square_m
        m = int(round(margin_squares * px_per_square))
        w, h = spec.squares_x * px_per_square, spec.squares_y * px_per_square
        img = spec.board().generateImage((w, h), marginSize=0, borderBits=1)
        self.image = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255).astype(np.float32)
        if prefilter_px > 0:  # anti-aliasing: the texture is sampled at about one texel per camera pixel
            self.image = cv2.GaussianBlur(self.image, (0, 0), prefilter_px)
        self.margin = m


class NoiseBank:
    """Gaussian pixel noise for a stream of frames: one field drawn once, ``pad`` pixels larger than a frame each
    way, and a window of it at a random offset for each frame (a fresh draw per frame costs more than the render)."""

    def __init__(self, shape, rng, pad: int = 48):
        h, w = shape
        self.pad, self.rng = pad, rng
        self.field = rng.standard_normal((h + pad, w + pad), dtype=np.float32)

    def draw(self, shape) -> np.ndarray:
        h, w = shape
        i, j = self.rng.integers(0, self.pad + 1, size=2)
        return self.field[i:i + h, j:j + w]


def _plane_hits(x, y, R, t):
    """Where the rays ``s (x, y, 1)`` meet the plane z_board = 0: the board coordinates (X, Y) and the ray's ``s``
    (<= 0: behind the camera), float32. Solves ``[r1 r2 -d] [X Y s]^T = -t`` per ray."""
    R, t = R.astype(np.float32), t.astype(np.float32)
    r1, r2 = R[:, 0], R[:, 1]
    n = np.cross(r1, r2)
    s = (n @ t) / (n[0] * x + n[1] * y + n[2])
    px, py, pz = s * x - t[0], s * y - t[1], s - t[2]
    return r1[0] * px + r1[1] * py + r1[2] * pz, r2[0] * px + r2[1] * py + r2[2] * pz, s


def _board_window(tex: _Texture, rays, R, t, step: int = 16) -> tuple[slice, slice]:
    """The rows and columns of the image where the board's texture can show: the pixels of a coarse grid (every
    ``step``-th) whose rays meet the texture, widened by two grid cells each way (a corner of a steeply tilted
    board can reach out between the grid's rays)."""
    x, y = rays[0][::step, ::step], rays[1][::step, ::step]
    X, Y, s = _plane_hits(x, y, R, t)
    th, tw = tex.image.shape
    u, v = X * tex.px_per_m + tex.margin, Y * tex.px_per_m + tex.margin
    rows, cols = np.nonzero((s > 0) & (u >= 0) & (u <= tw) & (v >= 0) & (v <= th))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    h, w = rays[0].shape
    return (slice(max(0, (rows.min() - 2) * step), min(h, (rows.max() + 3) * step)),
            slice(max(0, (cols.min() - 2) * step), min(w, (cols.max() + 3) * step)))


def render_board(spec: BoardSpec, camera: Camera, T_board_in_cam: np.ndarray, *, noise: float = 2.0,
                 blur_px: float = 0.7, background: float = 60.0, rng=None, texture: _Texture | None = None,
                 rays=None, noise_bank: NoiseBank | None = None) -> np.ndarray:
    """An 8-bit grey image of the board at ``T_board_in_cam`` seen by ``camera``: exact ray-plane intersection per
    pixel through the distortion model (only in the window where the board can show), bilinear texture
    (pre-filtered against aliasing), a Gaussian blur of ``blur_px`` (the lens and the pixel's area; 0.7 px by
    default, more for a blurred frame), Gaussian noise (grey levels; from ``noise_bank`` when given)."""
    tex = texture or _Texture(spec)
    w, h = camera.size
    if rays is None:
        rays = undistorted_rays(camera)
    R, t = T_board_in_cam[:3, :3], T_board_in_cam[:3, 3]
    img = np.full((h, w), background, dtype=np.float32)
    rs, cs = _board_window(tex, rays, R, t)
    if rs.stop > rs.start and cs.stop > cs.start:
        X, Y, s = _plane_hits(rays[0][rs, cs], rays[1][rs, cs], R, t)
        # texture pixel i covers [i - 0.5, i + 0.5): board point 0 is the edge of pixel 0, at -0.5
        mapx = X * np.float32(tex.px_per_m) + np.float32(tex.margin - 0.5)
        mapy = Y * np.float32(tex.px_per_m) + np.float32(tex.margin - 0.5)
        mapx[s <= 0] = -1
        img[rs, cs] = cv2.remap(tex.image, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=background)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise > 0:
        if noise_bank is not None:
            img += np.float32(noise) * noise_bank.draw(img.shape)
        else:
            img += np.float32(noise) * (rng or np.random.default_rng()).standard_normal(img.shape, dtype=np.float32)
    return np.clip(img * np.float32(200.0 / 255.0) + np.float32(20.0), 0, 255).astype(np.uint8)


def undistorted_rays(camera: Camera):
    """(x, y) (h, w) float32: the normalised, undistorted coordinates of every pixel's ray."""
    w, h = camera.size
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, camera.K, camera.dist, None, None, None,
                              (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9))
    und = und.reshape(h, w, 2)
    return und[..., 0].copy(), und[..., 1].copy()


class SyntheticCamera(CameraBackend):
    """The fake camera: the board on the platform at ``pose_source(t_ns)`` (T_P/B, 4 x 4, at the frame's exposure
    time), seen from ``T_cam_in_base``, on a frame clock of its own: frame k is exposed at ``t0 + k / rate_hz``
    (``t0`` the first grab, on the system clock). :meth:`grab` waits for the next exposure; a late grab gets the
    newest frame exposed, the ones in between are lost and counted in :attr:`skipped` (as a Basler camera's
    ``GrabStrategy_LatestImageOnly`` does)."""

    paced = True  # grab() keeps the frame rate itself

    def __init__(self, spec: BoardSpec, camera: Camera, T_cam_in_base: np.ndarray, T_board_in_platform: np.ndarray,
                 pose_source, *, rate_hz: float = 30.0, noise: float = 2.0, blur_px: float = 0.7, seed: int = 0,
                 clock=time.time_ns):
        self.spec, self.camera = spec, camera
        self.T_cam_in_base = np.asarray(T_cam_in_base, dtype=float)
        self.T_board_in_platform = np.asarray(T_board_in_platform, dtype=float)
        self.pose_source = pose_source
        self.noise, self.blur_px = noise, blur_px
        self.rng = np.random.default_rng(seed)
        self.texture = _Texture(spec)
        self.rays = undistorted_rays(camera)
        self.noise_bank = NoiseBank(self.rays[0].shape, self.rng)
        self.period_ns = int(round(1e9 / rate_hz))
        self.clock = clock
        self.t0_ns: int | None = None
        self.next_frame = 0   # the first frame not yet delivered
        self.skipped = 0      # frames exposed but never delivered (the grab came too late)

    def board_in_cam(self, T_platform_in_base: np.ndarray) -> np.ndarray:
        return invert(self.T_cam_in_base) @ T_platform_in_base @ self.T_board_in_platform

    def next_exposure(self) -> int:
        """The frame the next grab delivers, waiting for its exposure when it is still to come; its index."""
        now = self.clock()
        if self.t0_ns is None:
            self.t0_ns = now
        k = max(self.next_frame, (now - self.t0_ns) // self.period_ns)
        self.skipped += k - self.next_frame
        wait_ns = self.t0_ns + k * self.period_ns - now
        if wait_ns > 0:
            time.sleep(wait_ns * 1e-9)
        self.next_frame = k + 1
        return k

    def grab(self):
        k = self.next_exposure()
        stamp = self.t0_ns + k * self.period_ns  # the frame's exposure, by the frame clock
        T_pb = self.pose_source(stamp)
        img = render_board(self.spec, self.camera, self.board_in_cam(T_pb), noise=self.noise, blur_px=self.blur_px,
                           texture=self.texture, rays=self.rays, noise_bank=self.noise_bank)
        return stamp, img


def open_camera(backend: str, source: str = "", *, spec: BoardSpec | None = None, camera: Camera | None = None,
                T_cam_in_base=None, T_board_in_platform=None, pose_source=None, noise: float = 2.0,
                rate_hz: float = 30.0) -> CameraBackend:
    """A camera of :data:`BACKENDS`: ``opencv`` (``source``: a device index or a video), ``folder`` (``source``: a
    folder of images), ``pylon`` (``source``: a serial), ``synthetic`` (the board ``spec`` seen through ``camera``
    from ``T_cam_in_base``, on the platform at ``pose_source(t_ns)`` through ``T_board_in_platform``, ``rate_hz``
    frames a second). Raises
    :class:`CameraError` for a camera that cannot be opened, ValueError for an unknown backend."""
    if backend == "opencv":
        return OpenCVCamera(int(source) if source.isdigit() else source or 0)
    if backend == "folder":
        return FolderCamera(source)
    if backend == "pylon":
        return PylonCamera(source)
    if backend == "synthetic":
        return SyntheticCamera(spec, camera, T_cam_in_base, T_board_in_platform, pose_source, rate_hz=rate_hz,
                               noise=noise)
    raise ValueError(f"expected {', '.join(BACKENDS[:-1])} or {BACKENDS[-1]}, got {backend!r}")
