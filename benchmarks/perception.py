"""Perception benchmark: the stereo chain on Drake-rendered sequences of incoming balls.

For each sequence (seeded): a ground-truth incoming ball (``incoming.sample_incoming``),
rendered by two RgbdSensors (VTK, EGL) at the camera rate, degraded on the image (motion blur,
lens distortion, sensor noise, dropped frames), with distractors in part of the frames (a second
orange ball lying still, a skin-coloured hand-like blob moving by the table). The chain (ROI
prediction, detection in both images, triangulation, tracker with EKF and spin fit) runs on each
stereo frame with the images already in memory; its time per frame is the frame latency (one
thread; wall clock, with the process's CPU time beside it since the machine is shared). The hit
prediction (timed on its own) made from the last estimate at least 100 ms before the ball
reaches the hitting plane is compared with the truth there. The load average at the start and
the end is recorded with the figures.

    .venv/bin/python benchmarks/perception.py            # writes benchmarks/results/perception.json
    .venv/bin/python benchmarks/perception.py --sequences 2 --out /tmp/p.json   # quick look

``--realistic-only`` runs the realistic mode instead (``perception_realistic``: a perturbed,
calibrated rig, real-ball pixel noise, flights with model mismatch, at 150 and 25 fps) and
writes its figures under the key "realistic" of the results file, the other keys unchanged:

    .venv/bin/python benchmarks/perception.py --realistic-only             # --flights 100
    .venv/bin/python benchmarks/perception.py --realistic-only --flights 4 --out /tmp/r.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402  (thread limits must be set before numpy loads)
import gc  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ttdrake.estimation.camera_model import default_stereo_rig  # noqa: E402
from ttdrake.estimation.detection import DetectorConfig, detect  # noqa: E402
from ttdrake.estimation.hit_prediction import predict_hit  # noqa: E402
from ttdrake.estimation.image_effects import (  # noqa: E402
    ImageEffectsConfig,
    degrade,
    distortion_maps,
)
from ttdrake.estimation.kernels import warm_up  # noqa: E402
from ttdrake.estimation.tracker import BallTracker  # noqa: E402
from ttdrake.estimation.triangulation import (  # noqa: E402
    TriangulationConfig,
    triangulate,
    triangulate_pair,
)
from ttdrake.learning.run_log import write_text_atomic  # noqa: E402
from ttdrake.physics.table import BALL_RADIUS  # noqa: E402
from ttdrake.scenarios.incoming import sample_incoming  # noqa: E402
from ttdrake.systems.camera_sim import HIDDEN, SceneRenderer  # noqa: E402

PREDICTION_LEAD_S = 0.100  # s, the last prediction used is made at least this long before impact
#: the recorded rallies of the realistic mode: ``../shared/data/gdm/rallies.json`` beside the repo
DEFAULT_RALLIES = (
    Path(__file__).resolve().parents[1].parent / "shared" / "data" / "gdm" / "rallies.json"
)


def _distractor_schedule(rng: np.random.Generator, n_frames: int) -> dict:
    """Frame intervals and positions of the distractors of one sequence."""
    sched = {}
    if rng.random() < 0.7:
        a = int(rng.integers(0, n_frames // 2))
        sched["distractor_ball"] = (
            a,
            a + int(rng.integers(n_frames // 5, n_frames // 2)),
            np.array([rng.uniform(0.1, 2.6), rng.uniform(-0.7, 0.7), BALL_RADIUS]),
            np.zeros(3),
        )
    if rng.random() < 0.7:
        a = int(rng.integers(0, n_frames // 2))
        side = rng.choice([-1.0, 1.0])
        sched["hand"] = (
            a,
            a + int(rng.integers(n_frames // 5, n_frames // 2)),
            np.array(
                [rng.uniform(-0.2, 2.0), side * rng.uniform(0.85, 1.0), rng.uniform(0.0, 0.4)]
            ),
            np.array([rng.uniform(-1.0, 1.0), 0.0, rng.uniform(-0.3, 0.3)]),  # m/s
        )
    return sched


def run_sequence(seed: int, renderer: SceneRenderer, maps, effects, det_cfg, tri_cfg) -> dict:
    rng = np.random.default_rng(seed)
    rig = renderer.rig
    traj = sample_incoming(rng)
    rate = rig.left.rate_hz
    t0 = rng.uniform(0.0, 1.0 / rate)
    times = np.arange(t0, traj.t_hit + 2.0 / rate, 1.0 / rate)
    sched = _distractor_schedule(rng, len(times))
    tracker = BallTracker(params=traj.params, rate_hz=rate)
    out = {
        "tri_err_mm": [],
        "det_err_px": [],
        "latency_ms": [],
        "cpu_ms": [],
        "hit_ms": [],
        "hit_cpu_ms": [],
    }
    search = []  # whether the frame searched whole images (no track yet)
    last_pred = None
    frames_with_distractor = 0
    dropped = 0
    for k, t in enumerate(times):
        p, v, _ = traj.state(t)
        positions = {"ball": p}
        for name, (a, b, p0, vel) in sched.items():
            if a <= k < b:
                positions[name] = p0 + vel * (k - a) / rate
        visible = [n for n in positions if n != "ball"]
        frames_with_distractor += bool(visible)
        ideal_imgs = renderer.render(positions)
        images = []
        for cam in rig.cameras:
            ideal = renderer.scene.ideal[cam.name]
            uv_i = ideal.project(p, distort=False)
            duv = ideal.projection_jacobian(p) @ v * effects.exposure_s
            radius_px = ideal.fx * BALL_RADIUS / ideal.to_camera(p)[2]
            img = degrade(
                ideal_imgs[cam.name],
                cam,
                renderer.scene.margins[cam.name],
                maps[cam.name],
                effects,
                rng,
                uv_i,
                duv,
                radius_px,
            )
            dropped += img is None
            images.append(img)
        # --- the timed chain: ROI prediction, detection, triangulation, filter ---
        t_start = time.perf_counter()
        c_start = time.process_time()
        rois = tracker.predicted_rois(rig, t)
        dets = [
            detect(img, det_cfg, None if rois is None else [rois[i]])
            for i, img in enumerate(images)
        ]
        points = triangulate(rig, dets[0], dets[1], tri_cfg)
        tracker.step(t, points)
        est = tracker.estimate()
        out["latency_ms"].append(1e3 * (time.perf_counter() - t_start))
        out["cpu_ms"].append(1e3 * (time.process_time() - c_start))
        search.append(rois is None)
        # --- evaluation (not timed) ---
        true_uv = [cam.project(p) for cam in rig.cameras]
        matched = []
        for i in range(2):
            best = min(dets[i], key=lambda d: np.hypot(*(d.uv - true_uv[i])), default=None)
            if best is not None and np.hypot(*(best.uv - true_uv[i])) < 3.0:
                out["det_err_px"].append(float(np.hypot(*(best.uv - true_uv[i]))))
                matched.append(best)
        if len(matched) == 2:
            uv_l = rig.left.undistort_pixels(matched[0].uv[None])[0]
            uv_r = rig.right.undistort_pixels(matched[1].uv[None])[0]
            il = np.array(
                [rig.left.fx * uv_l[0] + rig.left.cx, rig.left.fy * uv_l[1] + rig.left.cy]
            )
            ir = np.array(
                [rig.right.fx * uv_r[0] + rig.right.cx, rig.right.fy * uv_r[1] + rig.right.cy]
            )
            q, _, _ = triangulate_pair(rig, il, ir)
            out["tri_err_mm"].append(1e3 * float(np.linalg.norm(q - p)))
        if est.valid and t <= traj.t_hit - PREDICTION_LEAD_S:
            h0, hc0 = time.perf_counter(), time.process_time()
            hp = predict_hit(est.t, np.r_[est.p_TB, est.v_TB], est.P, est.w_B, tracker.params)
            out["hit_ms"].append(1e3 * (time.perf_counter() - h0))
            out["hit_cpu_ms"].append(1e3 * (time.process_time() - hc0))
            if hp.valid:
                last_pred = hp
    p_h, v_h, w_h = traj.hit_state()
    res = {
        "seed": seed,
        "frames": len(times),
        "dropped_camera_frames": int(dropped),
        "search_frames": int(sum(search)),
        "search": search,
        "frames_with_distractor": int(frames_with_distractor),
        **out,
    }
    if last_pred is not None:
        e_w = last_pred.w_B - w_h
        e_v = v_h / np.linalg.norm(v_h)
        res.update(
            hit_pos_err_mm=1e3 * float(np.linalg.norm(last_pred.p_TB - p_h)),
            hit_vel_err_mps=float(np.linalg.norm(last_pred.v_TB - v_h)),
            hit_spin_perp_err=float(np.linalg.norm(e_w - (e_w @ e_v) * e_v)),
            hit_time_err_ms=1e3 * float(last_pred.t_hit - traj.t_hit),
            lead_s=float(traj.t_hit - last_pred.t_made),
            hit_pos_sigma_mm=1e3 * float(np.sqrt(last_pred.cov[1, 1] + last_pred.cov[2, 2])),
        )
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=20)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--noise", type=float, default=25.0, help="sensor noise std (DN)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "perception.json"
    )
    ap.add_argument(
        "--realistic-only",
        action="store_true",
        help="run only the realistic mode and write it under 'realistic' of --out",
    )
    ap.add_argument("--flights", type=int, default=100, help="realistic mode: flights per rate")
    ap.add_argument(
        "--rallies", type=Path, default=DEFAULT_RALLIES, help="realistic mode: rallies.json"
    )
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if args.realistic_only:
        return _realistic(args)
    rig = default_stereo_rig(args.width, args.height)
    renderer = SceneRenderer(rig)
    renderer.render({"ball": HIDDEN})  # warm-up
    warm_up()  # compile / load the numba kernels before anything is timed
    # A real-time process moves its set-up objects (Drake, VTK, numba) out of the cyclic
    # collector's reach; otherwise a full collection (tens of ms) lands in a random frame.
    gc.collect()
    gc.freeze()
    load_start = os.getloadavg()
    maps = {c.name: distortion_maps(c, renderer.scene.margins[c.name]) for c in rig.cameras}
    effects = ImageEffectsConfig(noise_sigma=args.noise, exposure_s=2.0e-3, drop_probability=0.05)
    det_cfg, tri_cfg = DetectorConfig(), TriangulationConfig.for_rig(rig)
    seqs = []
    wall = time.time()
    for i in range(args.sequences):
        r = run_sequence(args.seed * 1000 + i, renderer, maps, effects, det_cfg, tri_cfg)
        seqs.append(r)
        print(
            f"seq {i}: frames {r['frames']}, "
            f"hit pos {r.get('hit_pos_err_mm', float('nan')):.1f} mm, "
            f"vel {r.get('hit_vel_err_mps', float('nan')):.3f} m/s, "
            f"spin {r.get('hit_spin_perp_err', float('nan')):.1f} rad/s, "
            f"latency {np.median(r['latency_ms']):.2f} ms (cpu {np.median(r['cpu_ms']):.2f}), "
            f"load {os.getloadavg()[0]:.1f}",
            flush=True,
        )

    def cat(key):
        return np.array([x for s in seqs for x in s[key]])

    def per_seq(key):
        return np.array([s[key] for s in seqs if key in s])

    lat, cpu, hit = cat("latency_ms"), cat("cpu_ms"), cat("hit_ms")
    srch = cat("search").astype(bool)
    load_end = os.getloadavg()
    frames = sum(s["frames"] for s in seqs)
    result = {
        "resolution": [args.width, args.height],
        "camera_rate_hz": rig.left.rate_hz,
        "sequences": args.sequences,
        "frames": frames,
        "sequences_with_hit_prediction": int(len(per_seq("hit_pos_err_mm"))),
        "sensor_noise_dn": args.noise,
        "exposure_s": effects.exposure_s,
        "dropped_camera_frame_fraction": sum(s["dropped_camera_frames"] for s in seqs)
        / (2 * frames),
        "distractor_frame_fraction": sum(s["frames_with_distractor"] for s in seqs) / frames,
        "detection_error_px_median": float(np.median(cat("det_err_px"))),
        "detection_error_px_rms": float(np.sqrt(np.mean(cat("det_err_px") ** 2))),
        "triangulation_error_mm_median": float(np.median(cat("tri_err_mm"))),
        "triangulation_error_mm_p95": float(np.percentile(cat("tri_err_mm"), 95)),
        "hit_position_error_mm_median": float(np.median(per_seq("hit_pos_err_mm"))),
        "hit_position_error_mm_max": float(np.max(per_seq("hit_pos_err_mm"))),
        "hit_velocity_error_mps_median": float(np.median(per_seq("hit_vel_err_mps"))),
        "hit_spin_error_rad_s_median": float(np.median(per_seq("hit_spin_perp_err"))),
        "hit_time_error_ms_median_abs": float(np.median(np.abs(per_seq("hit_time_err_ms")))),
        "prediction_lead_s_median": float(np.median(per_seq("lead_s"))),
        "frame_latency_ms_median": float(np.median(lat)),
        "frame_latency_ms_p99": float(np.percentile(lat, 99)),
        "frame_latency_ms_p90": float(np.percentile(lat, 90)),
        "frame_latency_ms_max": float(np.max(lat)),
        "frame_latency_tracking_ms_median": float(np.median(lat[~srch])),
        "frame_latency_search_ms_median": float(np.median(lat[srch])),
        "search_frame_fraction": float(np.mean(srch)),
        "frame_cpu_ms_median": float(np.median(cpu)),
        "frame_cpu_ms_p99": float(np.percentile(cpu, 99)),
        "hit_prediction_ms_median": float(np.median(hit)),
        "hit_prediction_ms_p99": float(np.percentile(hit, 99)),
        "hit_prediction_cpu_ms_median": float(np.median(cat("hit_cpu_ms"))),
        "hit_prediction_scope": "predict_hit per frame with an estimate (compiled flight with "
        "covariance to the hitting plane), timed on its own, outside the frame latency",
        "latency_scope": "ROI prediction + detection (2 images) + triangulation + tracker "
        "(EKF, spin fit) per stereo frame, images in memory, one thread; frame_latency_* is wall "
        "clock (time.perf_counter), frame_cpu_* is this process's CPU time (time.process_time, all "
        "its threads; less sensitive to other jobs on the machine)",
        "machine": f"{platform.machine()} {platform.processor() or ''} "
        f"({os.cpu_count()} cores shared with other jobs)".strip(),
        "gc": "gc.freeze() after set-up (the collector stays on)",
        "load_average_start": [round(x, 2) for x in load_start],
        "load_average_end": [round(x, 2) for x in load_end],
        "wall_time_s": round(time.time() - wall, 1),
        "per_sequence": [{k: v for k, v in s.items() if not isinstance(v, list)} for s in seqs],
    }
    if args.out.is_file():  # the realistic mode's figures (--realistic-only) stay
        old = json.loads(args.out.read_text())
        if "realistic" in old:
            result["realistic"] = old["realistic"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    shown = {k: v for k, v in result.items() if k not in ("per_sequence", "realistic")}
    print(json.dumps(shown, indent=2))
    return 0


def _realistic(args: argparse.Namespace) -> int:
    """The realistic mode, written under "realistic" of ``args.out`` (read, update, replace
    atomically, so the rendered mode's figures stay as they are)."""
    from perception_realistic import run_realistic  # beside this script

    realistic = run_realistic(
        lead_s=PREDICTION_LEAD_S, flights=args.flights, seed=args.seed, rallies_path=args.rallies
    )
    result = json.loads(args.out.read_text()) if args.out.is_file() else {}
    result["realistic"] = realistic
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(result, indent=2))
    for rate, figures in realistic.items():
        shown = {k: v for k, v in figures.items() if k not in ("per_flight", "setup")}
        print(rate, "fps:", json.dumps(shown, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
