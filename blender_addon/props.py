"""Scene-level settings (``scene.meshmark``) and the property definitions shared with
the operators, so a panel setting and an operator argument always mean the same."""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from .core_loader import core_defaults

DEFAULTS = core_defaults()
SCHEMES = [(name, name, DEFAULTS.SCHEME_DESCRIPTIONS[name]) for name in DEFAULTS.SCHEME_NAMES]

ORIGINAL_SOURCES = [
    ("KEY", "Next to key", "The original file saved next to the key when embedding"),
    ("OBJECT", "Object", "An unwatermarked original object in this file"),
    ("FILE", "File", "An original mesh file (OBJ, OFF or PLY), vertex order as saved"),
]


def embed_properties() -> dict:
    """Fresh property definitions for the embedding parameters."""
    return {
        "use_message": BoolProperty(
            name="Message", default=False,
            description="Embed an owner message (text, error-corrected) instead of random bits",
        ),
        "message": StringProperty(
            name="Owner Message", default="",
            description="Text carried by the watermark and decoded at verification "
                        "(for example an owner id)",
        ),
        "bits": IntProperty(
            name="Bits", default=DEFAULTS.DEFAULT_BITS, min=8, max=1024,
            description="Number of watermark bits when no message is embedded "
                        "(more bits need a larger mesh)",
        ),
        "seed": IntProperty(
            name="Secret Seed", default=0, min=0,
            description="Secret number that generates the watermark; 0 (the default) "
                        "draws a fresh random one at each embedding, stored in the key. "
                        "Set one only to reproduce an embedding",
        ),
        "strength": FloatProperty(
            name="Strength", default=DEFAULTS.DEFAULT_STRENGTH,
            min=DEFAULTS.STRENGTH_RANGE[0], soft_max=0.01, max=DEFAULTS.STRENGTH_RANGE[1],
            precision=5, step=0.01,
            description="Watermark amplitude as a fraction of the bounding-box diagonal "
                        f"(meshmark's default {DEFAULTS.DEFAULT_STRENGTH:g}). Higher "
                        "survives more attacks but moves vertices more",
        ),
        "use_max_mrms": BoolProperty(
            name="MRMS Budget", default=False,
            description="Instead of the strength: the strongest watermark whose MRMS "
                        "(surface distance to the original) stays within Max MRMS, as the "
                        "command line's --max-mrms (takes a few surface-distance "
                        "measurements)",
        ),
        "max_mrms": FloatProperty(
            name="Max MRMS %", default=DEFAULTS.SUGGESTED_MAX_MRMS,
            min=DEFAULTS.MAX_MRMS_RANGE[0], max=DEFAULTS.MAX_MRMS_RANGE[1], precision=4,
            step=0.1,
            description="Distortion budget: MRMS in percent of the bounding-box diagonal "
                        f"(default {DEFAULTS.SUGGESTED_MAX_MRMS:g} %, about what the default "
                        "strength gives)",
        ),
        "patch_size": IntProperty(
            name="Patch Size", default=DEFAULTS.DEFAULT_PATCH_SIZE,
            min=DEFAULTS.PATCH_SIZE_RANGE[0], max=DEFAULTS.PATCH_SIZE_RANGE[1],
            description="Vertices per sub-mesh: the mesh is split into patches of about "
                        "this size, each with its own spectrum",
        ),
        "band": FloatProperty(
            name="Band", default=DEFAULTS.DEFAULT_BAND, min=0.001, max=1.0, subtype="FACTOR",
            description="Fraction of each patch's spectrum (lowest frequencies) that "
                        "carries the watermark",
        ),
        "tangential": BoolProperty(
            name="Tangential Part", default=True,
            description="meshmark scheme: also move vertices slightly along the surface, "
                        "which makes the mark much stronger against noise at the same "
                        "visible distortion. Turn off for textured models whose UVs must "
                        "not slide",
        ),
        "scheme": EnumProperty(
            name="Scheme", items=SCHEMES, default=DEFAULTS.DEFAULT_SCHEME,
            description="Watermarking scheme",
        ),
        "key_path": StringProperty(
            name="Key File", default="", subtype="FILE_PATH",
            description="JSON key written when embedding and needed to verify; the "
                        "original mesh is saved next to it as NAME.original.obj. "
                        "Empty: //OBJECT.meshmark.json next to the .blend file",
        ),
        "overwrite": BoolProperty(
            name="Overwrite Key", default=False,
            description="Replace an existing key file and its original; the old key is "
                        "lost and meshes watermarked with it can no longer be verified",
        ),
        "keep_original_object": BoolProperty(
            name="Keep Original Object", default=True,
            description="Also keep the unwatermarked mesh as a hidden object in the "
                        "'meshmark originals' collection",
        ),
    }


def verify_properties() -> dict:
    """Fresh property definitions for the verification parameters (no ID pointers)."""
    return {
        "original_source": EnumProperty(
            name="Original", items=ORIGINAL_SOURCES, default="KEY",
            description="Where the unwatermarked original comes from",
        ),
        "original_path": StringProperty(
            name="Original File", default="", subtype="FILE_PATH",
            description="Unwatermarked original mesh file (OBJ, OFF or PLY)",
        ),
        "max_false_positive": FloatProperty(
            name="Max False Alarm", default=DEFAULTS.DEFAULT_MAX_FALSE_POSITIVE,
            min=1e-30, max=0.5, precision=8, step=1,
            description="The watermark counts as present when the probability that a mesh "
                        "not carrying this key's mark scores as high is at most this",
        ),
        "use_paper_threshold": BoolProperty(
            name="Paper's Rule", default=False,
            description="Decide by the 2009 paper's rule instead (bit correlation at or "
                        "above the threshold); for comparing with the paper",
        ),
        "threshold": FloatProperty(
            # the core refuses a threshold <= 0 (it would call noise present)
            name="Threshold", default=DEFAULTS.DEFAULT_THRESHOLD, min=0.01,
            max=DEFAULTS.THRESHOLD_RANGE[1],
            description="Paper's rule: correlation at or above which the watermark counts "
                        "as present",
        ),
    }


def _is_mesh(_self: "MeshmarkSettings", obj: bpy.types.Object) -> bool:
    return obj.type == "MESH"


ROW_STATES = [
    ("PRESENT", "Present", "The watermark is present"),
    ("ABSENT", "Absent", "The watermark is absent"),
    ("FAILED", "Failed", "The object could not be verified"),
]


class MeshmarkResultRow(PropertyGroup):
    """One suspect of the last *Verify All Selected*."""

    __annotations__ = {
        "object_name": StringProperty(name="Object", default="",
                                      description="The suspect object"),
        "state": EnumProperty(name="State", items=ROW_STATES, default="FAILED",
                              description="Verdict, or why there is none"),
        "text": StringProperty(name="Result", default="",
                               description="The verdict line, or the error"),
        "short": StringProperty(name="Short Result", default="",
                                description="The verdict in a few words, for the panel"),
    }


class MeshmarkSettings(PropertyGroup):
    """Panel settings and the last verification result, stored on the scene."""

    __annotations__ = {
        **embed_properties(),
        **verify_properties(),
        "original_object": PointerProperty(
            name="Original Object", type=bpy.types.Object, poll=_is_mesh,
            description="Unwatermarked original object",
        ),
        "suspect_object": PointerProperty(
            name="Suspect", type=bpy.types.Object, poll=_is_mesh,
            description="Object to check for the watermark (empty: the active object)",
        ),
        "show_advanced": BoolProperty(
            name="Advanced", default=False,
            description="Show the band and scheme settings",
        ),
        "result_valid": BoolProperty(
            name="Has Result", default=False,
            description="A verification has run since the settings were last changed",
        ),
        "result_present": BoolProperty(
            name="Present", default=False,
            description="Verdict of the last verification",
        ),
        "result_correlation": FloatProperty(
            name="Correlation", default=0.0, precision=4,
            description="Correlation between the extracted and the key's watermark",
        ),
        "result_bits": IntProperty(
            name="Bits", default=0, description="Watermark length in bits",
        ),
        "result_bit_errors": IntProperty(
            name="Bit Errors", default=0, description="Extracted bits that differ from the key",
        ),
        "result_fpp": StringProperty(
            name="False-Positive Probability", default="",
            description="Probability that a random watermark correlates this well",
        ),
        "result_message": StringProperty(
            name="Decoded Message", default="",
            description="Message decoded from the suspect (when a message was embedded)",
        ),
        "result_summary": StringProperty(
            name="Summary", default="", description="One-line summary of the last verification",
        ),
        "result_rows": CollectionProperty(
            type=MeshmarkResultRow, name="Results",
            description="One row per suspect of the last Verify All Selected",
        ),
    }


CLASSES = (MeshmarkResultRow, MeshmarkSettings)


def register() -> None:
    """Register the settings and attach them to ``bpy.types.Scene.meshmark``."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.meshmark = PointerProperty(
        type=MeshmarkSettings, name="meshmark", description="meshmark watermark settings",
    )


def unregister() -> None:
    """Remove ``Scene.meshmark`` and the settings class."""
    del bpy.types.Scene.meshmark
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
