"""Scripted operators: stand-ins for people at a headset, driving tasks through the real control mappings."""

from vrx_sim.operators.human import CONTROLLER_HUMAN, MODELS, POSTURE_HUMAN, HumanModel
from vrx_sim.operators.scripted import ScriptedOperator
from vrx_sim.operators.scripts import SceneView

__all__ = ["CONTROLLER_HUMAN", "MODELS", "POSTURE_HUMAN", "HumanModel", "SceneView", "ScriptedOperator"]
