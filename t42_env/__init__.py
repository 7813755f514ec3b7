"""T42 caging: physics of the Yale OpenHand Model T42 and the ``T42Caging-v0`` environment.

Physics modules (``hand``, ``energy``, ``maps``) never import Gymnasium.
"""

from t42_env.actions import (
    DEFAULT_ACTUATION_VALUES,
    action_to_actuation,
    actuation_pairs,
    actuation_to_action,
)
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary

__all__ = [
    "DEFAULT_ACTUATION_VALUES",
    "EnergyMapLibrary",
    "HandParams",
    "action_to_actuation",
    "actuation_pairs",
    "actuation_to_action",
]
