"""Mesh generation: one view of one object -> a closed mesh.

Every generator has the same contract::

    generate(obs: Observation, config) -> GeneratedMesh

and is chosen by its config name from :data:`GENERATORS` (its config dataclass in
:data:`GENERATOR_CONFIGS`). The embedded ones run on a CPU with no weights and return meshes in the
"observed" frame (world, metres), which registration only refines:

- ``"completion"`` (default): single-view shape completion, primitives or symmetric carving,
  chosen by how well they explain the observed points and the free space the camera saw;
- ``"hull"`` (baseline): the convex hull of the observed points extruded down to the table.

``"hunyuan3d"`` (the paper's, optional extra ``models``) generates the shape from the object's
masked colour crop with Hunyuan3D-2 + FlashVDM and returns it in the "canonical" frame, which
registration fits at scale; importing this package does not import torch.

Usage::

    obs = Observation.from_frame(frame, mask, table_height=0.75)
    generated = GENERATORS["completion"](obs, CompletionConfig())
"""
from perception.generation.completion import CompletionConfig, generate_completion
from perception.generation.hull import HullConfig, generate_hull
from perception.generation.hunyuan3d import Hunyuan3DConfig, generate_hunyuan3d
from perception.generation.observation import FreeSpace, Observation

GENERATORS = {
    "completion": generate_completion,
    "hull": generate_hull,
    "hunyuan3d": generate_hunyuan3d,
}

GENERATOR_CONFIGS = {
    "completion": CompletionConfig,
    "hull": HullConfig,
    "hunyuan3d": Hunyuan3DConfig,
}

__all__ = ["Observation", "FreeSpace", "GENERATORS", "GENERATOR_CONFIGS", "CompletionConfig", "HullConfig",
           "Hunyuan3DConfig", "generate_completion", "generate_hull", "generate_hunyuan3d"]
