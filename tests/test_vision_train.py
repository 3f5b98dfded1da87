"""`llmdrone vision dataset` then `llmdrone vision train`, as real processes: a tiny dataset, one
short epoch at a small input, and the ONNX it writes runs in OnnxDetector. Needs the train extra."""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import time

import numpy as np
import pytest

from llmdrone.actors.vision.detector import OnnxDetector
from llmdrone.training import train

needs_train_extra = pytest.mark.skipif(
    importlib.util.find_spec("ultralytics") is None,
    reason="needs the train extra (ultralytics, torch, onnx): pip install -e '.[train]'",
)


def llmdrone(*args: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "llmdrone", *args], capture_output=True, text=True, timeout=timeout_s
    )


@pytest.mark.integration
@needs_train_extra
def test_a_tiny_dataset_trains_and_exports_a_model_that_onnx_runs(tmp_path):
    data, model = tmp_path / "data", tmp_path / "out" / "tiny.onnx"
    started = time.monotonic()
    made = llmdrone("vision", "dataset", "--out", str(data), "--images", "8", "--seed", "3", timeout_s=60)
    assert made.returncode == 0, made.stderr
    assert "wrote 9 images (7 train, 1 val, 1 test)" in made.stdout
    assert (data / "data.yaml").is_file()
    labels = sorted((data / "labels" / "train").glob("*.txt"))
    assert len(labels) == 7 and len(sorted((data / "images" / "train").glob("*.jpg"))) == 7
    rows = [line.split() for f in labels for line in f.read_text().splitlines()]
    assert rows and all(r[0] == "0" and all(0 <= float(v) <= 1 for v in r[1:]) for r in rows)

    trained = llmdrone(
        "vision", "train", "--data", str(data), "--epochs", "1", "--imgsz", "96", "--batch", "4",
        "--out", str(model), timeout_s=240,
    )  # fmt: skip
    assert trained.returncode == 0, trained.stdout[-3000:] + trained.stderr[-3000:]
    assert model.is_file() and model.stat().st_size > 1_000_000
    detector = OnnxDetector(model)
    assert detector.size == 96
    found = detector.detect(np.full((480, 560, 3), 255, np.uint8))
    assert isinstance(found, list)
    print(f"dataset and one epoch in {time.monotonic() - started:.1f} s")


@pytest.mark.integration
def test_train_without_a_dataset_says_so(tmp_path):
    result = llmdrone("vision", "train", "--data", str(tmp_path / "none"), timeout_s=60)
    assert result.returncode == 2
    assert "no dataset at" in result.stderr
    assert "Traceback" not in result.stderr


def test_train_without_the_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    (tmp_path / "data.yaml").write_text("names: {0: block}\n")
    monkeypatch.setattr(train, "missing_modules", lambda: ["torch", "ultralytics"])
    parser = argparse.ArgumentParser()
    train.add_arguments(parser)
    assert train.main(parser.parse_args(["--data", str(tmp_path)])) == 2
    err = capsys.readouterr().err
    assert "needs torch, ultralytics" in err and "pip install -e '.[train]'" in err
