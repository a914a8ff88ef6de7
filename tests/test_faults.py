"""Bad input and faults, a row per case: the command, the fault, the exit status, the one stderr line that
says what is wrong, and that nothing the command would have written is left behind (neither the output
nor a partial of it). Every kind of issue 11: live data and the bus, stores, outputs, one-line errors
for files, devices and seeds, config files; and the same for issue 13's Rerun recordings and LeRobot
datasets. Bus monitor against a frozen and a killed firmware-sim is
in tests/test_bus_faults.py."""

from __future__ import annotations

import contextlib
import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

from host_bus_support import FakeLead, Pty
from panovine import protocol as wire
from panovine.app.cli import main
from panovine.host.config import EXAMPLE_CONFIG
from panovine.policy.config import load_config
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import train
from panovine.sim.scenes import write_scene_with_time_limit
from policy_support import TINY_MODEL, TINY_TRAINING

TINY = [*TINY_MODEL, *TINY_TRAINING, "data.val_fraction=0", "train.epochs=1"]
needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")


def flip_a_bit(path: Path, offset: int = 40) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


def robot_yaml_with(tmp: Path, name: str, edit: Callable[[str], str]) -> Path:
    path = tmp / name
    path.write_text(edit(EXAMPLE_CONFIG.read_text()))
    return path


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict:
    """What the rows refer to as {name}: stores, checkpoints and configs, good and damaged."""
    root = tmp_path_factory.mktemp("faults")
    store = write_synthetic_store(root / "demo.zarr", episodes=2, frames=24, image_size=(16, 16))
    damaged = root / "damaged.zarr"
    shutil.copytree(store, damaged)
    flip_a_bit(damaged / "data" / "camera_03" / "c" / "30")  # episode 1 (rows 24..47), inside the JPEG
    missing = root / "missing.zarr"
    shutil.copytree(store, missing)
    (missing / "data" / "camera_05" / "c" / "3").unlink()  # episode 0
    ckpt = train(load_config("sim-small", [*TINY, f"data.store={store}"]), root / "run", progress=False).checkpoint

    def checkpoint_copy(name: str, edit: Callable[[Path], None]) -> str:
        copy = root / name
        shutil.copytree(ckpt, copy)
        edit(copy)
        return str(copy)

    def truncate(path: Path) -> None:
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])

    def other_shape(path: Path) -> None:
        info = json.loads((path / "config.json").read_text())
        info["config"]["model"]["emb_dim"] = 64
        (path / "config.json").write_text(json.dumps(info))

    env = {
        "tmp": str(root),
        "store": str(store),
        "damaged": str(damaged),
        "missing": str(missing),
        "ckpt": str(ckpt),
        "truncated": checkpoint_copy("truncated", lambda p: (truncate(p / "ema.safetensors"), truncate(p / "model.safetensors"))),
        "foreign": checkpoint_copy("foreign", lambda p: (p / "ema.safetensors").write_bytes(b"GIF89a" + bytes(200))),
        "other_shape": checkpoint_copy("other_shape", other_shape),
        "no_ema": checkpoint_copy("no_ema", lambda p: (p / "ema.safetensors").unlink()),
        "short_course": str(write_scene_with_time_limit("course", 2, root)),
        "latin1": str(robot_yaml_with(root, "latin1.yaml", lambda t: t.replace("name: example-vine", "name: vigne-été"))),
        "dup_joint": str(robot_yaml_with(root, "dup_joint.yaml", lambda t: t.replace("name: pair2_distal, ", "name: pair1_distal,"))),
        "dup_key": str(robot_yaml_with(root, "dup_key.yaml", lambda t: t.replace("  motor_id: 1\n", "  motor_id: 1\n  motor_id: 2\n"))),
    }
    Path(env["latin1"]).write_bytes(Path(env["latin1"]).read_text().encode("latin-1"))
    env.update(lerobot_datasets(store, root))
    (root / "a_folder").mkdir()
    (root / "old.pvcap").write_bytes(b"an earlier capture")
    return env


def lerobot_datasets(store: Path, root: Path) -> dict:
    """A LeRobot export of `store` (mjpeg: its JPEGs as they are), and copies damaged or made foreign."""
    from panovine.lerobot_format import export_lerobot

    dataset = export_lerobot(store, root / "dataset", codec="mjpeg", progress=False).out
    bad_parquet = root / "bad_parquet"
    shutil.copytree(dataset, bad_parquet)
    data_file = bad_parquet / "data" / "chunk-000" / "file-000.parquet"
    data_file.write_bytes(data_file.read_bytes()[:300])
    other_size = root / "other_size"  # recorded elsewhere (no meta/panovine.json), its frames not the size it says
    shutil.copytree(dataset, other_size)
    (other_size / "meta" / "panovine.json").unlink()
    info = json.loads((other_size / "meta" / "info.json").read_text())
    for feature in info["features"].values():
        if feature["dtype"] == "video":
            feature["shape"] = [32, 32, 3]
    (other_size / "meta" / "info.json").write_text(json.dumps(info))
    return {"dataset": str(dataset), "bad_parquet": str(bad_parquet), "other_size": str(other_size)}


@contextlib.contextmanager
def silent_port(env: dict):
    """A port that opens and never answers: a dead link."""
    pty = Pty(Path(env["tmp"]) / "dead-lead")
    try:
        yield
    finally:
        pty.close()


@contextlib.contextmanager
def lead_with_node_2_past_its_limit(env: dict):
    """A lead whose node 2 motor 0 reads 60000 ticks: past the example joint's limit (and its table)."""
    from test_bus_cli import six_nodes

    nodes = [wire.NodeSnapshot(present=True, encoder_ticks=[60000 if a == 2 else 0, 0]) for a in range(1, 7)]
    pty = Pty(Path(env["tmp"]) / "lead")
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=200, nodes=nodes):
        yield
    pty.close()


@contextlib.contextmanager
def link_served(env: dict):
    """A live firmware simulation on {tmp}/served (in this process: its pty link holds the path)."""
    from panovine.firmware.native import SimBus
    from panovine.firmware.pty_link import PtyLink

    with SimBus(nodes=1) as sim, PtyLink(sim, Path(env["tmp"]) / "served"):
        yield


@dataclass(frozen=True)
class Case:
    id: str
    argv: str  # the command line after `panovine`, {name}s from `env`
    fault: str
    code: int
    stderr: str  # a regex one stderr line must match
    absent: tuple[str, ...] = ()  # what must not exist afterwards ({name}s from `env`)
    context: Callable | None = None  # set up the fault around the command
    lines: int | None = None  # exactly this many stderr lines (default: the matching line is the last)
    marks: tuple = ()


CASES = [
    # --- live data and the bus ------------------------------------------------------------------------
    Case("capture-dead-link", "bus capture --port {tmp}/dead-lead {tmp}/dead.pvcap --timeout 0.3",
         "the port opens but nothing ever answers", 1, r"nothing received from .*dead-lead within 0\.3 s of HELLO",
         absent=("{tmp}/dead.pvcap",), context=silent_port),
    Case("capture-overwrite", "bus capture --port {tmp}/dead-lead {tmp}/old.pvcap --timeout 0.3",
         "the capture file exists (no --force)", 2, r"FILE .*old\.pvcap: already exists", context=silent_port),
    Case("firmware-sim-link-taken", "firmware-sim --link {tmp}/served --duration 1",
         "another live simulation serves that --link", 1, r"--link .*served is served by another running firmware simulation",
         context=link_served, marks=(needs_cmake,)),
    Case("firmware-sim-link-folder", "firmware-sim --link {tmp}/no/such/folder/lead", "--link in a missing folder",
         2, r"--link .*/no/such/folder/lead: the folder .*/no/such/folder does not exist"),
    Case("jog-target-past-table", "bus jog --port {tmp}/unused --node 2 --motor 0 --to 293724",
         "a target beyond the joint's limits and table", 2,
         r"--to 293724: outside joint pair1_distal's limits \(-47038\.\.47038 ticks .* table spans -49888\.\.49888\)"),
    Case("jog-pulse-at-limit", "bus jog --port {tmp}/lead --node 2 --motor 0 --duty 0.3 --ms 100",
         "a pulse that would drive further past the limit", 1,
         r"node 2 motor 0 is at 60000 ticks, at or past the end of joint pair1_distal's limits",
         context=lead_with_node_2_past_its_limit),
    Case("jog-bad-node", "bus jog --node 7 --motor 0 --duty 0.1 --ms 10", "a node address that does not exist", 2,
         r"^panovine bus jog: error: argument --node: invalid choice: 7 \(choose from 1, 2, 3, 4, 5, 6\)", lines=1),
    Case("jog-neither-mode", "bus jog --port {tmp}/unused --node 2 --motor 0", "neither a pulse nor a target", 2,
         r"give --duty and --ms \(one PWM pulse\) or --to TICKS"),
    # --- stores ----------------------------------------------------------------------------------------
    Case("check-damaged", "data check {damaged}", "a flipped bit in a stored JPEG", 1,
         r"damaged\.zarr: DAMAGED .*: episode 1 \(synthetic seed 1\)"),
    Case("info-damaged", "data info {missing}", "a frame file is gone (info checks the structure)", 1,
         r"missing\.zarr: DAMAGED .*: episode 0 \(synthetic seed 0\)"),
    Case("video-damaged", "data video {damaged} --episode 1 --out {tmp}/ep1.mp4", "the episode has a damaged frame",
         1, r"DAMAGED .*episode 1", absent=("{tmp}/ep1.mp4",)),
    Case("merge-damaged-input", "data merge {tmp}/merged.zarr {store} {damaged}", "an input is damaged", 1,
         r"damaged\.zarr: DAMAGED", absent=("{tmp}/merged.zarr", "{tmp}/.merged.zarr.merging")),
    Case("train-damaged", "train --data {damaged} --out {tmp}/run-damaged --set train.epochs=1", "training data damaged",
         1, r"damaged\.zarr: DAMAGED .*episode 1", absent=("{tmp}/run-damaged",)),
    Case("check-not-a-store", "data check {tmp}/a_folder", "a folder that is no store", 1,
         r"a_folder is not a PanoVine episode store \(no zarr\.json\)"),
    # --- outputs, checked before the work ---------------------------------------------------------------
    Case("eval-out-proc", "eval {ckpt} --task {short_course} --seeds 0 --out /proc/x.json",
         "an unwritable report path", 2, r"--out /proc/x\.json: the folder /proc is not writable"),
    Case("eval-video-file", "eval {ckpt} --task {short_course} --seeds 0 --video {tmp}/old.pvcap",
         "--video names a file", 2, r"--video .*old\.pvcap: is a file; expected a directory"),
    Case("train-out-proc", "train --data {store} --out /proc/run", "an unwritable run directory", 2,
         r"--out /proc/run: the folder /proc is not writable"),
    Case("sim-view-folder", "sim view --out {tmp}/a_folder", "--out is a folder", 2,
         r"--out .*a_folder: expected a \.png or \.jpg or \.jpeg file name"),
    Case("sim-view-txt", "sim view --out {tmp}/views.txt", "--out is not an image name", 2,
         r"--out .*views\.txt: expected a \.png", absent=("{tmp}/views.txt",)),
    Case("video-out-missing-folder", "data video {store} --out {tmp}/nowhere/ep.mp4", "--out in a missing folder", 2,
         r"--out .*ep\.mp4: the folder .*nowhere does not exist", absent=("{tmp}/nowhere",)),
    Case("protocol-docs-proc", "protocol docs --out /proc/protocol.md", "an unwritable docs path", 2,
         r"--out /proc/protocol\.md: the folder /proc is not writable"),
    # --- the Rerun view and LeRobot datasets --------------------------------------------------------------
    Case("rerun-save-proc", "teleop --robot sim --script expert --rerun-save /proc/run.rrd", "an unwritable recording",
         2, r"--rerun-save /proc/run\.rrd: the folder /proc is not writable"),
    Case("rerun-save-missing-folder", "deploy --checkpoint {ckpt} --robot sim --duration 0.2 --rerun-save {tmp}/nowhere/run.rrd",
         "a recording in a missing folder", 2, r"--rerun-save .*run\.rrd: the folder .*nowhere does not exist",
         absent=("{tmp}/nowhere",)),
    Case("rerun-save-eval-proc", "eval {ckpt} --task {short_course} --seeds 0 --rerun-save /proc/eval.rrd",
         "an unwritable recording of rollouts", 2, r"--rerun-save /proc/eval\.rrd: the folder /proc is not writable"),
    Case("rerun-save-train-missing-folder", "train --data {store} --out {tmp}/run-rrd --rerun-save {tmp}/nowhere/curves.rrd",
         "training curves into a missing folder", 2, r"--rerun-save .*curves\.rrd: the folder .*nowhere does not exist",
         absent=("{tmp}/run-rrd", "{tmp}/nowhere")),
    Case("rerun-save-not-rrd", "sim collect --episodes 1 --out {tmp}/x.zarr --rerun-save {tmp}/run.txt",
         "a recording name that is no .rrd", 2, r"--rerun-save .*run\.txt: expected a \.rrd file name",
         absent=("{tmp}/x.zarr", "{tmp}/run.txt")),
    Case("rerun-with-workers", "sim collect --episodes 2 --workers 2 --out {tmp}/x.zarr --rerun-save {tmp}/run.rrd",
         "one view of parallel workers", 2, r"--rerun and --rerun-save show one episode after another: use --workers 1",
         absent=("{tmp}/x.zarr", "{tmp}/run.rrd")),
    Case("view-damaged", "data view {damaged} --episode 1 --rerun-save {tmp}/damaged.rrd", "the episode has a damaged frame",
         1, r"damaged\.zarr: DAMAGED .*episode 1", absent=("{tmp}/damaged.rrd",)),
    Case("view-episode-out-of-range", "data view {store} --episode 5 --rerun-save {tmp}/view.rrd", "no such episode", 2,
         r"--episode 5 out of range: the store has episodes 0-1", absent=("{tmp}/view.rrd",)),
    Case("view-negative-episode", "data view {store} --episode -1", "a negative episode index", 2,
         r"argument --episode: must be at least 0, got -1", lines=1),
    Case("view-not-a-store", "data view {tmp}/a_folder --rerun-save {tmp}/view.rrd", "a folder that is no store", 1,
         r"a_folder is not a PanoVine episode store", absent=("{tmp}/view.rrd",)),
    Case("export-damaged", "data export {damaged} {tmp}/exported", "a flipped bit in the store to export", 1,
         r"damaged\.zarr: DAMAGED .*episode 1", absent=("{tmp}/exported",)),
    Case("export-out-exists", "data export {store} {tmp}/a_folder", "the dataset folder exists", 2,
         r"OUT .*a_folder: already exists"),
    Case("export-out-proc", "data export {store} /proc/dataset", "an unwritable dataset folder", 2,
         r"OUT /proc/dataset: the folder /proc is not writable"),
    Case("import-not-a-dataset", "data import {tmp}/a_folder {tmp}/imported.zarr", "a folder that is no dataset", 1,
         r"a_folder: not a LeRobot dataset \(no meta/info\.json\)", absent=("{tmp}/imported.zarr",)),
    Case("import-damaged-parquet", "data import {bad_parquet} {tmp}/imported.zarr", "a data parquet cut short", 1,
         r"bad_parquet: a file of the dataset is damaged \(Could not open Parquet", absent=("{tmp}/imported.zarr",)),
    Case("import-frames-other-size", "data import {other_size} {tmp}/imported.zarr", "frames not the size info.json says",
         1, r"other_size: the frame of observation\.images\.cam00 at 0\.000 s is 16x16, expected 32x32",
         absent=("{tmp}/imported.zarr",)),
    Case("import-out-exists", "data import {dataset} {store}", "the store to create exists", 2,
         r"OUT .*demo\.zarr: already exists"),
    # --- one line: files, devices, seeds -----------------------------------------------------------------
    Case("truncated-safetensors", "eval {truncated} --task {short_course} --seeds 0", "weights cut in half", 1,
         r"truncated/ema\.safetensors: not a readable safetensors file"),
    Case("foreign-safetensors", "deploy --checkpoint {foreign} --robot sim --duration 0.2", "a GIF named .safetensors",
         1, r"foreign/ema\.safetensors: not a readable safetensors file"),
    Case("checkpoint-other-shape", "eval {other_shape} --task {short_course} --seeds 0", "config.json of another model",
         1, r"other_shape/ema\.safetensors: its weights do not fit the model that config\.json describes: \d+ of "
            r"another shape \(first .*: \[19, 32\] in the file, \[19, 64\] in the model\)"),
    Case("not-a-checkpoint", "eval {tmp}/a_folder --task course --seeds 0", "a folder that is no checkpoint", 1,
         r"a_folder: not a checkpoint directory \(no config\.json\)"),
    Case("no-ema", "deploy --checkpoint {no_ema} --robot sim --task {short_course} --duration 0.2 --json",
         "no ema.safetensors: said, not silent", 0,
         r"^note: .*no_ema has no ema\.safetensors: using the raw trained weights \(model\.safetensors\)"),
    Case("train-cuda-missing", "train --data {store} --out {tmp}/run-cuda --device cuda:99", "a GPU this machine lacks",
         2, r"--device cuda:99: ", absent=("{tmp}/run-cuda",)),
    Case("eval-cuda-missing", "eval {ckpt} --task course --seeds 0 --device cuda:99", "a GPU this machine lacks", 2,
         r"--device cuda:99: "),
    Case("deploy-bad-device", "deploy --checkpoint {ckpt} --robot sim --device gpu", "not a device at all", 2,
         r"--device gpu: not a torch device"),
    Case("config-not-utf8", "teleop --robot sim --script expert --config {latin1}", "a Latin-1 config file", 1,
         r"latin1\.yaml:\d+: not UTF-8 text \(byte 0xE9 at offset \d+\): save it as UTF-8"),
    *[Case(f"negative-seed-{name}", argv, "a negative seed", 2, rf"argument {flag}: must be at least 0, got -1", lines=1)
      for name, argv, flag in [
          ("sim", "sim view --seed -1", "--seed"),
          ("collect", "sim collect --out {tmp}/x.zarr --seed-start -1", "--seed-start"),
          ("train", "train --out {tmp}/x --seed -1", "--seed"),
          ("eval", "eval {ckpt} --task course --seed -1", "--seed"),
          ("deploy", "deploy --checkpoint {ckpt} --robot sim --policy-seed -1", "--policy-seed"),
          ("teleop", "teleop --robot sim --script expert --seed -1", "--seed"),
          ("firmware-sim", "firmware-sim --link {tmp}/x --seed -1", "--seed"),
      ]],
    Case("negative-seed-eval-seeds", "eval {ckpt} --task course --seeds -3", "a negative seed in a list", 2,
         r"--seeds '-3': expected seeds \(whole numbers from 0\)"),
    Case("negative-seed-set", "train --data {store} --out {tmp}/run-seed --set train.seed=-1", "a negative seed in --set",
         1, r"seed: must be a whole number in 0\.\.2\^32-1", absent=("{tmp}/run-seed",)),
    Case("threads-zero", "eval {ckpt} --task course --threads 0", "zero threads", 2,
         r"argument --threads: must be at least 1, got 0", lines=1),
    # --- config files ------------------------------------------------------------------------------------
    Case("config-check-dup-joint", "config check {dup_joint}", "two joints of one name", 1,
         r"dup_joint\.yaml:\d+: joints\[3\]\.name: 'pair1_distal' is already the name of joints\[1\]"),
    Case("config-check-dup-key", "config check {dup_key}", "a key written twice", 1,
         r"dup_key\.yaml: 1 problem \(read as a robot file\)"),
    Case("config-dup-joint-on-load", "bus monitor --port {tmp}/unused --config {dup_joint}",
         "the same check when a command loads it", 1,
         r"dup_joint\.yaml:\d+: joints\[3\]\.name: 'pair1_distal' is already the name of joints\[1\]"),
    Case("config-dup-key-on-load", "deploy --checkpoint {ckpt} --robot sim --config {dup_key}",
         "the same check when a command loads it", 1, r"dup_key\.yaml:\d+: duplicate key 'motor_id' \(first at line \d+\)"),
    Case("config-check-missing", "config check {tmp}/none.yaml", "no such file", 1,
         r"none\.yaml: cannot read \(No such file or directory\)"),
]


def _fill(text: str, env: dict) -> str:
    return text.format(**env)


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id, marks=c.marks) for c in CASES])
def test_bad_input_and_faults(case: Case, env: dict, capsys):
    argv = _fill(case.argv, env).split()
    before = {p.name for p in Path(env["tmp"]).iterdir()}
    with (case.context(env) if case.context else contextlib.nullcontext()):
        try:
            code = main(argv)
        except SystemExit as exit_:  # argparse's usage errors
            code = exit_.code
    _, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    assert code == case.code, err
    if case.lines is not None:
        assert len(lines) == case.lines, err
    if case.lines != 0:
        assert any(re.search(case.stderr, line) for line in lines), err
    for path in case.absent:
        assert not Path(_fill(path, env)).exists(), f"{path} left behind"
    leftovers = {p.name for p in Path(env["tmp"]).iterdir()} - before
    assert not [name for name in leftovers if ".partial" in name or ".merging" in name], leftovers


def test_a_bug_prints_its_traceback_and_how_to_report_it(monkeypatch, capsys):
    from panovine.app import config_cli

    def broken(args):
        return 1 / 0

    monkeypatch.setattr(config_cli, "run_check", broken)
    assert main(["config", "check", "x.yaml"]) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err
    assert "this is a bug in panovine" in err.splitlines()[-1] and "Please report it" in err
