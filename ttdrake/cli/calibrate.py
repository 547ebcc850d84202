"""``ttdrake calibrate``: stereo calibration from checkerboard image pairs, written to a file.

    ttdrake calibrate IMAGES_DIR --out calib.yaml [--cols 8 --rows 5 --square 0.09]
    ttdrake calibrate IMAGES_DIR --simulate 24 --out calib.yaml   # render the images first

IMAGES_DIR holds ``left_NN.png`` / ``right_NN.png`` pairs of the board held in view of both
cameras, and ``table_left_KK.png`` / ``table_right_KK.png`` with the board lying flat, printed
face up, on the table at the K-th place of ``--board-xy X Y [X Y ...]`` (its first inner corner,
m in T; its x along +x_T, its y along -y_T; one place may be ``table_left.png`` /
``table_right.png``). The cameras' pose in T is fitted to every table corner either camera
found (``calibration.rig_pose_in_table``): the default places, one near each corner of the
table, pin the orientation far better than one board in the middle. The result (intrinsics,
distortion, X_TC of both cameras) is written as YAML or JSON by the suffix of ``--out`` and read
back with ``camera_model.load_calibration``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from ttdrake.estimation.calibration import (
    Checkerboard,
    calibrate_stereo,
    find_corners,
    rig_from_calibration,
    rig_pose_in_table,
)
from ttdrake.estimation.camera_model import StereoRig, save_calibration

BOARD_THICKNESS = 0.006  # m, the rendered board's plate (its printed face is this far above z_T=0)
#: (x, y) m in T of the board's first inner corner on the table, one place per quarter of the
#: table (the board, 0.81 x 0.54 m with its border, stays on the table and off the net line)
TABLE_PLACES = ((0.15, 0.65), (0.15, -0.2), (1.75, 0.65), (1.75, -0.2))


def table_places(xy) -> list[tuple[float, float]]:
    """``--board-xy`` values as (x, y) places: a flat list of pairs, or one pair."""
    flat = [float(v) for v in np.ravel(xy)]
    if not flat or len(flat) % 2:
        raise ValueError(f"--board-xy needs X Y pairs, got {flat}")
    return list(zip(flat[0::2], flat[1::2], strict=True))


def _table_image(images: Path, side: str, k: int, places: int) -> Path:
    path = images / f"table_{side}_{k:02d}.png"
    if places == 1 and not path.exists():
        path = images / f"table_{side}.png"  # the one-place name
    return path


def board_pose_on_table(x: float, y: float, thickness: float = BOARD_THICKNESS):
    """(R_TF, p_TF) of a board lying face up: z_F down, x_F along +x_T, y_F along -y_T."""
    R_TF = np.diag([1.0, -1.0, -1.0])
    return R_TF, np.array([x, y, thickness])


def simulate_images(
    out_dir: Path, n_views: int, board: Checkerboard, seed: int, xy, rig: StereoRig | None = None
) -> None:
    """Render board views (lens distortion applied) into out_dir, seen by ``rig``: the cameras
    that really hang there, which the calibration must recover (default: the nominal
    ``default_stereo_rig(640, 512)``; a benchmark passes a perturbed one)."""
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    from ttdrake.estimation.camera_model import default_stereo_rig
    from ttdrake.estimation.image_effects import distortion_maps
    from ttdrake.systems.camera_sim import CheckerboardRenderer

    if rig is None:
        rig = default_stereo_rig(640, 512)
    renderer = CheckerboardRenderer(rig, board)
    maps = {c.name: distortion_maps(c, renderer.margins[c.name]) for c in rig.cameras}
    rng = np.random.default_rng(seed)
    out_dir.mkdir(parents=True, exist_ok=True)

    for k in range(n_views):
        rpy = RollPitchYaw(
            np.pi + rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6)
        )
        p = [rng.uniform(0.0, 2.3), rng.uniform(-0.6, 0.3), rng.uniform(0.2, 1.2)]
        imgs = renderer.render(RigidTransform(rpy, p))
        for cam, side in zip(rig.cameras, ("left", "right"), strict=True):
            img = cv2.remap(imgs[cam.name], *maps[cam.name], cv2.INTER_LINEAR)
            cv2.imwrite(str(out_dir / f"{side}_{k:02d}.png"), img[:, :, ::-1])
    for k, place in enumerate(table_places(xy)):
        R_TF, p_TF = board_pose_on_table(*place)
        imgs = renderer.render(RigidTransform(RotationMatrix(R_TF), p_TF))
        for cam, side in zip(rig.cameras, ("left", "right"), strict=True):
            img = cv2.remap(imgs[cam.name], *maps[cam.name], cv2.INTER_LINEAR)
            cv2.imwrite(str(out_dir / f"table_{side}_{k:02d}.png"), img[:, :, ::-1])


def calibrate_directory(images: Path, board: Checkerboard, xy, rate_hz: float):
    """Calibrate from the files in ``images``; returns (rig, StereoCalibration)."""
    cl, cr, size = [], [], None
    for left in sorted(images.glob("left_*.png")):
        right = images / left.name.replace("left_", "right_")
        if not right.exists():
            continue
        a = cv2.imread(str(left))[:, :, ::-1]
        b = cv2.imread(str(right))[:, :, ::-1]
        size = (a.shape[1], a.shape[0])
        ca, cb = find_corners(a, board), find_corners(b, board)
        if ca is not None and cb is not None:
            cl.append(ca)
            cr.append(cb)
    if size is None:
        raise SystemExit(f"no left_*.png / right_*.png pairs in {images}")
    calib = calibrate_stereo(cl, cr, board, size)
    places = table_places(xy)
    views = []
    for k, place in enumerate(places):
        found = []
        for side in ("left", "right"):
            image = cv2.imread(str(_table_image(images, side, k, len(places))))
            found.append(None if image is None else find_corners(image[:, :, ::-1], board))
        views.append((*found, *board_pose_on_table(*place)))
    if all(v[0] is None for v in views):
        raise SystemExit(
            f"no board on the table found in {images}/table_left_KK.png (places {places})"
        )
    X_TL = rig_pose_in_table(calib, views, board)
    return rig_from_calibration(calib, X_TL, rate_hz), calib


def _run(args: argparse.Namespace) -> int:
    board = Checkerboard(cols=args.cols, rows=args.rows, square=args.square)
    images = Path(args.images)
    if args.simulate:
        simulate_images(images, args.simulate, board, args.seed, args.board_xy)
    rig, calib = calibrate_directory(images, board, args.board_xy, args.rate)
    save_calibration(
        args.out,
        rig,
        extra={
            "rms_left_px": calib.rms_left_px,
            "rms_right_px": calib.rms_right_px,
            "rms_stereo_px": calib.rms_stereo_px,
            "board": {"cols": board.cols, "rows": board.rows, "square_m": board.square},
        },
    )
    print(
        f"wrote {args.out}: RMS reprojection left {calib.rms_left_px:.3f} px, right "
        f"{calib.rms_right_px:.3f} px, stereo {calib.rms_stereo_px:.3f} px"
    )
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="stereo camera calibration from checkerboards")
    p.add_argument("images", help="directory of left_NN.png / right_NN.png and table_*.png")
    p.add_argument("--out", required=True, help="calibration file (.yaml or .json)")
    p.add_argument("--cols", type=int, default=8, help="inner corners per row")
    p.add_argument("--rows", type=int, default=5, help="inner corners per column")
    p.add_argument("--square", type=float, default=0.09, help="square side (m)")
    p.add_argument(
        "--board-xy",
        type=float,
        nargs="+",
        default=[v for place in TABLE_PLACES for v in place],
        metavar="X Y",
        help="first inner corner of the board on the table (m, frame T), one X Y pair per "
        "table_left_KK.png / table_right_KK.png (default: one place per quarter of the table)",
    )
    p.add_argument("--rate", type=float, default=150.0, help="camera frame rate (Hz)")
    p.add_argument("--simulate", type=int, default=0, help="render this many views first")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated views")
    p.set_defaults(func=_run)
