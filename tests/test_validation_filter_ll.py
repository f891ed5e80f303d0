"""The training's validation filter log-likelihood (``evaluate_filter_episodes``, what the
eval callback logs as ``filter LL``), with one evader and with several."""

from __future__ import annotations

import numpy as np
import torch

from fugitive_escape import FugitiveConfig, ObservationLayout
from sb3_pmc.evaluation.evaluation import evaluate_policy_episodes
from sb3_pmc.filters import load_filter, log_likelihood
from sb3_pmc.teams import make_team
from sb3_pmc.zoo.callbacks import evaluate_filter_episodes

FILTER = "pretrained/pmc_heuristic.pt"


class _Policy:
    """A scripted team with the ``device`` a model has."""

    device = torch.device("cpu")

    def __init__(self, team) -> None:
        self.team = team

    def predict(self, *args, **kwargs):
        return self.team.predict(*args, **kwargs)

    def seed_copies(self, seeds) -> None:
        self.team.seed_copies(seeds)


def test_several_evaders_score_each_evaders_view_against_its_own_position_while_in_the_game():
    env_kwargs = {"n_evaders": 2}
    config = FugitiveConfig.from_kwargs(**env_kwargs)
    layout = ObservationLayout.for_config(config)
    filt = load_filter(FILTER, expected_layout=layout.single_evader_layout())
    episodes, mean_ll = evaluate_filter_episodes(
        _Policy(make_team("heuristic", config, 1)), filt, 1, 7, env_kwargs
    )
    # the same episode again, scored by hand evader by evader
    lls = []

    def score(obs, infos):
        for e in range(2):
            rows = [i for i, info in enumerate(infos) if info["evader_in_game"][e]]
            if rows:
                pos = np.stack([infos[i]["evader_position"][e] for i in rows]) / config.map_size
                with torch.no_grad():
                    m = filt(torch.as_tensor(layout.single_evader_view(obs[rows], e), dtype=torch.float32))
                    lls.extend(log_likelihood(m, torch.as_tensor(pos, dtype=torch.float32)).tolist())

    again = evaluate_policy_episodes(
        make_team("heuristic", config, 1), 1, 7, env_kwargs, progress=False, on_step=score
    )
    assert again == episodes
    np.testing.assert_allclose(mean_ll, np.mean(lls), rtol=1e-6)
    assert np.isfinite(mean_ll)
