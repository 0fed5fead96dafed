"""The batched car-following environment (``car_following``), the non-learned policies (``policies``),
the safety filter as a TensorDict module (``safety``) and the rollouts of every model through the env
(``rollout``)."""

from .car_following import CarFollowingEnv
from .policies import human_policy, idm_policy

__all__ = ["CarFollowingEnv", "human_policy", "idm_policy"]
