"""FastAPI gateway of the uavris digital twin (``uavris api``); see docs/api.md."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("uavris-twin")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"
