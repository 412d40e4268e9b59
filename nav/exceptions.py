"""The one exception type hilnav raises for bad input (files, configs, bytes, arrays).

The command line turns it into a one-line message and exit status 2, never a traceback.
"""


class HilnavError(ValueError):
    """Bad input: the message names what was wrong and where (file, key, index, allowed values)."""
