"""Where the analyses read and write: the folder checks that turn a wrong `--results` into one
message, and `write_files`, which never changes a file's content without `force`."""

from pathlib import Path

from rlmpc_sumo.errors import ConfigError


def require_folder(folder: Path, what: str, needs: tuple[str, ...] = ()) -> Path:
    """`folder` (a `what`, e.g. "a `rlmpc-sumo reproduce` folder") with every path in
    `needs`; else a ConfigError naming what is missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"{folder} does not exist or is not a folder: give {what}")
    missing = [name for name in needs if not (folder / name).exists()]
    if missing:
        raise ConfigError(f"{folder} has no {', '.join(missing)}: give {what}")
    return folder


def write_files(out: Path, files: dict[str, str], force: bool = False) -> list[Path]:
    """Write `files` (path relative to `out` -> text) under `out`, creating folders. A file
    that exists with other content stops everything (nothing is written) unless `force`; a
    file that exists with the same content is left alone. Returns the paths written."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file: give a folder")
    changed = [name for name, text in files.items() if _differs(out / name, text)]
    clash = [name for name in changed if (out / name).exists()]
    if clash and not force:
        raise ConfigError(
            f"{out} already holds {', '.join(clash)} with other content: pass --force to "
            "overwrite, or choose another --out"
        )
    written = []
    for name in changed:
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(files[name])
        written.append(path)
    return written


def _differs(path: Path, text: str) -> bool:
    if path.is_dir():
        raise ConfigError(f"{path} is a folder: cannot write the file there")
    return not path.is_file() or path.read_text() != text
