"""``cloudvision models ...``: build the shipped defaults, list them, convert official weights."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

GROUP_HELP = "build, list and convert the ONNX models (dense features, global descriptors)"


def register(cli) -> None:
    p = cli.command("build", cmd_build, help="regenerate the shipped default models "
                    "deterministically (needs torch and onnx)", group="models",
                    group_help=GROUP_HELP)
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: the package's weights folder)")
    p.add_argument("--seed", type=int, default=0, help="seed of the image sampling and k-means")

    cli.command("list", cmd_list, help="list the registered models and their metadata",
                group="models", group_help=GROUP_HELP)

    p = cli.command("convert-pixloc", cmd_convert_pixloc, group="models", group_help=GROUP_HELP,
                    help="convert a PixLoc checkpoint (checkpoint_best.tar) to a dense-features "
                         "ONNX model")
    p.add_argument("checkpoint", type=Path, help="PixLoc checkpoint_best.tar")
    p.add_argument("--out", type=Path, required=True, help="output .onnx file")

    p = cli.command("convert-netvlad", cmd_convert_netvlad, group="models",
                    group_help=GROUP_HELP,
                    help="convert hloc's NetVLAD MATLAB struct (Pitts30K_struct.mat) to a "
                         "global-descriptor ONNX model")
    p.add_argument("mat", type=Path, help="Pitts30K_struct.mat (or TokyoTM_struct.mat)")
    p.add_argument("--out", type=Path, required=True, help="output .onnx file")
    p.add_argument("--no-whiten", action="store_true", help="skip the PCA-whitening layer")


def _user_error(exc: Exception):
    from cloudvision.cli.main import CommandError

    return CommandError(str(exc))


def cmd_build(args: argparse.Namespace) -> int:
    import time

    from .build import build_all
    from .registry import read_model_info

    start = time.perf_counter()
    paths = build_all(args.out, seed=args.seed)
    for path in paths:
        info = read_model_info(path)
        print(f"{path}  {path.stat().st_size / 1e6:.2f} MB  kind={info.get('kind')}")
    print(f"built {len(paths)} models in {time.perf_counter() - start:.1f} s")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from .registry import list_models, read_model_info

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
