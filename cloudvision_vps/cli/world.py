"""``cloudvision world generate`` and ``cloudvision world preview`` (light imports only)."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

GROUP_HELP = "synthetic scout/robot worlds (textured indoor sites rendered by ray casting)"


def _generate(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import CommandError, UsageError
    from cloudvision_vps.world import SCENARIO_NAMES, generate_world

    if args.scenario not in SCENARIO_NAMES:
        raise UsageError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIO_NAMES)}")
    options = dict(
        scout_frames=args.scout_frames, robot_frames=args.robot_frames,
        lateral_offset=args.lateral_offset, heading_offset_deg=args.heading_offset_deg,
        handheld=args.handheld, rgbd=args.rgbd, image_scale=args.image_scale,
        noise=not args.no_noise, blur_px=args.blur, robot_exposure=args.robot_exposure,
        lidar_range_noise=args.lidar_range_noise, lidar_dropout=args.lidar_dropout,
        lidar_max_range=args.lidar_max_range, shadows=not args.no_shadows, overwrite=args.overwrite,
        robot_distortion=args.robot_distortion, motion_blur=args.motion_blur,
    )
    t0 = time.perf_counter()
    try:
        out = generate_world(args.scenario, Path(args.out), args.seed, **options)
    except (ValueError, FileExistsError) as exc:
        raise CommandError(str(exc)) from None
    if args.json:
        print(json.dumps({"world": str(out), "scenario": args.scenario, "seed": args.seed,
                          "time_s": round(time.perf_counter() - t0, 2)}))
        return 0
    print(f"world {args.scenario!r} (seed {args.seed}) written to {out} in {time.perf_counter() - t0:.1f} s")
    return 0


def _preview(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import CommandError
    from cloudvision_vps.world.preview import make_preview

    try:
        out = make_preview(Path(args.world), Path(args.out), frames=args.frames)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    print(json.dumps({"out": str(out)}) if args.json else f"preview written to {out}")
    return 0


def register(cli) -> None:
    p = cli.command(
        "generate", _generate,
        help="Generate a synthetic world: a scout run (camera + VLP-16-like LiDAR, KITTI layout) "
             "and a robot run (camera only) through a textured indoor site. The world frame is the "
             "map frame (metres, z up); all poses are in it (KITTI frame 0 is not the identity).",
        group="world", group_help=GROUP_HELP, extra="mapping")
    p.add_argument("--json", action="store_true", help="print {world, scenario, seed} as JSON")
    p.add_argument("--scenario", default="office",
                   help="office (rooms + corridor ring, 77 m loop), small (one room, fast), "
                        "office-changed (robot under other lighting/exposure, a few objects moved), "
                        "office-moving / small-moving (carts and people moving during the runs; "
                        "scout/labels/ marks the LiDAR returns on them)")
    p.add_argument("--out", required=True, help="output folder (must be empty unless --overwrite)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed -> identical files)")
    p.add_argument("--scout-frames", type=int, default=None,
                   help="scout frames at 10 Hz, at most 1.5 m/s: one loop when that suffices "
                        "(default: office 520 = the whole 77 m loop, small 72 = its whole loop)")
    p.add_argument("--robot-frames", type=int, default=None,
                   help="robot query frames at 5 Hz, at most 1.3 m/s (default: office 300 = one "
                        "loop, small 24)")
    p.add_argument("--lateral-offset", type=float, default=1.0,
                   help="robot lateral offset from the scout path: varies smoothly in "
                        "[0.3, 1.0] x this (metres), reduced near obstacles")
    p.add_argument("--heading-offset-deg", type=float, default=0.0,
                   help="robot heading differs from the scout's at the same place by up to +-this")
    p.add_argument("--handheld", action="store_true",
                   help="robot camera carried by hand at ~1.35 m, swinging in yaw and pitch")
    p.add_argument("--rgbd", action="store_true", help="also write the scout run in the 7-Scenes layout")
    p.add_argument("--image-scale", type=float, default=1.0,
                   help="scale both cameras (640x480 at 1.0; 0.25 for quick tests)")
    p.add_argument("--no-noise", action="store_true",
                   help="no camera noise, no LiDAR range noise or dropouts")
    p.add_argument("--blur", type=float, default=0.0, help="robot camera Gaussian blur sigma, px")
    p.add_argument("--robot-exposure", type=float, default=None,
                   help="robot camera exposure gain (default 1.0; office-changed 0.65)")
    p.add_argument("--lidar-range-noise", type=float, default=0.01, help="LiDAR range noise std, m")
    p.add_argument("--lidar-dropout", type=float, default=0.01, help="fraction of LiDAR returns lost")
    p.add_argument("--lidar-max-range", type=float, default=100.0, help="LiDAR max range, m")
    p.add_argument("--no-shadows", action="store_true", help="bake the lighting without shadows")
    p.add_argument("--robot-distortion", action="store_true",
                   help="robot camera with lens distortion (OPENCV model k1, k2, p1, p2)")
    p.add_argument("--motion-blur", action="store_true",
                   help="smear robot images by the camera's yaw rate over a 10 ms exposure")
    p.add_argument("--overwrite", action="store_true", help="replace an existing world folder")

    p = cli.command("preview", _preview,
                    help="Contact sheet of scout/robot frames and a bird's-eye view of both "
                         "trajectories over the floor plan.", group="world", group_help=GROUP_HELP,
                    extra="mapping")
    p.add_argument("--json", action="store_true", help="print {out} as JSON")
    p.add_argument("world", help="a folder written by 'cloudvision world generate'")
    p.add_argument("--out", default="preview.png", help="output PNG")
    p.add_argument("--frames", type=int, default=4, help="frames per run in the contact sheet")
