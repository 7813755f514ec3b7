"""T42 caging: physics of the Yale OpenHand Model T42 and the ``T42Caging-v0`` environment.

Physics modules (``hand``, ``energy``, ``maps``) never import Gymnasium. Importing the package
registers ``T42Caging-v0`` (see :mod:`t42_env.registration`).
"""

from t42_env.actions import (
    DEFAULT_ACTUATION_VALUES,
    action_to_actuation,
    actuation_pairs,
    actuation_to_action,
)
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary
from t42_env.recordings import load_recordings as load_recordings
from t42_env.registration import ENV_ID, register_envs

register_envs()

__all__ = [
    "DEFAULT_ACTUATION_VALUES",
    "ENV_ID",
    "EnergyMapLibrary",
    "HandParams",
    "action_to_actuation",
    "actuation_pairs",
    "actuation_to_action",
]
