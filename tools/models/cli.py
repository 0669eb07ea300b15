"""``cloudvision models ...``: build the shipped defaults, list them, convert official weights."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

GROUP_HELP = "build, list and convert the ONNX models (dense features, global descriptors)"


def register(cli) -> None:
    p = cli.command("build", cmd_build, help="regenerate the shipped default models "
                    "deterministically (needs torch and onnx)", group="models",
                    group_help=GROUP_HELP, extra="train")
    p.add_argument("--json", action="store_true", help="print the built models as JSON")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: the package's weights folder)")
    p.add_argument("--seed", type=int, default=0, help="seed of the image sampling and k-means "
                   "(and of the CNN training)")
    p.add_argument("--train", action="store_true", help="also train the dense CNN "
                   "(registry name 'cnn'; about 10-15 min on one CPU core)")
    p.add_argument("--only-trained", action="store_true",
                   help="build only the trained dense CNN (implies --train)")
    p.add_argument("--real-tum", type=Path, default=None, metavar="DIR",
                   help="also fine-tune the dense CNN on real view pairs of this TUM RGB-D "
                        "folder's map frames (map_frames.txt; never a frame of "
                        "queries_gt.txt), mixed with rendered pairs: registry name 'cnn_real' "
                        "(about 10 min on one CPU core); starts from the CNN in --out when "
                        "there, else the shipped one")
    p.add_argument("--only-real", action="store_true",
                   help="build only the real-data CNN (needs --real-tum)")

    p = cli.command("feature-metrics", cmd_feature_metrics, group="models", group_help=GROUP_HELP,
                    help="feature-level metrics of dense models on held-out rendered pairs of a "
                         "world: 9x9 nearest-neighbour accuracy, alignment-cost basin, runtime",
                    extra="server")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--world", type=Path, help="a generated world folder (rendered pairs)")
    src.add_argument("--7scenes", dest="sevenscenes", type=Path, metavar="DIR",
                     help="a 7-Scenes folder (frame k, k + 10 pairs; depth not registered)")
    src.add_argument("--tum", type=Path, metavar="DIR",
                     help="a TUM RGB-D protocol folder: pairs 3-20 frames apart among the last "
                          "40 map frames (held out of the cnn_real training; never a query)")
    p.add_argument("--model", action="append", default=None,
                   help="registry name or .onnx path (repeatable; default: every dense model)")
    p.add_argument("--pairs", type=int, default=12, help="number of held-out view pairs")
    p.add_argument("--seed", type=int, default=7, help="seed of the pairs and points")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="also write the results here (JSON)")
    p.add_argument("--json", action="store_true", help="print the results as JSON (no table)")

    p = cli.command("list", cmd_list, help="list the registered models and their metadata",
                    group="models", group_help=GROUP_HELP)
    p.add_argument("--json", action="store_true", help="print the models as JSON")

    p = cli.command("convert-pixloc", cmd_convert_pixloc, group="models", group_help=GROUP_HELP,
                    help="convert a PixLoc checkpoint (checkpoint_best.tar) to a dense-features "
                         "ONNX model", extra="train")
    p.add_argument("checkpoint", type=Path, help="PixLoc checkpoint_best.tar")
    p.add_argument("--out", type=Path, required=True, help="output .onnx file")

    p = cli.command("convert-netvlad", cmd_convert_netvlad, group="models",
                    group_help=GROUP_HELP,
                    help="convert hloc's NetVLAD MATLAB struct (Pitts30K_struct.mat) to a "
                         "global-descriptor ONNX model", extra="train")
    p.add_argument("mat", type=Path, help="Pitts30K_struct.mat (or TokyoTM_struct.mat)")
    p.add_argument("--out", type=Path, required=True, help="output .onnx file")
    p.add_argument("--no-whiten", action="store_true", help="skip the PCA-whitening layer")


def _user_error(exc: Exception):
    """An unreadable or malformed input named on the command line: exit code 2."""
    from cloudvision_vps.errors import UsageError

    return UsageError(str(exc))


def cmd_build(args: argparse.Namespace) -> int:
    import time

    from .build import build_all
    from cloudvision_vps.server.engine.registry import read_model_info

    if args.only_real and args.real_tum is None:
        raise _user_error(ValueError("--only-real needs --real-tum DIR"))
    if args.real_tum is not None and not args.real_tum.is_dir():
        raise _user_error(ValueError(f"--real-tum {args.real_tum}: not a folder"))
    start = time.perf_counter()
    try:
        paths = build_all(args.out, seed=args.seed, train=args.train,
                          only_trained=args.only_trained, real_tum=args.real_tum,
                          only_real=args.only_real)
    except (OSError, ValueError) as exc:
        if args.real_tum is None:
            raise
        raise _user_error(exc) from exc
    if args.json:
        print(json.dumps([{"path": str(p), "bytes": p.stat().st_size,
                           "kind": read_model_info(p).get("kind")} for p in paths], indent=2))
        return 0
    for path in paths:
        info = read_model_info(path)
        print(f"{path}  {path.stat().st_size / 1e6:.2f} MB  kind={info.get('kind')}")
    print(f"built {len(paths)} models in {time.perf_counter() - start:.1f} s")
    return 0


def cmd_feature_metrics(args: argparse.Namespace) -> int:
    from .featmetrics import MetricsConfig, feature_metrics, held_out_pairs, rgbd_pairs
    from cloudvision_vps.server.engine.registry import MODELS, get_model_path

    specs = args.model or [n for n in MODELS["dense_features"] if n != "default"]  # default = cnn
    try:
        paths = [Path(s) if s.endswith(".onnx") else get_model_path("dense_features", s)
                 for s in specs]
        conf = MetricsConfig(num_pairs=args.pairs, seed=args.seed)
        if args.world is not None:
            pairs = held_out_pairs(args.world, conf)
        elif args.tum is not None:
            from .realpairs import held_out_real_pairs

            pairs = held_out_real_pairs(args.tum, num_pairs=args.pairs, seed=args.seed)
        else:
            pairs = rgbd_pairs(args.sevenscenes, num_pairs=args.pairs)
    except (OSError, ValueError, LookupError) as exc:
        raise _user_error(exc) from exc
    results = []
    table = not args.json
    if table:
        print("| model | stride | NN acc 9x9 | basin px | support r²<0.5 | NN acc photometric | "
              "basin px photometric |")
        print("|---|---:|---:|---:|---:|---:|---:|")
    for spec, path in zip(specs, paths):
        res = feature_metrics(path, pairs, conf)
        res["name"] = spec
        results.append(res)
        for lv in res["levels"] if table else ():
            c, p = lv["clean"], lv["photometric"]
            print(f"| {spec} | {lv['stride']} | {c['nn_acc']:.3f} | {c['basin_px']:.1f} | "
                  f"{c['support']:.3f} | {p['nn_acc']:.3f} | {p['basin_px']:.1f} |")
    for res in results if table else ():
        rt = res["runtime_ms"]
        print(f"{res['name']}: {rt[1]:.0f} ms (1 thread), {rt[2]:.0f} ms (2 threads) at 640x480")
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    if args.json:
        print(json.dumps(results, indent=1, default=str))
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from cloudvision_vps.server.engine.registry import list_models, read_model_info

    if args.json:
        rows = [{**row, "path": str(row["path"]),
                 "info": read_model_info(row["path"]) if row["exists"] else None}
                for row in list_models()]
        print(json.dumps(rows, indent=2, default=str))
        return 0
    for row in list_models():
        meta = ""
        if row["exists"]:
            info = read_model_info(row["path"])
            meta = json.dumps({k: v for k, v in info.items() if k != "config"})
        status = "" if row["exists"] else "  (missing: run `cloudvision models build`)"
        print(f"{row['kind']:18s} {row['name']:10s} {row['path']}{status}")
        if meta:
            print(f"    {meta}")
    return 0


def cmd_convert_pixloc(args: argparse.Namespace) -> int:
    from .pixloc import convert_pixloc

    try:
        path = convert_pixloc(args.checkpoint, args.out)
    except (OSError, ValueError, KeyError) as exc:
        raise _user_error(exc) from exc
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


def cmd_convert_netvlad(args: argparse.Namespace) -> int:
    from .netvlad_mat import convert_netvlad

    try:
        path = convert_netvlad(args.mat, args.out, whiten=not args.no_whiten)
    except (OSError, ValueError, KeyError) as exc:
        raise _user_error(exc) from exc
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0
