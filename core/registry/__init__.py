"""The owner registry (paper §3.2): the store of originals and keys (``store``), the
shape descriptors that find a suspect's original (``descriptors``), and the identify
logic that ranks and re-ranks candidates (``identify``).

Part of the ``meshmark`` distribution but not of the watermark library proper: it
imports only the library, and the Blender extension leaves it out.
"""

from .store import (
    DB_NAME,
    Entry,
    Match,
    Registration,
    Registry,
    RegistryError,
    blob_to_descriptor,
    default_registry_dir,
    descriptor_to_blob,
)

__all__ = [
    "DB_NAME",
    "Entry",
    "Match",
    "Registration",
    "Registry",
    "RegistryError",
    "blob_to_descriptor",
    "default_registry_dir",
    "descriptor_to_blob",
]
