import importlib.util
import json

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from precondrl.agents.sac_her import ACTION_LOG, SACHERAgent, SACHERConfig, evaluate_success, export_action_log  # noqa: E402
from precondrl.core.errors import CheckpointError  # noqa: E402
from precondrl.domains.fetch import make_env  # noqa: E402

TINY = dict(total_steps=300, learning_starts=100, batch_size=32, net_arch=(32, 32), buffer_size=2000,
            eval_every=200, eval_episodes=2, checkpoint_every=10**9)


BACKENDS = ["sb3", pytest.param("sbx", marks=pytest.mark.skipif(importlib.util.find_spec("sbx") is None,
                                                                 reason="sbx-rl not installed"))]


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_tiny_sac_her_with_se_trains_end_to_end(tmp_path, backend):
    agent = SACHERAgent(lambda: make_env("se"), SACHERConfig(**TINY, backend=backend), {"sv_probe": lambda: make_env("se")})
    rows = agent.learn(tmp_path / "run")
    assert agent.model.action_space.shape == (3,)  # the policy only moves; the BN sets the gripper
    assert rows and 0.0 <= rows[0]["success_eval"] <= 1.0 and "success_eval_sv_probe" in rows[0]
    assert rows[0]["trace_counts"]["slot_fire_ungrounded"] == 0
    buf = agent.model.replay_buffer
    assert buf.actions.shape[-1] == 3  # the buffer holds the policy's own 3-D actions
    assert (tmp_path / "run" / "checkpoint.zip").exists()
    ev = evaluate_success(agent.model, lambda: make_env("se"), 3, seed=5)
    assert len(ev["success"]) == 3 and set(ev["success"]) <= {0, 1} and ev["success_rate"] == np.mean(ev["success"])
    resumed = SACHERAgent(lambda: make_env("se"), SACHERConfig(**{**TINY, "total_steps": 400, "backend": backend}))
    resumed.learn(tmp_path / "run", resume=True)
    assert resumed.model.num_timesteps == 400


def _kill_after_each_checkpoint(monkeypatch):
    save = SACHERAgent.save_checkpoint

    def save_then_stop(self):
        save(self)
        raise KeyboardInterrupt

    monkeypatch.setattr(SACHERAgent, "save_checkpoint", save_then_stop)


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_an_interrupted_run_resumes_from_its_action_log_alone(tmp_path, monkeypatch, backend):
    cfg = SACHERConfig(**{**TINY, "total_steps": 400, "checkpoint_every": 320, "eval_every": 10**9,
                          "random_eps": 0.3, "backend": backend})
    _kill_after_each_checkpoint(monkeypatch)  # the run is killed right after its 320-step checkpoint, mid-episode
    agent = SACHERAgent(lambda: make_env("se"), cfg)
    with pytest.raises(KeyboardInterrupt):
        agent.learn(tmp_path / "run")
    monkeypatch.undo()
    run = tmp_path / "run"
    assert (run / ACTION_LOG).stat().st_size * 10 < (run / "replay_buffer.pkl").stat().st_size
    with np.load(run / ACTION_LOG) as saved:
        logged = saved["actions"].copy(), str(saved["digest"])
    (run / ACTION_LOG).unlink()  # as for a checkpoint saved before action logs existed
    with np.load(export_action_log(run)) as exported:
        assert np.array_equal(exported["actions"], logged[0]) and str(exported["digest"]) == logged[1]
    (run / "replay_buffer.pkl").unlink()
    resumed = SACHERAgent(lambda: make_env("se"), cfg)
    resumed.learn(run, resume=True)
    old, new = agent.model.replay_buffer, resumed.model.replay_buffer
    n = old.pos  # 319: the checkpoint was taken inside step 320, before it was stored
    assert n == 319 and resumed.model.num_timesteps == 400
    for part in ("observations", "next_observations"):
        for key in getattr(old, part):
            assert np.array_equal(getattr(new, part)[key][:n], getattr(old, part)[key][:n])
    for name in ("actions", "rewards", "dones", "timeouts", "ep_start"):
        assert np.array_equal(getattr(new, name)[:n], getattr(old, name)[:n])
    # training went on from the env state the replay ended in: the same episode, no reset
    assert np.array_equal(new.observations["observation"][n], new.next_observations["observation"][n - 1])
    assert new.ep_start[n, 0] == 300


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_an_action_log_replays_the_env_resets_of_earlier_resumes_from_the_pickle(tmp_path, monkeypatch, backend):
    cfg = SACHERConfig(**{**TINY, "total_steps": 800, "checkpoint_every": 320, "eval_every": 10**9,
                          "random_eps": 0.3, "backend": backend})
    _kill_after_each_checkpoint(monkeypatch)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):  # killed at 320 (buffer position 319, mid-episode) ...
        SACHERAgent(lambda: make_env("se"), cfg).learn(run)
    second = SACHERAgent(lambda: make_env("se"), cfg)
    with pytest.raises(KeyboardInterrupt):  # ... resumed from the pickle (the env resets) and killed at 640
        second.learn(run, resume=True)
    monkeypatch.undo()
    with np.load(run / ACTION_LOG) as saved:
        assert saved["resets"].tolist() == [319]
    (run / "replay_buffer.pkl").unlink()
    third = SACHERAgent(lambda: make_env("se"), cfg)
    third.learn(run, resume=True)  # the replay cuts the episode and resets at 319 too, or the digest fails
    old, new = second.model.replay_buffer, third.model.replay_buffer
    n = old.pos  # 638: two checkpoints, each inside a step that was not stored
    assert n == 638 and third.model.num_timesteps == 800
    for key in old.observations:
        assert np.array_equal(new.observations[key][:n], old.observations[key][:n])
    for name in ("actions", "dones", "timeouts", "ep_start"):
        assert np.array_equal(getattr(new, name)[:n], getattr(old, name)[:n])


@pytest.mark.expensive
def test_a_tampered_or_mismatched_action_log_is_refused(tmp_path):
    cfg = SACHERConfig(**{**TINY, "total_steps": 150, "eval_every": 10**9})
    SACHERAgent(lambda: make_env("se"), cfg).learn(tmp_path / "run")
    run = tmp_path / "run"
    (run / "replay_buffer.pkl").unlink()
    with np.load(run / ACTION_LOG) as data:
        actions, digest, fingerprint = data["actions"].copy(), data["digest"], data["fingerprint"]
    np.savez_compressed(run / ACTION_LOG, actions=actions[..., :2], digest=digest)  # another run's log
    with pytest.raises(CheckpointError, match="shape"):
        SACHERAgent(lambda: make_env("se"), cfg).learn(run, resume=True)
    # the same trajectories with other last bits (another CPU): the digest differs, the fingerprint agrees
    np.savez_compressed(run / ACTION_LOG, actions=actions, digest=np.array("0" * 64), fingerprint=fingerprint)
    SACHERAgent(lambda: make_env("se"), cfg).learn(run, resume=True)
    check = json.loads((run / "replay_check.json").read_text())
    assert check["digest_equal"] is False and check["max_observation_drift"] < 1e-6
    (run / "replay_buffer.pkl").unlink()
    actions[100, 0, 2] = -actions[100, 0, 2]
    np.savez_compressed(run / ACTION_LOG, actions=actions, digest=digest, fingerprint=fingerprint)
    with pytest.raises(CheckpointError, match="observations up to"):
        SACHERAgent(lambda: make_env("se"), cfg).learn(run, resume=True)
    np.savez_compressed(run / ACTION_LOG, actions=actions, digest=digest)  # a log from before fingerprints
    with pytest.raises(CheckpointError, match="without a fingerprint"):
        SACHERAgent(lambda: make_env("se"), cfg).learn(run, resume=True)
    (run / ACTION_LOG).write_bytes(b"not an npz")
    with pytest.raises(CheckpointError, match="corrupt"):
        SACHERAgent(lambda: make_env("se"), cfg).learn(run, resume=True)


@pytest.mark.expensive
@pytest.mark.parametrize("algo", ["sac", "tqc"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_replay_buffer_stores_the_executed_gripper_value(backend, algo):
    # a 4-D policy whose gripper the verifier overrides during training: the buffer must hold what ran
    cfg = SACHERConfig(**{**TINY, "total_steps": 150, "eval_every": 10**9, "backend": backend, "algo": algo})
    agent = SACHERAgent(lambda: make_env("sv"), cfg)
    agent.learn()
    buf = agent.model.replay_buffer
    n = buf.pos if not buf.full else buf.buffer_size
    grip = buf.actions[:n, 0, 3]
    assert n >= 150 and set(np.round(grip, 3)) <= {-1.0, 1.0}  # only the gate's values, never a sampled one


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="backend"):
        SACHERConfig(backend="tf")
    with pytest.raises(ValueError, match="random_eps"):
        SACHERConfig(random_eps=1.5)
    with pytest.raises(ValueError, match="random_hold"):
        SACHERConfig(random_hold=0)
    with pytest.raises(ValueError, match="policy_ema"):
        SACHERConfig(policy_ema=1.0)
    with pytest.raises(ValueError, match="algo"):
        SACHERConfig(algo="ddpg")
    with pytest.raises(ValueError, match="backend='sbx'"):
        SACHERConfig(algo="tqc", backend="sb3", critic_layer_norm=True)


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_tqc_resumes_as_tqc(tmp_path, backend):  # its executed actions: test_replay_buffer_stores_the_executed_...
    cfg = SACHERConfig(**{**TINY, "total_steps": 150, "eval_every": 10**9, "backend": backend, "algo": "tqc"})
    agent = SACHERAgent(lambda: make_env("sv"), cfg)
    agent.learn(tmp_path / "run")
    assert "TQC" in type(agent.model).__name__
    resumed = SACHERAgent(lambda: make_env("sv"), SACHERConfig(**{**cfg.__dict__, "total_steps": 200}))
    resumed.learn(tmp_path / "run", resume=True)
    assert "TQC" in type(resumed.model).__name__ and resumed.model.num_timesteps == 200


def _layer_norms(model):
    """(critic, actor) LayerNorm counts of a SAC model of either backend."""
    if hasattr(model.policy, "qf_state"):  # sbx: flax parameter trees
        import jax

        def count(tree):
            return sum("LayerNorm" in str(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0])

        return count(model.policy.qf_state.params), count(model.policy.actor_state.params)
    from torch import nn

    def count(module):
        return sum(isinstance(m, nn.LayerNorm) for m in module.modules())

    return count(model.critic) + count(model.critic_target), count(model.actor)


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_critic_layer_norm_puts_layernorm_in_the_critics_only(tmp_path, backend):
    base = {**TINY, "total_steps": 150, "eval_every": 10**9, "backend": backend}
    agent = SACHERAgent(lambda: make_env("se"), SACHERConfig(**base, critic_layer_norm=True))
    agent.learn(tmp_path / "run")
    critic_ln, actor_ln = _layer_norms(agent.model)
    assert critic_ln > 0 and actor_ln == 0
    plain = SACHERAgent(lambda: make_env("se"), SACHERConfig(**base))
    plain.learn()
    assert _layer_norms(plain.model) == (0, 0)
    resumed = SACHERAgent(lambda: make_env("se"), SACHERConfig(**{**base, "total_steps": 200, "critic_layer_norm": True}))
    resumed.learn(tmp_path / "run", resume=True)  # the checkpoint round-trips the LayerNorm critics
    assert _layer_norms(resumed.model) == (critic_ln, 0) and resumed.model.num_timesteps == 200


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_random_actions_are_seeded_and_stored(backend):
    cfg = SACHERConfig(**{**TINY, "total_steps": 150, "eval_every": 10**9, "random_eps": 1.0, "backend": backend})
    agent = SACHERAgent(lambda: make_env("baseline"), cfg)
    agent.learn()
    replica = np.random.default_rng([cfg.seed, 1])
    expected = []
    for _ in range(150):  # every action (warm-up included) is a draw from the model's own generator
        replica.random(1)
        expected.append(replica.uniform(-1.0, 1.0, size=(1, 4)))
    stored = agent.model.replay_buffer.actions[:150]
    assert np.allclose(stored, np.stack(expected).astype(np.float32))


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_held_random_actions_run_in_seeded_segments_that_end_with_the_episode(backend):
    hold = 4
    cfg = SACHERConfig(**{**TINY, "total_steps": 150, "eval_every": 10**9, "random_eps": 1.0,
                          "random_hold": hold, "backend": backend})
    agent = SACHERAgent(lambda: make_env("baseline"), cfg)
    agent.learn()
    replica = np.random.default_rng([cfg.seed, 1])
    expected, left, current = [], 0, None
    for step in range(150):
        replica.random(1)  # the eps draw happens every step, held or not
        if left > 0:
            left -= 1
        else:
            current = replica.uniform(-1.0, 1.0, size=(1, 4))
            left = int(replica.integers(1, hold + 1, size=1)[0]) - 1
        expected.append(current)
        if (step + 1) % 50 == 0:  # Fetch episodes are 50 steps: the segment ends with the episode
            left = 0
    stored = agent.model.replay_buffer.actions[:150]
    assert np.allclose(stored, np.stack(expected).astype(np.float32))
    runs = 1 + np.count_nonzero(np.any(np.diff(stored[:, 0], axis=0) != 0, axis=1))
    assert 150 / hold < runs < 150  # held segments, of mean length (1 + hold) / 2


@pytest.mark.expensive
def test_normalized_observations_are_checkpointed_and_used_at_evaluation(tmp_path):
    cfg = SACHERConfig(**{**TINY, "normalize_obs": True})
    agent = SACHERAgent(lambda: make_env("baseline"), cfg)
    agent.learn(tmp_path / "run")
    assert agent.obs_norm is not None and agent.model.get_vec_normalize_env() is agent.obs_norm
    buf = agent.model.replay_buffer
    assert np.abs(buf.observations["observation"][:100]).max() > 1.0  # the buffer keeps raw observations
    mean = agent.obs_norm.obs_rms["observation"].mean.copy()
    assert (tmp_path / "run" / "vecnormalize.pkl").exists()
    obs, _ = make_env("baseline").reset(seed=3)
    before = agent.act(obs)
    loaded = SACHERAgent(lambda: make_env("baseline"), cfg)
    loaded.load(tmp_path / "run" / "checkpoint.zip")
    np.testing.assert_allclose(loaded.obs_norm.obs_rms["observation"].mean, mean)
    np.testing.assert_allclose(loaded.act(obs), before, atol=1e-6)  # same statistics, same deterministic action
    (tmp_path / "run" / "vecnormalize.pkl").unlink()
    with pytest.raises(CheckpointError, match="vecnormalize"):
        SACHERAgent(lambda: make_env("baseline"), cfg).load(tmp_path / "run" / "checkpoint.zip")


@pytest.mark.expensive
@pytest.mark.parametrize("backend", BACKENDS)
def test_policy_average_is_evaluated_saved_and_leaves_training_unchanged(tmp_path, backend):
    cfg = SACHERConfig(**{**TINY, "backend": backend, "policy_ema": 0.9})
    agent = SACHERAgent(lambda: make_env("se"), cfg)
    rows = agent.learn(tmp_path / "run")
    plain = SACHERAgent(lambda: make_env("se"), SACHERConfig(**{**TINY, "backend": backend}))
    plain_rows = plain.learn()
    n = agent.model.replay_buffer.pos
    # the average is only evaluated: same seed, same experience
    np.testing.assert_array_equal(agent.model.replay_buffer.actions[:n], plain.model.replay_buffer.actions[:n])
    assert "success_eval_raw" in rows[0] and "success_eval_raw" not in plain_rows[0]
    model = agent.model
    live = model._actor_weights()
    assert any(not np.allclose(e, w) for e, w in zip(model.ema_params, live, strict=True))
    obs, _ = make_env("se").reset(seed=5)
    raw_action, _ = model.predict(obs, deterministic=True)
    with model.averaged_actor():
        averaged_action, _ = model.predict(obs, deterministic=True)
    assert not np.allclose(raw_action, averaged_action)
    assert all(np.array_equal(a, b) for a, b in zip(model._actor_weights(), live, strict=True))  # live weights restored
    np.testing.assert_allclose(agent.act(obs), averaged_action, atol=1e-6)
    loaded = SACHERAgent(lambda: make_env("se"), cfg)
    loaded.load(tmp_path / "run" / "checkpoint.zip")
    np.testing.assert_allclose(loaded.act(obs), averaged_action, atol=1e-6)  # the average is checkpointed
