"""The mesh package's error (its own module, so that the checks and the container share it
without importing each other)."""


class MeshError(ValueError):
    """A mesh, or a piece of one, is inconsistent or unsupported."""
