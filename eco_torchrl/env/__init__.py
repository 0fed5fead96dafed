"""The batched car-following environment, its reward and the non-learned policies."""

from .car_following import CarFollowingEnv
from .policies import human_policy, idm_policy
from .reward import RewardParams, reward, reward_terms

__all__ = ["CarFollowingEnv", "human_policy", "idm_policy", "RewardParams", "reward", "reward_terms"]
