"""hilnav — umbrella package holding the `hilnav` command line and the test peers (`hilnav.testing`)."""

from nav.version import __version__

__all__ = ["__version__"]
