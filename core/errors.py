"""Exception types shared by the core and both front ends.

Every error a user can cause (bad mesh, bad key, too small a mesh, ...) is a
``MeshmarkError``; the command line prints its message on one line and exits 2.
"""

from __future__ import annotations


class MeshmarkError(Exception):
    """Base class of every error meshmark reports to a user."""


class MeshError(MeshmarkError, ValueError):
    """The mesh cannot be used: NaN coordinates, bad face indices, degenerate, ..."""


class PayloadError(MeshmarkError):
    """The mesh is too small (too few band coefficients) for the requested payload."""


class KeyFormatError(MeshmarkError):
    """The key document is malformed, corrupt, or of an unknown version."""


class KeyMismatchError(MeshmarkError):
    """The key does not belong to the given original mesh (fingerprint or band checksum)."""


class ParameterError(MeshmarkError, ValueError):
    """An option value outside its valid range (the message names the range)."""


class FileError(MeshmarkError):
    """A file cannot be written: missing folder, existing target without force, ..."""


class InputError(MeshmarkError, ValueError):
    """The caller's input cannot be used (a front end's object or layer, a missing
    option): the front ends raise it for what is theirs to check."""
