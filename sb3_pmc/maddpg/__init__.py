"""MADDPG: a TD3 subclass with decentralised actors and centralised critics."""

from sb3_pmc.maddpg.buffers import JointReplayBuffer, JointReplayBufferSamples
from sb3_pmc.maddpg.maddpg import MADDPG
from sb3_pmc.maddpg.noise import DiscreteOUActionNoise, PerAgentActionNoise, speed_multipliers
from sb3_pmc.maddpg.policies import CentralCritic, MADDPGPolicy, MlpPolicy, MultiAgentActor

__all__ = [
    "MADDPG",
    "CentralCritic",
    "DiscreteOUActionNoise",
    "JointReplayBuffer",
    "JointReplayBufferSamples",
    "MADDPGPolicy",
    "MlpPolicy",
    "MultiAgentActor",
    "PerAgentActionNoise",
    "speed_multipliers",
]
