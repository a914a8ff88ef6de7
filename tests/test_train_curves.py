"""`panovine train` draws its loss curves beside the checkpoint, and to Rerun with --rerun-save."""

from __future__ import annotations

import cv2
import pytest

from panovine.app.cli import main
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import CURVES
from policy_support import TINY_MODEL, TINY_TRAINING


def test_train_writes_curves_png_and_a_rerun_recording_of_each_epoch(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    store = write_synthetic_store(tmp_path / "demo.zarr", episodes=3, frames=24, image_size=(16, 16))
    run, rrd = tmp_path / "run", tmp_path / "train.rrd"
    args = ["train", "--data", str(store), "--out", str(run), "--no-progress", "--rerun-save", str(rrd)]
    for override in [*TINY_MODEL, *TINY_TRAINING, "train.warmup_steps=2", "data.val_fraction=0.34", "train.epochs=2"]:
        args += ["--set", override]
    assert main(args) == 0
    picture = cv2.imread(str(run / CURVES))
    assert picture is not None and picture.shape[1] > 500
    epochs = {}
    for chunk in RrdReader(rrd).store().stream():
        batch = chunk.to_record_batch()
        if "epoch" in batch.schema.names:
            epochs.setdefault(chunk.entity_path, []).extend(batch.column("epoch").to_pylist())
    assert sorted(epochs["/loss/training"]) == [1, 2]
    assert epochs["/loss/validation"]  # validated at least at the end
