"""Outputs appear complete or not at all, with ordinary permissions; bad output paths fail before work."""

from __future__ import annotations

import os
import stat

import pytest

from panovine.outputs import OutputError, check_output, staged


def test_a_staged_file_appears_only_when_complete(tmp_path):
    out = tmp_path / "report.json"
    with staged(out) as partial:
        partial.write_text("{}")
        assert not out.exists() and partial.parent == tmp_path and partial.name.startswith(".report.json.partial-")
    assert out.read_text() == "{}"
    assert list(tmp_path.iterdir()) == [out]
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~_umask()


def test_a_failed_or_interrupted_write_leaves_nothing_and_keeps_the_old_output(tmp_path):
    out = tmp_path / "video.mp4"
    out.write_text("old")
    for error in (RuntimeError("disk full"), KeyboardInterrupt()):
        with pytest.raises(type(error)):
            with staged(out) as partial:
                partial.write_text("half")
                raise error
        assert out.read_text() == "old"
        assert list(tmp_path.iterdir()) == [out]


def test_a_staged_directory_replaces_the_old_one_whole(tmp_path):
    out = tmp_path / "store.zarr"
    (out / "sub").mkdir(parents=True)
    (out / "sub" / "old").write_text("1")
    with staged(out, directory=True) as partial:
        (partial / "new").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store.zarr"]
    with pytest.raises(ValueError):
        with staged(out, directory=True) as partial:
            (partial / "newer").write_text("3")
            raise ValueError
    assert sorted(p.name for p in out.iterdir()) == ["new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store.zarr"]


def test_check_output_names_the_path_and_the_problem(tmp_path):
    assert check_output(tmp_path / "a.png", suffixes=(".png",)) == tmp_path / "a.png"
    with pytest.raises(OutputError, match=r"a\.txt: expected a \.png file name"):
        check_output(tmp_path / "a.txt", suffixes=(".png",))
    with pytest.raises(OutputError, match="folder .*missing.* does not exist"):
        check_output(tmp_path / "missing" / "a.png")
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(OutputError, match="is a directory; expected a file"):
        check_output(tmp_path / "dir.png")
    (tmp_path / "taken.json").write_text("x")
    with pytest.raises(OutputError, match="already exists"):
        check_output(tmp_path / "taken.json", overwrite=False)
    assert check_output(tmp_path / "new.zarr", directory=True)
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(OutputError, match="not writable"):
            check_output(locked / "a.json")
    with pytest.raises(OutputError, match="not writable|does not exist"):
        check_output("/proc/x.json")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
