"""Train the block detector and export it as ONNX.

YOLOv8n from its yaml (no pretrained weights: nothing is downloaded) is trained with ultralytics on
a dataset from `llmdrone vision dataset`, on the CPU unless --device says otherwise, then exported
to ONNX (opset 17, a fixed square input of --imgsz, no onnxslim) and written to --out. Ultralytics
is kept off the network: YOLO_OFFLINE, no auto-install of missing packages, its settings (so no
API key for its Platform callbacks) and the font its dataset check would download in a folder of
this run, sync and every logger integration off, no plots, no AMP check. Needs the train extra:
pip install -e '.[train]'.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import sys
import time
from pathlib import Path

TRAIN_MODULES = ("torch", "torchvision", "ultralytics", "onnx")
OPSET = 17
INSTALL_HINT = "pip install -e '.[train]'"
DEFAULT_IMGSZ = 320


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", type=Path, required=True, help="a dataset folder (with data.yaml) or its data.yaml"
    )
    parser.add_argument("--epochs", type=int, default=30, help="epochs (default 30)")
    parser.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="train for this long instead (ultralytics fits its schedule to it); overrides --epochs",
    )
    parser.add_argument(
        "--imgsz", type=int, default=DEFAULT_IMGSZ, help=f"input side in pixels (default {DEFAULT_IMGSZ})"
    )
    parser.add_argument("--batch", type=int, default=16, help="batch size (default 16)")
    parser.add_argument(
        "--out", type=Path, default=Path("blocks.onnx"), help="where the ONNX goes (default blocks.onnx)"
    )
    parser.add_argument(
        "--runs",
        type=Path,
        default=None,
        help="ultralytics' run folder, weights and logs (default: runs/ beside the dataset)",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--workers", type=int, default=0, help="data loader processes (default 0)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def missing_modules() -> list[str]:
    return [m for m in TRAIN_MODULES if importlib.util.find_spec(m) is None]


def offline_ultralytics(config_dir: Path) -> None:
    """Keep ultralytics off the network: call before it is first imported."""
    config_dir.mkdir(parents=True, exist_ok=True)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "False"
    os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    os.environ.setdefault("YOLO_VERBOSE", "True")
    # Its Platform callbacks stream a run to Ultralytics' servers whenever an API key is found.
    os.environ.pop("ULTRALYTICS_API_KEY", None)
    # Its dataset check wants Arial.ttf for plots and downloads it when missing: any font will do.
    font = config_dir / "Arial.ttf"
    if not font.exists():
        import matplotlib

        dejavu = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        if dejavu.exists():
            shutil.copyfile(dejavu, font)


def main(args: argparse.Namespace) -> int:
    data: Path = args.data / "data.yaml" if args.data.is_dir() else args.data
    if not data.is_file():
        print(
            f"vision train: no dataset at {args.data} (make one with `llmdrone vision dataset`)",
            file=sys.stderr,
        )
        return 2
    if args.imgsz % 32:
        print(f"vision train: --imgsz must be a multiple of 32, not {args.imgsz}", file=sys.stderr)
        return 2
    missing = missing_modules()
    if missing:
        print(
            f"vision train: needs {', '.join(missing)}, from the train extra: {INSTALL_HINT} "
            "(torch comes from the package registry; see actors/vision/models/README.md)",
            file=sys.stderr,
        )
        return 2
    runs: Path = (args.runs or data.parent / "runs").resolve()
    offline_ultralytics(runs / "ultralytics-config")

    import torch

    torch.set_num_threads(args.threads)
    from ultralytics import YOLO, settings

    settings.update(
        {
            "sync": False,
            "clearml": False,
            "comet": False,
            "dvc": False,
            "mlflow": False,
            "raytune": False,
            "tensorboard": False,
            "wandb": False,
            "vscode_msg": False,
            "openvino_msg": False,
        }
    )
    started = time.perf_counter()
    model = YOLO("yolov8n.yaml")
    extra = {"time": args.minutes / 60} if args.minutes else {}
    model.train(
        data=str(data.resolve()),
        epochs=args.epochs,
        imgsz=args.imgsz,
        batch=args.batch,
        device=args.device,
        workers=args.workers,
        project=str(runs),
        name="train",
        exist_ok=True,
        pretrained=False,
        amp=False,
        plots=False,
        seed=args.seed,
        deterministic=False,
        # A short run (a few epochs on a CPU) spends little of itself warming up.
        warmup_epochs=0.5 if args.minutes else min(3.0, max(0.5, args.epochs / 10)),
        close_mosaic=1 if args.minutes else max(1, args.epochs // 6),
        mosaic=1.0,
        scale=0.3,
        degrees=5.0,
        flipud=0.5,
        fliplr=0.5,
        verbose=True,
        **extra,
    )
    trained_s = time.perf_counter() - started
    trainer = model.trainer
    assert trainer is not None
    best = Path(trainer.best) if Path(trainer.best).exists() else Path(trainer.last)
    metrics = {k: round(float(v), 4) for k, v in (trainer.metrics or {}).items()}
    exported = YOLO(str(best)).export(
        format="onnx", imgsz=args.imgsz, opset=OPSET, simplify=False, dynamic=False, device="cpu"
    )
    out: Path = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(exported, out)
    summary = {
        "onnx": str(out),
        "bytes": out.stat().st_size,
        "weights": str(best),
        "epochs": trainer.epoch + 1,
        "imgsz": args.imgsz,
        "train_s": round(trained_s, 1),
        "val": metrics,
    }
    print(
        f"vision train: wrote {out} ({out.stat().st_size / 1e6:.1f} MB) after {trained_s:.0f} s of training"
    )
    print(json.dumps(summary))
    return 0
