"""Capture loading: every supported layout read into one Scene."""

from vole_mvs.scene.load import FORMATS, detect_format, load_scene
from vole_mvs.scene.model import GL_TO_CV, Frame, Intrinsics, Scene

__all__ = ["FORMATS", "GL_TO_CV", "Frame", "Intrinsics", "Scene", "detect_format", "load_scene"]
