"""Safe extraction of FMU archives: an FMU is a zip from someone else.

Every entry is checked before anything is written: no absolute paths, no drive letters,
no backslashes, no '..' that leaves the folder, no symbolic links, and a cap on the
total uncompressed size (zip bombs).
"""
from __future__ import annotations

import os
import re
import shutil
import stat
import tempfile
import zipfile
import zlib
from pathlib import Path, PurePosixPath

MAX_TOTAL_BYTES = 2 * 1024 ** 3
# the largest modelDescription.xml read: one of 10^6 variables (about 150 MB) took validate 67 s and 3.7 GB; the
# bundled stages' are under 30 kB, a vendor stage's a few MB at most
MAX_DESCRIPTION_BYTES = 32 * 1024 ** 2


class UnsafeArchive(ValueError):
    pass


def check_archive(path: str | Path, max_total: int = MAX_TOTAL_BYTES) -> list[str]:
    """Raise UnsafeArchive naming the first bad entry; return the entry names."""
    path = Path(path)
    if not path.is_file() or path.stat().st_size > max_total:
        raise UnsafeArchive(f"{path}: not a regular file of at most {max_total} bytes")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise UnsafeArchive(f"{path}: not a readable zip archive ({e})") from None
    with zf:
        total = 0
        names = []
        for info in zf.infolist():
            name = info.filename
            p = PurePosixPath(name)
            if "\\" in name or ":" in name or p.is_absolute() or name.startswith("/"):
                raise UnsafeArchive(f"{path}: entry {name!r} has an absolute path or a drive letter")
            if ".." in p.parts:
                raise UnsafeArchive(f"{path}: entry {name!r} would be written outside the extraction folder")
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise UnsafeArchive(f"{path}: entry {name!r} is a symbolic link")
            if name == "modelDescription.xml" and info.file_size > MAX_DESCRIPTION_BYTES:
                raise UnsafeArchive(f"{path}: modelDescription.xml is {info.file_size} bytes, more than the "
                                    f"{MAX_DESCRIPTION_BYTES} reflearn reads")
            total += info.file_size
            if total > max_total:
                raise UnsafeArchive(f"{path}: uncompressed size exceeds {max_total} bytes")
            names.append(name)
    return names


# The temporary folders this package makes, each named PREFIX<pid of its maker>_<random>: an FMU extracted in this
# process, a plant's child process's, a learner FMU's private copy
TEMP_PREFIXES = ("reflearn_fmu_", "reflearn_child_", "reflearn_learner_")


def owned_tempdir(prefix: str) -> Path:
    """A fresh temporary folder PREFIX<this pid>_*, the stale ones of processes that no longer run removed first."""
    sweep_stale()
    return Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}_"))


def sweep_stale() -> None:
    """Remove the temporary folders (TEMP_PREFIXES) of processes that no longer run (a SIGKILLed master's)."""
    for prefix in TEMP_PREFIXES:
        for d in Path(tempfile.gettempdir()).glob(f"{prefix}*_*"):
            m = re.fullmatch(rf"{prefix}(\d+)_.*", d.name)
            if m and d.is_dir() and not Path(f"/proc/{m.group(1)}").exists():
                shutil.rmtree(d, ignore_errors=True)


def safe_extract(path: str | Path, target: str | Path | None = None) -> Path:
    """Extract an FMU after check_archive(); returns the folder."""
    check_archive(path)
    target = Path(target) if target else owned_tempdir("reflearn_fmu_")
    root = target.resolve()
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            dest = (root / info.filename).resolve()
            if root not in dest.parents and dest != root:
                raise UnsafeArchive(f"{path}: entry {info.filename!r} resolves outside the extraction folder")
        try:
            zf.extractall(root)
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as e:    # a bad CRC, a size above the declared
            shutil.rmtree(root, ignore_errors=True)                          # one, a full disk: nothing is left
            raise UnsafeArchive(f"{path}: cannot be extracted ({e})") from None
    return root
