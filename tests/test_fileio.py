"""Every loader of a file a person gives us reads it the same way (tenslab/fileio.py): a folder,
a file that is not UTF-8, bad TOML and a missing file each fail in one line naming the path."""

import hashlib

import pytest

from tenslab.calibration.files import CalibrationFileError, load_calibration
from tenslab.errors import TenslabError
from tenslab.experiments import load_experiment
from tenslab.fileio import read_toml
from tenslab.policies import load_policy
from tenslab.robots.model import load_robot_file
from tenslab.sweeps.spec import load_sweep

LOADERS = {
    "robot": load_robot_file,
    "policy": load_policy,
    "experiment": load_experiment,
    "calibration": load_calibration,
    "sweep": load_sweep,
}


@pytest.mark.parametrize("kind", LOADERS)
def test_a_folder_is_named_as_a_folder(tmp_path, kind):
    folder = tmp_path / f"{kind}.toml"
    folder.mkdir()
    with pytest.raises(TenslabError, match="is a folder, not a file") as info:
        LOADERS[kind](folder)
    assert str(folder) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("kind", LOADERS)
def test_latin1_bytes_name_the_byte(tmp_path, kind):
    path = tmp_path / f"{kind}.toml"
    path.write_bytes(b"# caf\xe9\n[x]\n")
    with pytest.raises(TenslabError, match=r"not UTF-8 text \(byte 5 is 0xe9\)") as info:
        LOADERS[kind](path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("kind", LOADERS)
def test_bad_toml_names_the_file(tmp_path, kind):
    path = tmp_path / f"{kind}.toml"
    path.write_text("[unclosed\n")
    with pytest.raises(TenslabError, match="not valid TOML") as info:
        LOADERS[kind](path)
    assert str(path) in str(info.value)


def test_missing_file_gets_the_loaders_wording(tmp_path):
    with pytest.raises(TenslabError, match="no such robot file"):
        load_robot_file(tmp_path / "nope.toml")
    with pytest.raises(CalibrationFileError, match="no such calibration file"):
        load_calibration(tmp_path / "nope.toml")
    with pytest.raises(TenslabError, match="cannot read"):
        read_toml(tmp_path / "nope.toml")


def test_crlf_file_is_read_byte_for_byte(tmp_path):
    # a calibration's sha256 is of its bytes: the text must not be newline-translated
    path = tmp_path / "x.toml"
    raw = b'[a]\r\nb = "c"\r\n'
    path.write_bytes(raw)
    assert read_toml(path) == {"a": {"b": "c"}}
    from tenslab.fileio import read_text
    assert hashlib.sha256(read_text(path).encode()).digest() == hashlib.sha256(raw).digest()


def test_importing_fileio_never_touches_the_umask():
    """Issue 22 item 15: fileio read the umask by setting it to 0 for a moment at import, a window
    in which a file another thread created would be world-writable."""
    code = """if True:
        import os, sys
        calls = []
        real = os.umask
        os.umask = lambda mask: (calls.append(mask), real(mask))[1]
        import tenslab.fileio
        print(calls)
    """
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_write_atomic_creates_files_as_open_would(tmp_path, mask, mode):
    """The file's mode is 0666 less the umask at the time of the write (the lab's group can read it)."""
    import os

    from tenslab.fileio import write_atomic
    old = os.umask(mask)
    try:
        write_atomic(tmp_path / "f.txt", "x")
        with open(tmp_path / "g.txt", "w") as f:
            f.write("x")
    finally:
        os.umask(old)
    assert (tmp_path / "f.txt").stat().st_mode & 0o777 == mode == (tmp_path / "g.txt").stat().st_mode & 0o777
    assert (tmp_path / "f.txt").read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["f.txt", "g.txt"]
