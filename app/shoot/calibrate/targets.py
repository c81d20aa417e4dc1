"""What the calibration shows on the display: the ChArUco boards, the patch and edge frames, and
the board's detection and homography fit (display and camera pixels, centres at integers)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.compose.registration import apply_homography, scale_about
from app.errors import CalibrationError
from app.optics.lens import Rig
from app.optics.physical import max_background_blur_screen_mm, standard_setting_mm

ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_1000


def display_grid(box: tuple[float, float, float, float], n: int = 15) -> np.ndarray:
    x0, y0, x1, y1 = box
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


@dataclass
class Board:
    """A ChArUco board drawn at ``origin`` (its top-left pixel) with ``square_px`` squares."""

    board: object
    origin: tuple[int, int]
    square_px: int
    squares: tuple[int, int]

    def image(self) -> np.ndarray:
        sx, sy = self.squares
        return self.board.generateImage((sx * self.square_px, sy * self.square_px), marginSize=0, borderBits=1)

    def corners_display(self, ids: np.ndarray) -> np.ndarray:
        """Display coordinates of the inner corners ``ids`` (a corner between pixels j-1 and j lies at j - 0.5)."""
        corners = np.asarray(self.board.getChessboardCorners(), np.float64)[:, :2] / self.board.getSquareLength()
        return corners[np.asarray(ids).ravel()] * self.square_px + np.array(self.origin, np.float64) - 0.5

    def box(self) -> tuple[float, float, float, float]:
        x, y = self.origin
        return (x - 0.5, y - 0.5, x - 0.5 + self.squares[0] * self.square_px, y - 0.5 + self.squares[1] * self.square_px)


def make_board(box: tuple[int, int, int, int], square_px: int) -> Board | None:
    """The largest board of ``square_px`` squares centred in the display box (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    sx, sy = (x1 - x0) // square_px, (y1 - y0) // square_px
    if sx < 4 or sy < 3:
        return None
    dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY)
    board = cv2.aruco.CharucoBoard((int(sx), int(sy)), float(square_px), 0.72 * square_px, dictionary)
    ox = x0 + ((x1 - x0) - sx * square_px) // 2
    oy = y0 + ((y1 - y0) - sy * square_px) // 2
    return Board(board, (int(ox), int(oy)), int(square_px), (int(sx), int(sy)))


def detect_board(pixels: np.ndarray, board: Board, *, min_corners: int = 12) -> tuple[np.ndarray, np.ndarray] | None:
    """``(display_points, camera_points)`` of the board's corners seen in the photo, or ``None``."""
    grey = cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)
    detector = cv2.aruco.CharucoDetector(board.board)
    corners, ids, _, _ = detector.detectBoard(grey)
    if ids is None or len(ids) < min_corners:
        return None
    # OpenCV has already refined the chessboard corners to subpixel precision.
    return board.corners_display(ids), corners.reshape(-1, 2).astype(np.float64)


def fit_homography(display_points: np.ndarray, camera_points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares camera-from-display homography and its reprojection RMS (camera px)."""
    h, _ = cv2.findHomography(display_points, camera_points, 0)
    if h is None:
        raise CalibrationError("the board's corners do not determine a homography")
    h = h / h[2, 2]
    residual = apply_homography(h, display_points) - camera_points
    return h, float(np.sqrt((residual ** 2).sum(axis=1).mean()))


@dataclass
class Targets:
    """What the display shows during calibration, laid out for this display and rig.

    ``blur_margin_px`` bounds the blur the sweep can meet (both ends of the focus range, from the
    rig description, with room to spare); ``visible`` is the display box the camera sees at the
    closest focus (largest magnification), so every target stays in view over the sweep.
    """

    display_size: tuple[int, int]
    blur_margin_px: int
    visible: tuple[int, int, int, int]
    full_board: Board
    rectangle: tuple[int, int, int, int]        # the sweep frame's white rectangle, x0, y0, x1, y1 (exclusive)
    sweep_board: Board | None

    @staticmethod
    def for_station(station, camera_from_display: np.ndarray | None = None, k_max: float = 1.12) -> "Targets":
        """Targets for ``station``; ``camera_from_display`` (measured near the standard focus) fits
        them to the camera's view: the board to the view near the standard focus, the sweep's
        rectangle to the view at magnification ``k_max`` (the closest focus)."""
        rig: Rig = station.rig
        width, height = station.display.size
        blur = max(rig.lens_aperture_mm, max_background_blur_screen_mm(rig)) / rig.screen_pitch_mm
        margin = int(math.ceil(1.15 * blur + 4))
        def view(k: float) -> tuple[int, int, int, int]:
            if camera_from_display is None:
                # Not measured yet: the nominal view (centred, standard magnification), less a
                # tenth for misalignment.
                u_s, v_s = standard_setting_mm(focal_mm=rig.lens_focal_mm, sensor_to_screen_mm=rig.sensor_to_screen_mm)
                seen_w = 0.9 * rig.sensor_width_mm * u_s / v_s / rig.screen_pitch_mm / k
                seen_h = 0.9 * rig.sensor_height_mm * u_s / v_s / rig.screen_pitch_mm / k
                return (max(0, int((width - seen_w) / 2)), max(0, int((height - seen_h) / 2)),
                        min(width, int((width + seen_w) / 2)), min(height, int((height + seen_h) / 2)))
            cw, ch = station.camera_size()
            centre = (cw / 2.0 - 0.5, ch / 2.0 - 0.5)
            display_from_camera = np.linalg.inv(scale_about(k, centre) @ camera_from_display)
            corners = apply_homography(display_from_camera, np.array([[0, 0], [cw - 1, 0], [0, ch - 1], [cw - 1, ch - 1]]))
            # The inscribed axis-aligned box of the (slightly rotated) view.
            xs, ys = np.sort(corners[:, 0]), np.sort(corners[:, 1])
            return (max(0, int(math.ceil(xs[1]))), max(0, int(math.ceil(ys[1]))),
                    min(width, int(xs[2])), min(height, int(ys[2])))

        visible = view(k_max)
        bx0, by0, bx1, by1 = view(1.02)
        vx0, vy0, vx1, vy1 = visible
        # Squares of at least ~48 camera px (markers of 4x4 bits stay readable in a noisy JPEG),
        # else about 14 across the view's shorter side.
        u_s, v_s = standard_setting_mm(focal_mm=rig.lens_focal_mm, sensor_to_screen_mm=rig.sensor_to_screen_mm)
        camera_px_per_display_px = (v_s / u_s) * rig.screen_pitch_mm / (rig.sensor_width_mm / station.camera_size()[0])
        square = max(16, int(math.ceil(48.0 / camera_px_per_display_px)), int(round(min(bx1 - bx0, by1 - by0) / 14)))
        full = make_board((bx0 + 6, by0 + 6, bx1 - 6, by1 - 6), square)
        if full is None:
            raise CalibrationError(f"the camera sees too little of the display ({visible}) for a calibration board")
        rect = (vx0 + margin, vy0 + margin, vx1 - margin, vy1 - margin)
        if rect[2] - rect[0] < 2 * margin + 20 or rect[3] - rect[1] < 2 * margin + 20:
            raise CalibrationError(
                f"the display shows too little for a blur of up to {blur:.0f} px: the sweep's rectangle would be "
                f"{rect[2] - rect[0]}x{rect[3] - rect[1]} px", remedy="use a display with more pixels or a smaller pitch")
        # The board sits two margins inside the rectangle: its own blur must not reach the part of
        # the white that the edge profiles use (one margin deep).
        inner = (rect[0] + 2 * margin, rect[1] + 2 * margin, rect[2] - 2 * margin, rect[3] - 2 * margin)
        sweep_square = max(16, int(math.ceil(48.0 / camera_px_per_display_px)),
                           int(round(min(inner[2] - inner[0], inner[3] - inner[1]) / 9)))
        sweep_board = make_board(inner, sweep_square) if inner[2] > inner[0] and inner[3] > inner[1] else None
        return Targets((width, height), margin, visible, full, rect, sweep_board)

    def blank(self, code: int = 0) -> np.ndarray:
        width, height = self.display_size
        return np.full((height, width, 3), code, np.uint8)

    def board_frame(self) -> np.ndarray:
        frame = self.blank(0)
        x0, y0, x1, y1 = (int(round(v + 0.5)) for v in self.full_board.box())
        frame[y0 - 4:y1 + 4, x0 - 4:x1 + 4] = 255   # a white rim: the corner detector needs the board's edge lit
        frame[y0:y1, x0:x1] = self.full_board.image()[..., None]
        return frame

    def sweep_frame(self) -> np.ndarray:
        frame = self.blank(0)
        x0, y0, x1, y1 = self.rectangle
        frame[y0:y1, x0:x1] = 255
        if self.sweep_board is not None:
            bx0, by0, bx1, by1 = (int(round(v + 0.5)) for v in self.sweep_board.box())
            frame[by0:by1, bx0:bx1] = self.sweep_board.image()[..., None]
        return frame

    def patch_layout(self, count_x: int = 8, count_y: int = 5) -> list[tuple[int, int, int, int]]:
        vx0, vy0, vx1, vy1 = self.visible
        w, h = (vx1 - vx0) // count_x, (vy1 - vy0) // count_y
        return [(vx0 + i * w, vy0 + j * h, vx0 + (i + 1) * w, vy0 + (j + 1) * h)
                for j in range(count_y) for i in range(count_x)]

    def patch_frame(self, codes: np.ndarray, layout) -> np.ndarray:
        frame = self.blank(0)
        for code, (x0, y0, x1, y1) in zip(codes, layout):
            frame[y0:y1, x0:x1] = int(code)
        return frame
