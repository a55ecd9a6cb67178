"""Locate the package's shared files (``config/``, ``msg/``) in a checkout, a pip install or a
colcon install."""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "rocket_ads"


def share_dirs() -> list[Path]:
    """Candidate ``share/rocket_ads``-like folders, most specific first."""
    here = Path(__file__).resolve().parent
    dirs = [here.parent]  # source checkout / editable install: the repository root
    dirs.append(Path(sys.prefix) / "share" / PACKAGE)  # pip install (data_files)
    try:  # colcon / apt install
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(PACKAGE)))
    except Exception:  # noqa: BLE001 - ament index absent or package not registered
        pass
    return dirs


def config_path(*parts: str) -> Path:
    """Path of a file under ``config/`` (e.g. ``config_path("scenarios", "imef.yaml")``).

    Raises:
        FileNotFoundError: when no installed or checked-out copy exists.
    """
    for d in share_dirs():
        p = d.joinpath("config", *parts)
        if p.exists():
            return p
    raise FileNotFoundError(f"rocket_ads config file not found: config/{'/'.join(parts)}")


def msg_dir() -> Path:
    """Folder of the package's custom ``.msg`` definitions."""
    return Path(__file__).resolve().parent / "msg"
