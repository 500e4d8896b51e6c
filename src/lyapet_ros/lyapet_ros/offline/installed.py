"""Where the scenario files the package installs are (``share/lyapet_ros/config``), from
any working directory.

``setup.py`` installs ``config/*.yaml`` as the data files ``share/lyapet_ros/config``. They
are found through

* the ament index: every prefix of ``AMENT_PREFIX_PATH`` that registers the package
  (``share/ament_index/resource_index/packages/lyapet_ros``: a colcon install, sourced);
* the installed distribution (``importlib.metadata``): the data files a ``pip install``
  recorded; an editable install (PEP 660) installs no data files, so its direct URL
  (PEP 610) names the source tree, whose ``config/`` setup.py takes them from;
* ``sys.prefix/share/lyapet_ros/config`` (a venv the files were installed into).

The module is ROS-free (the ament index is a directory layout; no ROS package is read).
"""
from __future__ import annotations

import importlib.metadata
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import unquote, urlparse

__all__ = ["PACKAGE", "installed_config_dirs"]

#: the distribution (and ament package) that installs the scenario files
PACKAGE = "lyapet_ros"
_SHARE = Path("share") / PACKAGE / "config"


def _ament_dirs() -> Iterator[Path]:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        marker = Path(prefix) / "share" / "ament_index" / "resource_index" / "packages"
        if prefix and (marker / PACKAGE).is_file():
            yield Path(prefix) / _SHARE


def _distribution_dirs() -> Iterator[Path]:
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        return
    for f in dist.files or ():
        if f.suffix == ".yaml" and tuple(f.parts[-4:-1]) == _SHARE.parts:
            yield Path(str(dist.locate_file(f))).parent
    try:
        url = json.loads(dist.read_text("direct_url.json") or "{}")
    except ValueError:
        return
    if url.get("dir_info", {}).get("editable") and url.get("url", "").startswith("file:"):
        source = Path(unquote(urlparse(url["url"]).path))     # .../src/lyapet_ros
        yield source.parent.parent / "config"                 # setup.py: ../../config


def installed_config_dirs() -> list[Path]:
    """The existing directories of installed scenario files, in the order above, each
    once."""
    seen, out = set(), []
    for d in [*_ament_dirs(), *_distribution_dirs(), Path(sys.prefix) / _SHARE]:
        if d.is_dir() and d.resolve() not in seen:
            seen.add(d.resolve())
            out.append(d)
    return out
