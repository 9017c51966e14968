"""A results folder's identity (``OUT/eval.json``) and taking episodes from other folders.

An evaluation folder says what it evaluates (task, missions, camera size, methods); a
rerun with other settings is refused, naming what differs, so a resumed table never
mixes two experiments. Some identity entries are maps that may grow (methods, and a
reach eval's missions per task): a key added is fine, a key that changes meaning is not.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

#: Identity entries that are maps a rerun may add keys to.
GROWING = ("methods", "missions")


def read_identity(folder: Path, what: str) -> dict[str, Any]:
    try:
        ident = json.loads((folder / "eval.json").read_text(encoding="utf-8"))["identity"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{what} {folder}: not a results folder ({e})") from e
    if not isinstance(ident, dict):
        raise ValueError(f"{what} {folder}: not a results folder (identity is not a mapping)")
    return ident


def _grows_from(theirs: dict[str, Any], mine: dict[str, Any], key: str) -> bool:
    old, new = theirs.get(key, {}), mine.get(key, {})
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return False
    return all(old.get(k, v) == v for k, v in new.items())


def check_folder(out: Path, mine: dict[str, Any]) -> None:
    """Refuse ``out`` if it holds another evaluation; write (or merge) its eval.json."""
    path = out / "eval.json"
    if path.exists():
        try:
            theirs = json.loads(path.read_text(encoding="utf-8"))["identity"]
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: unreadable ({e}); use a new --out folder") from e
        diffs = [k for k in mine if theirs.get(k) != mine[k]]
        diffs = [k for k in diffs if not (k in GROWING and _grows_from(theirs, mine, k))]
        if diffs:
            raise ValueError(
                f"{out} holds an evaluation with other settings ({', '.join(diffs)} "
                "differ); use a new --out folder or the same arguments"
            )
        mine = {
            **mine,
            **{k: {**theirs.get(k, {}), **mine[k]} for k in GROWING if k in mine},
        }
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"identity": mine}, indent=1) + "\n", encoding="utf-8")


def reuse_finished(
    folders: Sequence[Path],
    mine: dict[str, Any],
    same: Sequence[str],
    pairs: Callable[[Path, dict[str, Any]], Iterable[tuple[Path, Path]]],
    finished: Callable[[Path], bool],
) -> int:
    """Copy finished episode records from other results folders; returns how many.

    ``same``: identity entries that must match (else the folder is refused);
    ``pairs(folder, its identity)``: the (source, destination) record files that apply;
    ``finished(path)``: whether a record file holds a finished episode."""
    copied = 0
    for folder in folders:
        theirs = read_identity(folder, "--reuse")
        if any(theirs.get(k) != mine.get(k) for k in same):
            raise ValueError(
                f"--reuse {folder}: another mission or size; its episodes do not apply"
            )
        for src, dst in pairs(folder, theirs):
            if not finished(dst) and finished(src):
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dst)
                copied += 1
    return copied
