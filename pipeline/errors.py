"""The one exception type for bad input: it names the file, the line or item, and what was expected."""


class InputError(ValueError):
    """Bad input. ``str(e)`` reads ``FILE:LINE: what is wrong; what was expected``."""

    def __init__(self, path, message, line=None):
        self.path = str(path)
        self.line = line
        self.message = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")

    def __reduce__(self):
        # rebuilt from its parts, not from the formatted text: a Dask worker's error must unpickle
        # on the client (the default, cls(*args), fails on the missing arguments and hangs the batch)
        return self.__class__, (self.path, self.message, self.line)


class SolutionError(InputError):
    """A result that cannot be accepted — diverged, singular, or outside the physical range.

    It names the input that led to it and what to check; the command exits with code 2 like any
    other bad input, and nothing is published.
    """
