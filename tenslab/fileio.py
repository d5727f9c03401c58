"""Writing files so that nothing is lost on failure: one atomic write for every part of tenslab;
and one way to read a text (or TOML) file a person gave us, failing in one line that names it."""

from __future__ import annotations

import os
from pathlib import Path

FILE_MODE = 0o666  # before the umask, as open() creates a file (mkstemp's own 0600 would hide files from the lab)


def read_text(path, error=None, missing: str | None = None) -> str:
    """A UTF-8 text file; `error` (a TenslabError class) naming the path if it is a folder, not
    UTF-8, or unreadable; `missing` is the loader's own wording for a file that does not exist
    (e.g. "no such robot file"; default: the system's "cannot read" message)."""
    from .errors import TenslabError
    error = error or TenslabError
    path = Path(path)
    try:
        return path.read_bytes().decode("utf-8")  # no newline translation: text.encode() is the file
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x})") from None
    except OSError as exc:
        if missing is not None and isinstance(exc, FileNotFoundError):
            raise error(f"{path}: {missing}") from None
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None


def exists(path) -> bool:
    """Whether `path` names something on disk; False, not an OSError, for a name no file can
    have (thousands of characters: "File name too long"; a NUL byte), so the caller's own
    "no such file" message names it in one line."""
    try:
        return Path(path).exists()
    except (OSError, ValueError):
        return False


def parse_toml(text: str, source, error=None) -> dict:
    """TOML text as a dict; `error` (a TenslabError class) naming `source` if it is not TOML."""
    import tomllib

    from .errors import TenslabError
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise (error or TenslabError)(f"{source}: not valid TOML: {exc}") from None


def read_toml(path, error=None, missing: str | None = None) -> dict:
    """A TOML file a person gave us (robot, policy, sweep, calibration ...) as a dict.

    Fails as read_text does (a folder, not UTF-8, unreadable) or on bad TOML; `missing` is the
    loader's own wording for a file that does not exist (e.g. "no such robot file")."""
    return parse_toml(read_text(path, error, missing), path, error)


def write_atomic(path, data: str | bytes) -> Path:
    """Readers see the old file or the whole new one, never a part: a temporary file in the
    same folder (same file system), fsync, rename over the target, fsync the folder."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    if not isinstance(raw, bytes):
        raise TypeError(f"write_atomic writes str or bytes, not {type(data).__name__}")
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def _create_temporary(path: Path) -> tuple[int, str]:
    """A new file beside `path`, created as open() creates one: mode 0666 less the process's
    umask as it is now (the kernel applies it; the umask is never changed, not even for a
    moment, so another thread creating a file meanwhile is not left world-writable)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = str(path.parent / f".{path.name}.{os.urandom(6).hex()}.tmp")
        try:
            return os.open(tmp, flags, FILE_MODE), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{path.parent}: no free temporary name for {path.name}")


def fsync_dir(path: Path) -> None:
    """Make a rename or a new file in `path` durable (where the OS can open folders)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
