"""The paper's published numbers, printed next to ours for reference (never used as results).

Table 3 of Wu, Ye et al., "Adversarial Search and Tracking with Multiagent Reinforcement
Learning in Sparsely Observable Environment": mean and standard deviation over 50 episodes
of detection rate, closest distance and reward.
"""

from __future__ import annotations

# team label -> {metric: (mean, std)}
TABLE3: dict[str, dict[str, tuple[float, float]]] = {
    "Heuristic": {"detection_rate": (0.52, 0.28), "closest_distance": (0.06, 0.05), "reward": (0.82, 0.73)},
    "EED": {"detection_rate": (0.51, 0.38), "closest_distance": (0.07, 0.08), "reward": (0.83, 0.90)},
    "PMC(Heu)+Highest-Prob": {"detection_rate": (0.38, 0.16), "closest_distance": (0.04, 0.02), "reward": (0.44, 0.40)},
    "PMC(Heu)+Search": {"detection_rate": (0.47, 0.13), "closest_distance": (0.03, 0.01), "reward": (0.67, 0.38)},
    "BaseObs+MADDPG": {"detection_rate": (0.11, 0.09), "closest_distance": (0.08, 0.03), "reward": (-0.04, 0.09)},
    "Detections+MADDPG": {"detection_rate": (0.06, 0.07), "closest_distance": (0.12, 0.06), "reward": (-0.16, 0.05)},
    "FC(Random)+MADDPG": {"detection_rate": (0.11, 0.08), "closest_distance": (0.08, 0.03), "reward": (-0.04, 0.05)},
    "FC(Heu)+MADDPG": {"detection_rate": (0.60, 0.19), "closest_distance": (0.04, 0.03), "reward": (1.01, 0.42)},
    "PMC(Random)+MADDPG": {"detection_rate": (0.69, 0.15), "closest_distance": (0.02, 0.01), "reward": (1.00, 0.38)},
    "PMC(Heu)+MADDPG": {"detection_rate": (0.84, 0.12), "closest_distance": (0.02, 0.04), "reward": (1.53, 0.27)},
}  # fmt: skip
