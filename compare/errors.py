"""Errors that mean bad input from the user (the CLI prints them as one line and exits 2)."""

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad input: an unknown method, an unwritable output, a malformed thresholds or sweep file."""
