"""uavflow: deep-RL navigation of UAVs through turbulent urban flow."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("uavflow")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

# Registers the Gymnasium environments (string entry points only: cheap to import).
from uavflow import envs as envs  # noqa: E402

__all__ = ["__version__", "envs"]
