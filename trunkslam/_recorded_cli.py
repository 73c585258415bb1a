"""The command line of recorded data: the options of ``trunkslam run`` that read an image folder or a ROS
bag in place of a simulated run, and the subcommands ``bag-info`` and ``export-bag``."""

from __future__ import annotations

import math
import sys

__all__ = ["register", "add_recorded_args", "recorded_sequence", "SIMULATOR_OPTIONS"]

# ``trunkslam run`` options that only a simulated run takes (argparse dest -> option)
SIMULATOR_OPTIONS = {"run": "--run", "scene": "--scene", "frames": "--frames", "seed": "--seed", "size": "--size"}


def register(subparsers) -> None:
    """Add ``bag-info`` and ``export-bag`` to the ``trunkslam`` parser."""
    from trunkslam._bag_export import BAG_FORMATS, IMAGE_MODES

    p = subparsers.add_parser(
        "bag-info", help="list the topics of a ROS bag: type, message count, rate",
        description="List the topics of a ROS 1 bag or a ROS 2 bag folder (sqlite3 or MCAP) with their message "
                    "types, counts, rates and time spans (record times), and which of them `trunkslam run --bag` "
                    "would take by default.")
    p.add_argument("bag", help="a ROS 1 .bag file or a ROS 2 bag folder")
    p.set_defaults(func=_cmd_bag_info)

    p = subparsers.add_parser(
        "export-bag", help="write a simulator run as a ROS bag (images, camera info, odometry, ground truth)",
        description="Write a simulator run directory as a ROS bag: per frame the image (/camera/image_raw, or "
                    "/camera/image_raw/compressed with --images png), /camera/camera_info, the noisy odometry "
                    "(/odom, nav_msgs/Odometry) and the true pose (/ground_truth, geometry_msgs/PoseStamped), "
                    "stamped at the run's times (docs/formats.md, \"ROS bags\").")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a simulator run directory (trunkslam simulate)")
    p.add_argument("out", metavar="OUT", help="the bag to write (a new folder for ROS 2, a new .bag file for ROS 1)")
    p.add_argument("--format", default="ros2", choices=BAG_FORMATS, dest="bag_format",
                   help="ros2 (sqlite3 storage, the default), ros2-mcap or ros1")
    p.add_argument("--images", default="raw", choices=IMAGE_MODES, dest="image_mode",
                   help="raw: sensor_msgs/Image rgb8 (default); png: sensor_msgs/CompressedImage holding the "
                        "frames' PNG files (both lossless)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_export_bag)


def add_recorded_args(p) -> None:
    """The options of ``trunkslam run`` for a recorded sequence: an image folder or a bag."""
    g = p.add_argument_group("a recorded sequence (docs/formats.md, \"Recorded sequence\" and \"ROS bags\") in "
                             "place of a simulated run")
    g.add_argument("--images", default=None, metavar="DIR",
                   help="folder of the images with its times.csv (image,t); needs --camera and --odometry")
    g.add_argument("--bag", default=None, metavar="BAG",
                   help="a ROS 1 .bag file or a ROS 2 bag folder (sqlite3 or MCAP) with the images and the "
                        "odometry; needs --camera (pip install 'trunkslam[bag]')")
    g.add_argument("--camera", default=None, metavar="CAMERA.yaml",
                   help="camera file: the ROS calibration YAML with the camera's mount; with --bag a file "
                        "holding only mount: takes the intrinsics from the bag's CameraInfo")
    g.add_argument("--odometry", default=None, metavar="ODOM",
                   help="--images: odometry as a TUM trajectory (t x y z qx qy qz qw), or as increments in a "
                        ".csv (t,dx,dy,dtheta), interpolated to the image times")
    g.add_argument("--ground-truth", default=None, metavar="GT.tum",
                   help="true trajectory as a TUM file (optional): the report's errors are against it")
    g.add_argument("--image-topic", default=None, metavar="TOPIC",
                   help="--bag: sensor_msgs/Image or CompressedImage topic (default: the bag's only one)")
    g.add_argument("--odom-topic", default=None, metavar="TOPIC",
                   help="--bag: nav_msgs/Odometry topic (default: the bag's only one besides the ground truth's)")
    g.add_argument("--ground-truth-topic", default=None, metavar="TOPIC",
                   help="--bag: the true trajectory as a nav_msgs/Odometry or geometry_msgs/PoseStamped topic "
                        "(optional; in place of --ground-truth)")
    g.add_argument("--camera-info-topic", default=None, metavar="TOPIC",
                   help="--bag with a mount-only camera file: the sensor_msgs/CameraInfo topic of the "
                        "intrinsics (default: the bag's only one)")
    g.add_argument("--odometry-noise", type=float, nargs=3, default=None,
                   metavar=("XY", "THETA_M", "THETA_RAD"),
                   help="the odometry's noise the back ends assume: sigma of x, y per sqrt(metre), of the "
                        "heading per sqrt(metre) and per sqrt(radian turned) (default: the simulator's "
                        "0.02 0.005 0.02)")


def recorded_sequence(args, progress: bool = True):
    """The recorded sequence of ``--images`` or ``--bag`` (checked in full), or None for a simulated run."""
    opts = {"--camera": args.camera, "--odometry": args.odometry, "--ground-truth": args.ground_truth,
            "--odometry-noise": args.odometry_noise}
    bag_opts = {"--image-topic": args.image_topic, "--odom-topic": args.odom_topic,
                "--ground-truth-topic": args.ground_truth_topic, "--camera-info-topic": args.camera_info_topic}
    if args.images is None and args.bag is None:
        given = [k for k, v in {**opts, **bag_opts}.items() if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: only with --images DIR or --bag BAG (a recorded sequence)")
        return None
    if args.images is not None and args.bag is not None:
        raise ValueError("--images and --bag: give one recorded sequence, an image folder or a bag")
    src = "--images" if args.images is not None else "--bag"
    sim_given = [o for d, o in SIMULATOR_OPTIONS.items() if getattr(args, d, None) is not None]
    if sim_given:
        raise ValueError(f"{src} and {', '.join(sim_given)}: {'these are' if len(sim_given) > 1 else 'this is'} "
                         f"for a simulated run and a recorded sequence has no use for "
                         f"{'them' if len(sim_given) > 1 else 'it'}; leave {', '.join(sim_given)} out")
    if args.images is not None:
        given = [k for k, v in bag_opts.items() if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: only with --bag; an image folder takes --odometry and --ground-truth")
        missing = [k for k in ("--camera", "--odometry") if opts[k] is None]
    else:
        if args.odometry is not None:
            raise ValueError("--bag and --odometry: the odometry is read from the bag (--odom-topic)")
        missing = [k for k in ("--camera",) if opts[k] is None]
    if missing:
        raise ValueError(f"{src}: also give {' and '.join(missing)} (docs/formats.md, "
                         f"\"{'Recorded sequence' if src == '--images' else 'ROS bags'}\")")
    if args.detector == "oracle" or args.association == "known":
        raise ValueError(f"{src}: the oracle and --association known need the simulator's true trunks; use "
                         f"a real detector (edgeflow, gabor, asmar) with --association auto")
    from sim import OdometryNoise

    noise = None
    if args.odometry_noise is not None:
        xy, thm, thr = args.odometry_noise
        if not all(math.isfinite(v) and v >= 0 for v in args.odometry_noise):
            raise ValueError(f"--odometry-noise: expected three sigmas >= 0, got {args.odometry_noise}")
        noise = OdometryNoise(xy_sigma_per_sqrt_m=xy, theta_sigma_per_sqrt_m=thm, theta_sigma_per_sqrt_rad=thr)
    if args.images is not None:
        from trunkslam._sequence import read_sequence

        seq = read_sequence(args.images, args.camera, args.odometry, args.ground_truth, noise, progress=progress)
    else:
        from trunkslam._bag import read_bag

        seq = read_bag(args.bag, args.camera, args.image_topic, args.odom_topic, ground_truth=args.ground_truth,
                       ground_truth_topic=args.ground_truth_topic, camera_info_topic=args.camera_info_topic,
                       odometry_noise=noise, progress=progress)
    if seq.dropped:
        print(f"{seq.dropped} images outside the odometry's time range are left out", file=sys.stderr)
    if seq.repeated:
        print(f"{seq.repeated} images with the stamp of an earlier image are left out", file=sys.stderr)
    if seq.undecodable:
        print(f"{len(seq.undecodable)} images cannot be decoded and are skipped: "
              f"{undecodable_summary(seq.undecodable)}", file=sys.stderr)
    return seq


def undecodable_summary(names, n: int = 3) -> str:
    """The first ``n`` names, and how many more."""
    more = f" and {len(names) - n} more" if len(names) > n else ""
    return ", ".join(names[:n]) + more


def _cmd_bag_info(args) -> int:
    from trunkslam._bag import (CAMERA_INFO_TYPES, IMAGE_TYPES, ODOMETRY_TYPES, bag_info, format_bag_info)

    rows = bag_info(args.bag)
    print(format_bag_info(args.bag, rows))
    for kind, types in (("image", IMAGE_TYPES), ("odometry", ODOMETRY_TYPES), ("camera info", CAMERA_INFO_TYPES)):
        found = [r["topic"] for r in rows if r["type"] in types]
        which = (f"{found[0]} (the default)" if len(found) == 1 else
                 "none" if not found else f"{len(found)} topics: choose one")
        print(f"{kind}: {which}")
    return 0


def _cmd_export_bag(args) -> int:
    from sim import read_run
    from trunkslam._bag_export import export_bag

    run = read_run(args.run_dir)
    out = export_bag(run, args.out, fmt=args.bag_format, images=args.image_mode, progress=not args.quiet)
    print(f"{run.n_frames} frames -> {out} ({args.bag_format}, images {args.image_mode})")
    return 0
