"""What a command may write over: one rule for every --out.

A command creates a new folder or file, or replaces only what reflearn made there itself: a run folder
(it holds checkpoint/run.json) of the same run name, an empty folder, or, for a file, nothing that exists.
Anything else is refused in one line naming it: another run's folder, a trial folder, a folder of other
files, a file that exists, a device, a link, a run's own records. `--force` replaces another run's folder,
a folder of other files or an existing regular file, and still never a device, a link or a trial folder
(whose recordings a replaced run would lose for good). `reflearn identify --out` follows the same rule,
its own folder being one that holds identify.json."""
from __future__ import annotations

import json
import stat
from pathlib import Path

RUN_MARK = Path("checkpoint") / "run.json"       # written first by every run (reflearn.checkpoint)
OWN_LEFTOVERS = {".lock"}                          # what a run refused or failed before RUN_MARK leaves behind
TRIAL_MARK = "trial.json"                          # written first by `reflearn trial start`
# a run folder's own records, which no export may replace (they are what every later command reads)
RUN_RECORDS = ("metrics.json", "scenario.json", "report.md", "state.json", TRIAL_MARK)


class OutputRefused(ValueError):
    """An --out that would replace something reflearn did not make (the message names it and says why)."""


def _kind(path: Path) -> str:
    """What an existing path is, for a refusal: 'a link', 'a device or other special file', ..."""
    mode = path.lstat().st_mode
    if stat.S_ISLNK(mode):
        return "a link"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISREG(mode):
        return "a file"
    return "a device or other special file"


def run_name(folder: Path) -> str | None:
    """The run name of a run folder's scenario.json (None where it cannot be read)."""
    try:
        name = json.loads((folder / "scenario.json").read_text())["run"]["name"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return name if isinstance(name, str) else None


def claim_run_folder(folder: str | Path, name: str, force: bool = False) -> None:
    """Check that a run named `name` may write `folder` (see the module's rule); OutputRefused if not."""
    folder = Path(folder)
    if not _claimable(folder):
        return
    if (folder / RUN_MARK).exists():
        other = run_name(folder)
        if other == name or force:
            return
        raise OutputRefused(f"{folder}: holds the run {other!r}, not {name!r}: give another --out, or --force to "
                            "replace it")
    _only_own_files(folder, force)


def claim_folder(folder: str | Path, mark: str, force: bool = False) -> None:
    """The same rule for another command's output folder (identify, sweep, tasks): `mark`, the file that
    command writes there, makes the folder its own."""
    folder = Path(folder)
    if _claimable(folder) and not (folder / mark).exists():
        _only_own_files(folder, force)


def _claimable(folder: Path) -> bool:
    """False where `folder` does not exist; OutputRefused where it is no folder or a trial's; True otherwise."""
    if not folder.exists() and not folder.is_symlink():
        return False
    what = _kind(folder)
    if what != "a folder":
        raise OutputRefused(f"{folder}: is {what}, not a folder: give a new or empty folder as --out")
    if (folder / TRIAL_MARK).exists():
        raise OutputRefused(f"{folder}: is a trial folder (it holds {TRIAL_MARK}): a run would replace its recorded "
                            "iterations; give another --out")
    return True


def _only_own_files(folder: Path, force: bool) -> None:
    """OutputRefused where an existing folder (_claimable) holds anything but OWN_LEFTOVERS, unless `force`."""
    entries = sorted(p.name for p in folder.iterdir() if p.name not in OWN_LEFTOVERS)
    if entries and not force:
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise OutputRefused(f"{folder}: holds files reflearn did not write ({shown}): give a new or empty folder as "
                            "--out, or --force to write into it")


def check_output_file(path: str | Path, force: bool = False) -> None:
    """Check that a command may write the file `path` (see the module's rule); OutputRefused if not."""
    path = Path(path)
    parent = path.parent
    if path.name in RUN_RECORDS and ((parent / RUN_MARK).exists() or (parent / TRIAL_MARK).exists()):
        raise OutputRefused(f"{path}: is a record of the run or trial in {parent}: give another --out")
    if not path.exists() and not path.is_symlink():
        return
    what = _kind(path)
    if what != "a file":
        raise OutputRefused(f"{path}: is {what}: give a new file as --out")
    if not force:
        raise OutputRefused(f"{path}: exists: give a new file as --out, or --force to replace it")
