"""The env's reward: its home is ``physics/reward.py`` (a pure tensor function); re-exported here."""

from ..physics.reward import RewardParams, reward, reward_terms

__all__ = ["RewardParams", "reward", "reward_terms"]
