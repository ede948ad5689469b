"""The embedded synthetic data generator (``sempose synth``): procedural objects
(:mod:`~sempose.synth.objects`) or a user's own BOP models (:mod:`~sempose.synth.models`,
``--models``), image composition (:mod:`~sempose.synth.scenes`) and the BOP dataset writer loop
(:mod:`~sempose.synth.generator`), on the Rust CPU renderer (:mod:`sempose.render`)."""

from sempose.synth.generator import SynthConfig, SynthSummary, generate
from sempose.synth.models import UserModels, load_models
from sempose.synth.objects import NUM_OBJECTS, ObjectSpec, make_objects, models_info
from sempose.synth.scenes import CameraSpec, SceneConfig, compose_image

__all__ = [
    "NUM_OBJECTS",
    "CameraSpec",
    "ObjectSpec",
    "SceneConfig",
    "SynthConfig",
    "SynthSummary",
    "UserModels",
    "compose_image",
    "generate",
    "load_models",
    "make_objects",
    "models_info",
]
