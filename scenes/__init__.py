"""Built-in scene specifications (TOML, package data) and their loader."""

from scenes._spec import (SPECIES, AreaSpec, CameraSpec, CanopySpec, CoverSpec, SensorSpec, DistractorsSpec, GroundSpec,
                          LightingSpec, OdometrySpec, SceneSpec, SkySpec, TraversalSpec, TreesSpec,
                          UndergrowthSpec, describe_scene, list_scenes, load_scene, spec_from_dict)

__all__ = [
    "SceneSpec", "list_scenes", "load_scene", "describe_scene", "spec_from_dict", "SPECIES",
    "AreaSpec", "TreesSpec", "CanopySpec", "DistractorsSpec", "UndergrowthSpec", "GroundSpec",
    "SkySpec", "LightingSpec", "CameraSpec", "TraversalSpec", "OdometrySpec", "CoverSpec", "SensorSpec",
]
