"""The installed distribution's version, from package metadata (one place for every package)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hilnav")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+src"
