"""Only where smacv2 imports: the real SMACv2 wrapper built from each task has the simulator's sizes.

StarCraft2Env's constructor does not start StarCraft II, so this needs smacv2 and pysc2 but no game.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION", "python")  # pysc2 vs a recent protobuf
pytest.importorskip("smacv2.env.starcraft2.wrapper",
                    reason="smacv2 is not installed (pip install 'trama-cli[sc2]'); the real-class check is skipped")

from trama_cli.envs import make_env  # noqa: E402
from trama_cli.envs.sc2.capability import env_args  # noqa: E402
from trama_cli.envs.sc2.distributions import smacv2_wrapper  # noqa: E402
from trama_cli.tasks import TASKS  # noqa: E402

KEYS = ("obs_shape", "state_shape", "n_actions", "n_agents", "episode_limit", "agent_features", "enemy_features")


@pytest.mark.parametrize("name", sorted(TASKS))
def test_the_real_class_has_the_simulators_obs_state_and_action_sizes(name):
    task = TASKS[name]
    wrapper = smacv2_wrapper(**env_args(task), seed=0)
    real = wrapper.get_env_info()
    sim = make_env(task, 1, 0).env_info
    assert {k: real[k] for k in KEYS} == {k: sim[k] for k in KEYS}
    assert wrapper.get_obs_size() == task.obs_shape and wrapper.get_state_size() == task.state_shape
    assert wrapper.get_total_actions() == task.n_actions
