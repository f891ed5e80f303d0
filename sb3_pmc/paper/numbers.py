"""The paper's published numbers, printed next to ours for reference (never used as results).

From Wu, Ye et al., "Adversarial Search and Tracking with Multiagent Reinforcement Learning
in Sparsely Observable Environment": Tables 1 and 2 (filters: RT, LL, ADE, CTP on the
random and heuristic datasets) and Table 3 (search teams: mean and standard deviation over
50 episodes of detection rate, closest distance and reward).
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

# Tables 1 (random dataset) and 2 (heuristic dataset): filter -> (RT s, LL, ADE, CTP)
TABLE1_RANDOM: dict[str, tuple[float, float, float, float]] = {
    "lstm": (8.93e-4, 1.74, 1.38e-1, 4.27e-1),
    "gnn": (7.14e-3, 2.93, 7.91e-2, 5.12e-1),
    "vrnn": (8.85e-3, 4.70, 4.59e-2, 9.01e-1),
    "vrnn_gnn": (1.51e-2, 3.61, 6.13e-2, 7.14e-1),
    "fc": (5.02e-4, 5.73, 5.74e-2, 9.63e-1),
    "pmc": (9.17e-4, 7.25, 4.19e-2, 9.71e-1),
}
TABLE2_HEURISTIC: dict[str, tuple[float, float, float, float]] = {
    "lstm": (8.88e-4, 1.74, 1.28e-1, 4.43e-1),
    "gnn": (7.56e-3, 4.74, 5.23e-2, 8.11e-1),
    "vrnn": (9.11e-3, 5.13, 5.46e-2, 8.67e-1),
    "vrnn_gnn": (1.42e-2, 5.33, 7.69e-2, 8.07e-1),
    "fc": (4.90e-4, 6.15, 4.16e-2, 8.92e-1),
    "pmc": (9.24e-4, 7.57, 3.41e-2, 9.66e-1),
}
FILTER_LABELS = {
    "lstm": "LSTM",
    "gnn": "GNN",
    "vrnn": "VRNN",
    "vrnn_gnn": "VRNN-GNN",
    "fc": "FC",
    "pmc": "PMC",
    "pmc_motion_last": "PMC, motion branch reads the last detection (departure)",
    "pmc_motion_prior_last": "PMC, motion branch and prior read the last detection (departure)",
    "pmc_motion_prior_last_sigma": "PMC, motion branch and prior read the last detection, sigmas grow with dt (departure)",
    "pmc_motion_prior_track_sigma_joint": (
        "PMC, motion branch reads the last detection, prior its track, trained through the combined NLL, "
        "sigmas grow with dt (departure)"
    ),
}
