"""Scene files: the JSON format of docs/scene_format.md, its schema, the loader and the bundled scenes."""

from .loader import (LoadedScene, Polygon, SceneError, bundled_scenes, load_scene, resolve_scene_path,
                     scene_from_dict, schema, validate)

__all__ = ["LoadedScene", "Polygon", "SceneError", "bundled_scenes", "load_scene", "resolve_scene_path",
           "scene_from_dict", "schema", "validate"]
