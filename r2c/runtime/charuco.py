"""The marker path: a ChArUco board seen by the nominal and by the moved camera gives ``T_dst_src``.

Put a printed board (:func:`write_board`, ``r2c pose board``) where both cameras see it, take one image with the
camera at its training pose and one after it moved (the board must not move in between), and
:func:`estimate_pose_charuco` returns ``T_dst_src = T_dst_board @ inv(T_src_board)``. Board coordinates are
OpenCV's: origin at the board's top-left chessboard corner, x along the columns, y down the rows, z into the
board, metres. numpy + OpenCV (``cv2.aruco``) only; matplotlib only for the PDF.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from r2c.atomic import atomic_write_bytes
from r2c.errors import R2CError
from r2c.runtime.pose import PoseEstimate, _check_k, _pose_matrix

MIN_CORNERS = 6  # fewer ChArUco corners than this do not fix a pose reliably
MAX_RMS_PX = 1.5  # a board pose whose corners reproject worse than this is refused


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: ``squares`` (columns, rows), square and marker side in metres, an OpenCV dictionary."""

    squares: tuple[int, int] = (7, 5)
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (refuses impossible sizes with one sentence)."""
        cols, rows = (int(v) for v in self.squares)
        if cols < 2 or rows < 2:
            raise R2CError(f"a ChArUco board needs at least 2x2 squares, got {cols}x{rows}.")
        if not (np.isfinite(self.square_m) and self.square_m > 0):
            raise R2CError(f"the square side must be a positive number of metres, got {self.square_m}.")
        if not 0 < self.marker_m < self.square_m:
            raise R2CError(f"the marker side ({self.marker_m} m) must be positive and smaller than the square's.")
        name = self.dictionary.upper()
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            raise R2CError(f"unknown ArUco dictionary {self.dictionary!r}; use one such as DICT_5X5_100.")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        if (cols * rows) // 2 > dictionary.bytesList.shape[0]:
            raise R2CError(f"{name} has too few markers for a {cols}x{rows} board; choose a larger dictionary.")
        return cv2.aruco.CharucoBoard((cols, rows), float(self.square_m), float(self.marker_m), dictionary)


def board_image(spec: CharucoSpec, px_per_square: int = 100, margin_px: int = 0) -> np.ndarray:
    """The board as a uint8 (H, W) grey image: ``px_per_square`` pixels a square, ``margin_px`` white around.

    A board point (X, Y, 0) in metres lies at pixel (margin + X / square * px_per_square - 0.5, likewise for Y)
    (pixel centres at integers), which is how :func:`render_board` places it in a camera.
    """
    cols, rows = spec.squares
    size = (cols * px_per_square + 2 * margin_px, rows * px_per_square + 2 * margin_px)
    return spec.board().generateImage(size, marginSize=margin_px, borderBits=1)


MAX_BOARD_PIXELS = 2**28  # a board image larger than this (256 Mpx, e.g. an absurd --dpi) is refused


def board_pixels(spec: CharucoSpec, dpi: object, margin_mm: object = 10.0) -> tuple[int, int]:
    """(pixels a square, margin pixels) of ``spec`` printed at ``dpi``; refuses (one sentence) a DPI that is not
    a positive integer, a negative or non-finite margin, markers too small to draw at that DPI and boards too
    large to hold in memory, before OpenCV is asked to draw anything."""
    board = spec.board()  # checks squares, sides and dictionary
    if isinstance(dpi, bool) or not isinstance(dpi, (int, np.integer)) or dpi < 1:
        raise R2CError(f"the DPI must be a positive integer, got {dpi!r}.")
    if isinstance(margin_mm, bool) or not isinstance(margin_mm, (int, float)) or not 0 <= margin_mm < float("inf"):
        raise R2CError(f"the margin must be a finite number of millimetres >= 0, got {margin_mm!r}.")
    px_per_square = round(spec.square_m / 0.0254 * int(dpi))
    margin_px = round(margin_mm / 25.4 * int(dpi))
    bits = board.getDictionary().markerSize + 2  # the marker's cells and its one-cell black border
    marker_px = px_per_square * spec.marker_m / spec.square_m
    if marker_px < bits:
        raise R2CError(f"at {dpi} DPI a {spec.marker_m * 1000:g} mm marker is {marker_px:.1f} pixels wide, fewer than "
                       f"the {bits} its {spec.dictionary} cells need; raise the DPI or the marker size.")
    cols, rows = (int(v) for v in spec.squares)
    pixels = (cols * px_per_square + 2 * margin_px) * (rows * px_per_square + 2 * margin_px)
    if pixels > MAX_BOARD_PIXELS:
        raise R2CError(f"a {cols}x{rows} board of {spec.square_m * 1000:g} mm squares at {dpi} DPI would be "
                       f"{pixels / 1e6:.0f} megapixels (at most {MAX_BOARD_PIXELS / 1e6:.0f}); lower the DPI.")
    return px_per_square, margin_px


def write_board(
    path: str | os.PathLike[str], spec: CharucoSpec = CharucoSpec(), dpi: int = 300, margin_mm: float = 10.0
) -> Path:
    """Write the board to scale as a PNG (with its DPI) or a PDF (by the suffix of ``path``).

    Printed at 100 % (no "fit to page"), each square measures ``spec.square_m``; measure one after printing
    and pass the measured size to the estimate if the printer scaled it.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".pdf"):
        raise R2CError(f"the board file must end in .png or .pdf, got {path.name}.")
    px_per_square, margin_px = board_pixels(spec, dpi, margin_mm)
    image = board_image(spec, px_per_square, margin_px)
    if suffix == ".png":
        ok, data = cv2.imencode(".png", image)
        if not ok:  # pragma: no cover
            raise R2CError(f"OpenCV could not encode the board for {path}.")
        # pHYs chunk: pixels per metre, so image viewers and printers know the physical size.
        png = bytearray(data.tobytes())
        _insert_phys(png, round(dpi / 0.0254))
        atomic_write_bytes(path, bytes(png))  # a full disk must not leave a truncated board behind
    elif suffix == ".pdf":
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib import pyplot as plt

        h, w = image.shape
        fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_axis_off()
        buffer = io.BytesIO()
        fig.savefig(buffer, format="pdf", dpi=dpi)
        plt.close(fig)
        atomic_write_bytes(path, buffer.getvalue())
    return path


def _insert_phys(png: bytearray, px_per_m: int) -> None:
    import struct
    import zlib

    body = b"pHYs" + struct.pack(">IIB", px_per_m, px_per_m, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_of_ihdr = 8 + 8 + 13 + 4  # signature, IHDR length+type, IHDR data, CRC
    png[end_of_ihdr:end_of_ihdr] = chunk


def render_board(
    spec: CharucoSpec,
    K: np.ndarray,
    T_cam_board: np.ndarray,
    size: tuple[int, int],
    background: int = 128,
    supersample: int = 3,
) -> np.ndarray:
    """A synthetic uint8 (H, W, 3) view of the board by camera ``K`` at pose ``T_cam_board`` (board -> camera).

    The board image is warped by the plane's homography ``K [r1 r2 t] A`` (``A``: board pixels -> metres),
    rendered ``supersample`` times larger and area-averaged down, so edges are anti-aliased like a real lens's.
    """
    px = 120
    image = board_image(spec, px, margin_px=px // 2)
    s = spec.square_m / px
    A = np.array([[s, 0, (0.5 - px // 2) * s], [0, s, (0.5 - px // 2) * s], [0, 0, 1]])
    K = np.asarray(K, np.float64)
    Kb = K.copy()
    Kb[:2, :2] *= supersample
    Kb[0, 2] = (K[0, 2] + 0.5) * supersample - 0.5
    Kb[1, 2] = (K[1, 2] + 0.5) * supersample - 0.5
    H = Kb @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ A
    h, w = size
    big = cv2.warpPerspective(image, H, (w * supersample, h * supersample), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    small = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    return np.dstack([small] * 3)


@dataclass(frozen=True)
class BoardPose:
    """The board's pose in one camera: ``T_cam_board`` (4, 4), ChArUco ``corners`` used, ``rms_px``."""

    T_cam_board: np.ndarray
    corners: int
    rms_px: float


def board_pose(rgb: np.ndarray, K: np.ndarray, spec: CharucoSpec = CharucoSpec(),
               dist: np.ndarray | None = None) -> BoardPose | None:
    """Detect the board in ``rgb`` (uint8 (H, W, 3) RGB or (H, W) grey) and solve its pose with intrinsics
    ``K`` (3, 3) and optional distortion ``dist``; None when fewer than :data:`MIN_CORNERS` corners are seen."""
    K = _check_k(K, "K")
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim not in (2, 3):
        raise R2CError("the board image must be a uint8 (H, W, 3) RGB or (H, W) grey array.")
    grey = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    board = spec.board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    obj = obj.reshape(-1, 3).astype(np.float64)
    img = img.reshape(-1, 2).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj = cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    return BoardPose(_pose_matrix(rvec, tvec), len(obj), rms)


def estimate_pose_charuco(
    rgb_src: np.ndarray,
    K_src: np.ndarray,
    rgb_dst: np.ndarray,
    K_dst: np.ndarray,
    spec: CharucoSpec = CharucoSpec(),
    dist_src: np.ndarray | None = None,
    dist_dst: np.ndarray | None = None,
) -> PoseEstimate:
    """``T_dst_src`` from one board seen by the moved camera (``rgb_src``, ``K_src``) and by the training camera
    (``rgb_dst``, ``K_dst``). Refused (``ok`` False, with the reason) when either view shows too few corners or
    its corners reproject worse than :data:`MAX_RMS_PX`. Confidence: the fewer-cornered view's share of the
    board's corners, lowered by the worse reprojection error."""
    src = board_pose(rgb_src, K_src, spec, dist_src)
    dst = board_pose(rgb_dst, K_dst, spec, dist_dst)
    for name, bp in (("moved", src), ("nominal", dst)):
        if bp is None:
            return PoseEstimate(np.eye(4), False, 0.0,
                                f"refused: the {name} camera sees fewer than {MIN_CORNERS} ChArUco corners.")
    assert src is not None and dst is not None
    cols, rows = spec.squares
    share = min(src.corners, dst.corners) / ((cols - 1) * (rows - 1))
    rms = max(src.rms_px, dst.rms_px)
    conf = float(np.clip(share, 0, 1) * np.clip(1.0 - rms / (2 * MAX_RMS_PX), 0, 1))
    T = dst.T_cam_board @ np.linalg.inv(src.T_cam_board)
    details = {"corners_src": src.corners, "corners_dst": dst.corners, "rms_src_px": src.rms_px,
               "rms_dst_px": dst.rms_px}
    if rms > MAX_RMS_PX:
        return PoseEstimate(T, False, conf, f"refused: board corners reproject {rms:.2f} px off (max {MAX_RMS_PX}).",
                            details=details)
    return PoseEstimate(T, True, conf, f"accepted: {src.corners} / {dst.corners} corners, {rms:.2f} px RMS.",
                        inliers=min(src.corners, dst.corners), details=details)
