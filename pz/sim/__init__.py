"""The simulator: procedural indoor scenes, a moving textured target, an RGB-D agent.

It stands in for Habitat: Open3D ray casting on the CPU, no GPU or display needed.
"""

from .agent import Action, AgentConfig, AgentPose, CameraConfig, camera_pose
from .mesh import MeshLoadError, MeshOptions, TexturedMesh, load_mesh
from .motion import MOTION_NAMES, MOTIONS, MotionConfig
from .objects import OBJECTS, TargetObject, load_object
from .scenes import SCENES, Scene, load_scene
from .sensor import DepthNoiseConfig, LightingConfig
from .world import InitConfig, Observation, SimConfig, Truth, World

__all__ = [
    "Action", "AgentConfig", "AgentPose", "CameraConfig", "camera_pose", "MeshLoadError", "MeshOptions", "TexturedMesh",
    "load_mesh", "MOTION_NAMES", "MOTIONS", "MotionConfig", "OBJECTS", "TargetObject", "load_object", "SCENES",
    "Scene", "load_scene", "DepthNoiseConfig", "LightingConfig", "InitConfig", "Observation", "SimConfig", "Truth",
    "World",
]
