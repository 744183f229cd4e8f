"""The one ArUco dictionary of the project and the printed look of every marker and board.

Robot markers use ids 1..39, fixed reference markers 40..49 (as in `configs/arena.yaml`), and
the ChArUco calibration board ids from 50 up, so that no id means two things. Every printed
marker has a white quiet zone one module wide around its black border: `marker_size_m` is the
side of the black square, as OpenCV measures it.
"""

from __future__ import annotations

import cv2
import numpy as np

from nxtform.geometry import Array

DICTIONARY_NAME = "DICT_4X4_100"
DICTIONARY_ID = cv2.aruco.DICT_4X4_100
MODULES = 6  # 4x4 data bits plus a one-module black border on each side
QUIET_MODULES = 1
ROBOT_IDS = range(1, 40)
REFERENCE_IDS = range(40, 50)
# ChArUco board: 9 x 6 squares, 27 markers with ids 50..76.
BOARD_SQUARES = (9, 6)
BOARD_SQUARE_M = 0.03
BOARD_MARKER_M = 0.022
BOARD_FIRST_ID = 50


def dictionary() -> cv2.aruco.Dictionary:
    """The project's ArUco dictionary."""
    return cv2.aruco.getPredefinedDictionary(DICTIONARY_ID)


def charuco_board(
    squares: tuple[int, int] = BOARD_SQUARES,
    square_m: float = BOARD_SQUARE_M,
    marker_m: float = BOARD_MARKER_M,
) -> cv2.aruco.CharucoBoard:
    """The calibration board, with marker ids from 50 so they never clash with robots."""
    count = (squares[0] * squares[1]) // 2
    ids = np.arange(BOARD_FIRST_ID, BOARD_FIRST_ID + count, dtype=np.int32)
    return cv2.aruco.CharucoBoard(squares, square_m, marker_m, dictionary(), ids)


def marker_image(marker_id: int, module_px: int, quiet_modules: int = QUIET_MODULES) -> Array:
    """The marker as printed (uint8, 0 black, 255 white) with its white quiet zone."""
    core = cv2.aruco.generateImageMarker(dictionary(), int(marker_id), MODULES * module_px, 1)
    pad = quiet_modules * module_px
    return cv2.copyMakeBorder(core, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)


def marker_corners_local(size_m: float) -> Array:
    """Corners (4, 2) of the black square in the marker's own frame, in ArUco order.

    Frame: origin at the centre, +y toward the printed top edge (the robot's front when
    mounted), +x to the right as printed. Order: top-left, top-right, bottom-right, bottom-left.
    """
    s = size_m / 2
    return np.array([[-s, s], [s, s], [s, -s], [-s, -s]])
