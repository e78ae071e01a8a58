"""mapcheck: validate HD-map stop lines against drive logs and report what changed."""

__version__ = "0.7.0"

__all__ = ["__version__"]
