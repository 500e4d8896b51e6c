"""Output paths checked before a run starts: a report, a plot or a recording that could not
be written is refused up front, in one line naming the option, never after the run. The
module is ROS-free."""
from __future__ import annotations

from pathlib import Path

from lyapet_plant_sim.params import ParameterError

__all__ = ["output_path", "output_dir", "PLOT_SUFFIXES"]

#: the formats matplotlib writes (``savefig``); a plot path without a suffix gets ``.png``
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif",
                 ".tiff", ".webp", ".pgf", ".raw", ".rgba")


def output_path(path: str | None, option: str, suffixes: tuple[str, ...] = (),
                default_suffix: str = "") -> Path | None:
    """``path`` as the file it will be (its parent made), or None for no output.

    Raises
    ------
    ParameterError
        The path is a directory, has a suffix not in ``suffixes``, or its directory cannot
        be made or written to.
    """
    if path is None:
        return None
    p = Path(path)
    if default_suffix and not p.suffix:
        p = p.with_name(p.name + default_suffix)
    if suffixes and p.suffix.lower() not in suffixes:
        raise ParameterError(option, str(path), "a file ending in " + ", ".join(suffixes))
    if p.is_dir():
        raise ParameterError(option, str(path), "a file path, not a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(option, str(path), f"a path whose directory can be made "
                             f"({e.strerror})") from None
    existed = p.exists()
    try:                                  # the real test: root passes os.access everywhere
        with open(p, "ab"):
            pass
    except OSError as e:
        raise ParameterError(option, str(path), f"a writable file ({e.strerror})") from None
    if not existed:
        p.unlink()
    return p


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
