import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from precondrl.agents.her_energy import EnergyHerReplayBuffer, trajectory_energy  # noqa: E402
from precondrl.agents.sac_her import SACHERAgent, SACHERConfig  # noqa: E402
from precondrl.domains.fetch import make_env  # noqa: E402

REST = np.tile([1.3, 0.7, 0.425], (6, 1))


def _lift(dz: float) -> np.ndarray:
    pos = REST.copy()
    pos[:, 2] += np.linspace(0.0, dz, len(pos))
    return pos


def _push(dx: float) -> np.ndarray:
    pos = REST.copy()
    pos[:, 0] += np.linspace(0.0, dx, len(pos))
    return pos


def test_trajectory_energy_ranks_rest_below_push_below_lift_and_clips():
    rest, push, lift = (trajectory_energy(p, dt=0.04, clip=0.5) for p in (REST, _push(0.05), _lift(0.05)))
    assert rest == 0.0 and 0.0 < push < lift
    assert trajectory_energy(_lift(0.05), dt=0.04, clip=0.5) == pytest.approx(9.81 * 0.05 + 0.5 * (0.01 / 0.04) ** 2)
    assert trajectory_energy(_lift(1.0), dt=0.04, clip=0.1) == pytest.approx(0.1 * 5)  # 5 transitions, each capped
    assert trajectory_energy(_lift(-0.05), dt=0.04, clip=0.5) == 0.0  # a falling cube loses potential energy: no gain


def _buffer(seed: int = 0, **kw) -> EnergyHerReplayBuffer:
    venv = DummyVecEnv([lambda: make_env("baseline")])
    return EnergyHerReplayBuffer(200, venv.observation_space, venv.action_space, env=venv, n_sampled_goal=4,
                                 priority_seed=seed, **kw)


def _add_episode(buf: EnergyHerReplayBuffer, marker: float, cube: np.ndarray) -> None:
    space = buf.observation_space
    for t in range(len(cube) - 1):
        obs, nxt = ({k: np.zeros((1, *s.shape), dtype=np.float32) for k, s in space.spaces.items()} for _ in range(2))
        obs["observation"][0, 0] = nxt["observation"][0, 0] = marker
        obs["achieved_goal"][0], nxt["achieved_goal"][0] = cube[t], cube[t + 1]
        obs["desired_goal"][0] = nxt["desired_goal"][0] = cube[0] + 0.1
        done = np.array([t == len(cube) - 2])
        buf.add(obs, nxt, np.zeros((1, 4), np.float32), np.zeros(1), done, [{"TimeLimit.truncated": bool(done[0])}])


def _filled(*cubes: np.ndarray, seed: int = 0, **kw) -> EnergyHerReplayBuffer:
    """A buffer holding one episode per cube trajectory, episode i marked i in observation[0]."""
    buf = _buffer(seed, **kw)
    for marker, cube in enumerate(cubes):
        _add_episode(buf, float(marker), cube)
    return buf


def _markers(buf: EnergyHerReplayBuffer, n: int = 2000) -> np.ndarray:
    return buf.sample(n).observations["observation"][:, 0].numpy()


def test_episodes_are_replayed_in_proportion_to_their_energy():
    buf = _filled(REST, _push(0.05), _lift(0.05))
    e = buf.episode_energy[:15, 0].reshape(3, 5)
    assert np.all(e == e[:, :1]) and e[0, 0] == 0.0 and 0 < e[1, 0] < e[2, 0]  # one energy per episode
    w = buf.transition_weights()
    assert w.shape == (15, 1) and w.sum() == pytest.approx(1.0) and np.all(w[:5] == 0)  # the filled rows only
    seen = _markers(buf)
    assert 0.0 not in seen  # a cube at rest is never replayed once some episode moved it
    share = np.mean(seen == 2.0)
    expected = e[2, 0] ** (1 / 1.01) / (e[1, 0] ** (1 / 1.01) + e[2, 0] ** (1 / 1.01))
    assert share == pytest.approx(expected, abs=0.04)
    again = (_filled(REST, _push(0.05), _lift(0.05), seed=0) for _ in range(2))
    assert np.array_equal(*(_markers(b) for b in again))  # seeded


def test_rank_prioritisation_weighs_episodes_by_the_rank_of_their_energy():
    buf = _filled(REST, _push(0.05), _lift(0.05), _lift(0.05), energy_rank=True)
    w = buf.transition_weights()[:, 0].reshape(4, 5)
    # dense ranks 0 (rest), 1 (push), 2 (both lifts): the energy's order, not its size
    assert np.all(w[0] == 0) and np.allclose(w[2] / w[1], 2 ** (1 / 1.01)) and np.allclose(w[2], w[3])


def test_without_any_moving_episode_sampling_is_uniform_and_needs_a_finished_episode():
    with pytest.raises(RuntimeError, match="learning_starts"):
        _filled().transition_weights()
    buf = _filled(REST, REST)
    assert set(np.unique(_markers(buf, 500))) == {0.0, 1.0}


@pytest.mark.parametrize("bad", [{"energy_clip": 0.0}, {"energy_temperature": -1.0}, {"energy_dt": 0.0}])
def test_bad_energy_settings_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        _buffer(**bad)


@pytest.mark.expensive
def test_her_priority_is_validated_and_trains_and_resumes_end_to_end(tmp_path):  # sb3; sbx calls the same sample()
    with pytest.raises(ValueError, match="her_priority"):
        SACHERConfig(her_priority="td")
    assert SACHERConfig(her_priority="energy_rank").her_priority == "energy_rank"
    tiny = dict(total_steps=300, learning_starts=100, batch_size=32, net_arch=(32, 32), buffer_size=2000,
                eval_every=10**9, checkpoint_every=10**9, random_eps=1.0, her_priority="energy")
    agent = SACHERAgent(lambda: make_env("baseline"), SACHERConfig(**tiny))
    agent.learn(tmp_path / "run")
    buf = agent.model.replay_buffer
    assert isinstance(buf, EnergyHerReplayBuffer)
    moved = [trajectory_energy(np.concatenate([buf.observations["achieved_goal"][s:s + 1, 0],
                                               buf.next_observations["achieved_goal"][s:s + 50, 0]]),
                               dt=0.04, clip=0.5) for s in (0, 50, 100)]
    assert np.allclose(buf.episode_energy[[0, 50, 100], 0], moved) and max(moved) > 0.1  # seed 0 moved the cube once
    resumed = SACHERAgent(lambda: make_env("baseline"), SACHERConfig(**{**tiny, "total_steps": 400}))
    resumed.learn(tmp_path / "run", resume=True)
    assert isinstance(resumed.model.replay_buffer, EnergyHerReplayBuffer) and resumed.model.num_timesteps == 400
    # the buffer holds 300 (the first run's length): the resumed steps overwrote 0-99, the rest is the pickle's
    assert np.array_equal(resumed.model.replay_buffer.episode_energy[100:], buf.episode_energy[100:])
