"""Where the package's data files are: ``config/`` in a checkout, or the ament share dir.

A source checkout (or pip's editable install) has ``<repo>/config`` beside the package; a
colcon or pip install has only ``share/orthosis_ros/config``, found through the ament index.
The checkout wins when both exist, so edits to ``config/`` take effect without reinstalling.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PACKAGE_NAME", "DEFAULT_GAIT_FILE", "CROUCH_GAIT_FILE", "RUN_GAIT_FILE", "share_dir",
           "config_dir", "config_path"]

PACKAGE_NAME = "orthosis_ros"
#: The default gait in ``config/`` for ``orthosis analyze``: upright, heel strike and rollover
#: (issue 10 item 6). ``orthosis optimize``, the nodes and bringup use :data:`RUN_GAIT_FILE`
#: (a design is sized for, and published to, the gait the controller runs).
DEFAULT_GAIT_FILE = "gait_upright.yaml"
#: The paper-contact crouch gait (the default until issue 10 item 6), by name only: the
#: comparisons with the paper's flat-foot tables run on it.
CROUCH_GAIT_FILE = "gait_reduced.yaml"
#: The gait the nodes and ``orthosis bringup`` run unless given one: the upright gait, as
#: ``analyze``'s (session 10; until then the crouch, while the driver's torque residual tripped
#: the upright main job falsely at an estimated phase: README, "The upright gait").
#: ``--gait config/gait_reduced.yaml`` (bringup) or ``gait_file`` runs the crouch.
RUN_GAIT_FILE = DEFAULT_GAIT_FILE
_REPO_ROOT = Path(__file__).resolve().parents[2]


def share_dir() -> Path:
    """The package's data root: the repo checkout, else ``share/orthosis_ros``.

    Raises
    ------
    FileNotFoundError
        If neither a checkout's ``config/`` nor an ament-indexed share directory exists.
    """
    if (_REPO_ROOT / "config").is_dir() and (_REPO_ROOT / "package.xml").is_file():
        return _REPO_ROOT
    try:
        # Imported here: a checkout needs no ament index at all.
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:  # pragma: no cover - ament_index_python ships with every ROS install
        raise FileNotFoundError(
            f"no config/ beside {_REPO_ROOT} and ament_index_python is not importable"
        ) from None
    try:
        return Path(get_package_share_directory(PACKAGE_NAME))
    except (PackageNotFoundError, ValueError, LookupError) as exc:
        raise FileNotFoundError(
            f"no config/ beside {_REPO_ROOT} and no ament share directory for "
            f"{PACKAGE_NAME} ({exc}); set AMENT_PREFIX_PATH or pass the config paths"
        ) from None


def config_dir() -> Path:
    """The directory holding the default configs (``body.yaml``, ``gait_upright.yaml``, ...)."""
    return share_dir() / "config"


def config_path(name: str) -> Path:
    """Path of the default config file ``name``, e.g. ``config_path("body.yaml")``.

    The file need not exist; loaders report a missing file with its full path.
    """
    return config_dir() / name
