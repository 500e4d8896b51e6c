"""Output paths checked before a run starts: a report, a plot or a recording that could not
be written is refused up front, in one line naming the option, never after the run. The
module is ROS-free."""
from __future__ import annotations

import os
from pathlib import Path

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.params_file import ConfigError

__all__ = ["output_path", "output_dir", "write_output", "PLOT_SUFFIXES"]

#: the formats matplotlib writes (``savefig``); a plot path without a suffix is a PNG
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif",
                 ".tiff", ".webp", ".pgf", ".raw", ".rgba")


def output_path(path: str | None, option: str, suffixes: tuple[str, ...] = ()) -> Path | None:
    """``path`` as the file it will be, exactly as given (its parent made), or None for no
    output. ``suffixes``: the suffixes allowed (a path without one is allowed too).

    The path is tried by writing a byte to it (and taking it back): a full disk, a device
    such as ``/dev/full`` or a read-only file system is refused now, not after the run.

    Raises
    ------
    ParameterError
        The path is a directory, has a suffix not in ``suffixes``, or its directory cannot
        be made or the file written to.
    """
    if path is None:
        return None
    p = Path(path)
    if suffixes and p.suffix and p.suffix.lower() not in suffixes:
        raise ParameterError(option, str(path), "a file ending in " + ", ".join(suffixes))
    if p.is_dir():
        raise ParameterError(option, str(path), "a file path, not a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(option, str(path), f"a path whose directory can be made "
                             f"({e.strerror})") from None
    existed = p.exists()
    size = p.stat().st_size if existed and p.is_file() else None
    try:                                  # the real test: root passes os.access everywhere
        with open(p, "ab") as f:
            f.write(b"\0")
            f.flush()
            os.fsync(f.fileno()) if size is not None else None
    except OSError as e:
        raise ParameterError(option, str(path), f"a writable file ({e.strerror})") from None
    finally:
        if size is not None:
            os.truncate(p, size)          # the byte taken back
    if not existed:
        p.unlink()
    return p


def write_output(path: Path, write) -> None:
    """``write(path)``, a failure (the disk filled up meanwhile) as one line naming it.

    Raises
    ------
    ConfigError
    """
    try:
        write(path)
    except OSError as e:
        raise ConfigError(f"{path}: cannot write: {e.strerror}") from None


def output_dir(path: str | None, option: str) -> Path | None:
    """``path`` as a writable directory (made when missing), or None for no output.

    Raises
    ------
    ParameterError
        The path is a file, or the directory cannot be made or written to.
    """
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ParameterError(option, str(path), "a directory, not a file")
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".lyapet-probe"
        probe.touch()
        probe.unlink()
    except OSError as e:
        raise ParameterError(option, str(path), f"a writable directory ({e.strerror})") from None
    return p
