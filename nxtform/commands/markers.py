"""`nxtform markers`: print-ready robot markers, reference markers and the ChArUco board.

Each is written as PNG (with its DPI) and PDF at true printed size, its id and size written
beside it. Robot markers: mount them with the printed top edge toward the robot's front
(the tracker's heading points from the marker's bottom edge to its top edge).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from nxtform.commands._inputs import HelpFormatter, count, output_folder
from nxtform.config import load_arena, load_markers
from nxtform.vision.markers import (
    BOARD_FIRST_ID,
    BOARD_MARKER_M,
    BOARD_SQUARE_M,
    BOARD_SQUARES,
    DICTIONARY_NAME,
    MODULES,
    QUIET_MODULES,
    charuco_board,
    marker_image,
)

INCH = 0.0254
TOP_NOTE = "TOP EDGE = ROBOT FRONT"


EPILOG = """\
examples:
  nxtform markers --out markers/                  the fleet's and the arena's markers, 300 dpi
  nxtform markers --out markers/ --dpi 600 --fleet configs/fleet.yaml --arena configs/arena.yaml
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `markers` subcommand."""
    p = subparsers.add_parser("markers", help="write printable markers and the ChArUco board",
                              description=__doc__, epilog=EPILOG,
                              formatter_class=HelpFormatter)
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="folder to write into (made if missing)")
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"), metavar="FILE",
                   help="the robots' markers: ids, sizes, heights")
    p.add_argument("--arena", type=Path, default=Path("configs/arena.yaml"), metavar="FILE",
                   help="the arena's reference markers")
    p.add_argument("--dpi", type=count("dots per inch", 72, 2400), default=300,
                   help="print resolution of the PNGs (default: %(default)s dots per inch)")
    p.set_defaults(func=run)


def _page(path: Path, image: np.ndarray, size_m: tuple[float, float], lines: list[str],
          dpi: int) -> None:
    """One PDF and one PNG: `image` at exactly `size_m` (w, h) with text below it."""
    import matplotlib  # here, not at the top: every command's start-up would load it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w_in, h_in = size_m[0] / INCH, size_m[1] / INCH
    margin, text_h = 0.4, 0.25 * (len(lines) + 1)
    fig_w, fig_h = w_in + 2 * margin, h_in + 2 * margin + text_h
    fig = plt.figure(figsize=(fig_w, fig_h))
    ax = fig.add_axes((margin / fig_w, (margin + text_h) / fig_h, w_in / fig_w, h_in / fig_h))
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    ax.set_axis_off()
    for k, line in enumerate(lines):
        fig.text(margin / fig_w, (margin + text_h - 0.25 * (k + 1)) / fig_h, line,
                 fontsize=9, family="monospace")
    fig.savefig(path.with_suffix(".pdf"))
    fig.savefig(path.with_suffix(".png"), dpi=dpi)
    plt.close(fig)


def _marker_page(out: Path, stem: str, marker_id: int, size_m: float, dpi: int,
                 lines: list[str]) -> None:
    """One marker with its quiet zone at true size."""
    module_px = max(4, round(size_m / MODULES / INCH * dpi))
    img = marker_image(marker_id, module_px, QUIET_MODULES)
    full = size_m * (MODULES + 2 * QUIET_MODULES) / MODULES
    _page(out / stem, img, (full, full), lines, dpi)


def run(args: argparse.Namespace) -> int:
    """Write every marker and the board; list them in `markers.txt`."""
    out = output_folder(args.out, "--out")
    fleet = load_markers(args.fleet)
    arena = load_arena(args.arena)
    out.mkdir(parents=True, exist_ok=True)
    listing = [f"dictionary {DICTIONARY_NAME}; sizes are the black square's side; "
               f"each has a white quiet zone of {QUIET_MODULES} module (1/{MODULES} of the side)"]
    for r in fleet.robots:
        lines = [f"robot {r.name}  id {r.marker_id}  {r.marker_size_m * 1000:.0f} mm",
                 f"{TOP_NOTE}  (mount at {r.marker_height_m * 1000:.0f} mm height)"]
        _marker_page(out, f"robot_{r.name}_id{r.marker_id}", r.marker_id, r.marker_size_m,
                     args.dpi, lines)
        listing.append(f"robot_{r.name}_id{r.marker_id}: robot {r.name}, id {r.marker_id}, "
                       f"{r.marker_size_m * 1000:.0f} mm, {TOP_NOTE.lower()}")
    for m in arena.reference_markers:
        lines = [f"reference id {m.marker_id}  {m.size_m * 1000:.0f} mm",
                 f"floor at ({m.x:.3f}, {m.y:.3f}) m, top edge toward +y turned "
                 f"{np.degrees(m.yaw):.0f} deg"]
        _marker_page(out, f"reference_id{m.marker_id}", m.marker_id, m.size_m, args.dpi, lines)
        listing.append(f"reference_id{m.marker_id}: id {m.marker_id}, {m.size_m * 1000:.0f} mm, "
                       f"centre ({m.x}, {m.y}) m")
    board = charuco_board()
    cols, rows = BOARD_SQUARES
    px = round(BOARD_SQUARE_M / INCH * args.dpi)
    img = board.generateImage((cols * px, rows * px), marginSize=0)
    lines = [f"ChArUco {cols}x{rows} squares of {BOARD_SQUARE_M * 1000:.0f} mm, markers "
             f"{BOARD_MARKER_M * 1000:.0f} mm, ids {BOARD_FIRST_ID}.."
             f"{BOARD_FIRST_ID + cols * rows // 2 - 1}, {DICTIONARY_NAME}",
             "print at 100 % (no scaling), glue flat on a rigid board"]
    _page(out / "charuco_board", img, (cols * BOARD_SQUARE_M, rows * BOARD_SQUARE_M), lines,
          args.dpi)
    listing.append(lines[0])
    (out / "markers.txt").write_text("\n".join(listing) + "\n")
    print(f"wrote {len(fleet.robots)} robot markers, {len(arena.reference_markers)} reference "
          f"markers and the ChArUco board to {out}")
    print("robot markers: mount with the printed top edge toward the robot's front")
    return 0
