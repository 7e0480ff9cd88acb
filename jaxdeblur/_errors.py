"""Error types shared by the package.

`InputError` is bad input or usage: the CLI prints its message on one line and exits with 2.
Every message names the file (when there is one) and what is wrong with it.
"""


class InputError(ValueError):
    """Bad input: a file, an array or a parameter that cannot be used as given."""


class NotAvailableError(RuntimeError):
    """A stage whose machinery is not built yet, or an optional dependency that is not
    installed (the message says what to install); the CLI exits 2, never fakes a result."""
