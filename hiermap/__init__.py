"""hiermap: appearance-based hierarchical localization and mapping (C. Chen, NTU 2007).

The pure library: frames in, labels / eigenframes / beliefs / loop events out. It imports neither
zenoh nor the wire contract (`schemas`) nor the services; a notebook can use it alone.
"""

from hiermap.types import (
    NO_NODE,
    Belief,
    EigenFrame,
    EigenModel,
    Frame,
    GeoImage,
    Label,
    LoopEvent,
    NodeProb,
    StepOutput,
    SubmapConfiguration,
)

__version__ = "0.1.0"

__all__ = [
    "NO_NODE",
    "Belief",
    "EigenFrame",
    "EigenModel",
    "Frame",
    "GeoImage",
    "Label",
    "LoopEvent",
    "NodeProb",
    "StepOutput",
    "SubmapConfiguration",
    "__version__",
]
