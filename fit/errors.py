"""The error of a fit that cannot be set up."""

__all__ = ["FitError"]


class FitError(ValueError):
    """A fit that cannot be set up: names the parameter or view, the value and what is allowed."""
