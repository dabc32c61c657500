import gymnasium as gym
import numpy as np
import pytest
import torch
from toys import PICKUP, TOGGLE, KeyDoorLine, key_door_bn

from precondrl import CheckpointError, EmptyMaskError, Enforcer, MemoryTracer, Observer, PreconditionFeatures
from precondrl.agents.ppo_rnd import PPORND, PPORNDConfig, SLSpec, coupled_sample, masked_logits
from precondrl.placements.wrappers import verifier_masks

TINY = dict(n_envs=4, n_steps=64, epochs=4, minibatches=2, hidden=32, rnd_hidden=32, rnd_out=16, lr=1e-3,
            anneal_lr=False)


def se_env():
    return Enforcer(KeyDoorLine(max_steps=30), key_door_bn())


def test_masked_logits_and_empty_mask():
    logits = torch.zeros(2, 3)
    out = masked_logits(logits, torch.tensor([[True, False, True], [False, False, True]]))
    assert torch.softmax(out, -1)[1].tolist() == pytest.approx([0.0, 0.0, 1.0])
    with pytest.raises(EmptyMaskError, match="row 1"):
        masked_logits(logits, torch.tensor([[True, False, False], [False, False, False]]))


def test_coupled_sample_is_the_masked_distribution_and_keeps_legal_draws():
    rng = np.random.default_rng(0)
    probs = np.tile([0.1, 0.6, 0.2, 0.1], (100_000, 1))
    legal = np.tile([True, False, True, True], (100_000, 1))
    u = rng.random((100_000, 2))
    free, masked = coupled_sample(probs, u), coupled_sample(probs, u, legal)
    assert not masked[~legal[np.arange(len(masked)), masked]].size  # never an illegal action
    np.testing.assert_allclose(np.bincount(masked, minlength=4) / len(masked), [0.25, 0, 0.5, 0.25], atol=0.01)
    np.testing.assert_allclose(np.bincount(free, minlength=4) / len(free), probs[0], atol=0.01)
    kept = legal[np.arange(len(free)), free]
    assert (masked[kept] == free[kept]).all()  # the mask only changes the steps where it binds
    # a legal action whose probability underflowed to 0 is still drawn, uniformly among such
    assert coupled_sample(np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.6]]), np.array([[False, True, True]])) == [2]
    with pytest.raises(EmptyMaskError, match="row 0"):
        coupled_sample(probs[:1], u[:1], np.zeros((1, 4), dtype=bool))


def test_under_sv_a_blocked_draw_falls_back_to_a_non_structural_action():
    bn = key_door_bn()  # 0 left, 1 right (nav), 2 pickup, 3 toggle (structural), 4 noop (inert)
    rng = np.random.default_rng(1)
    n = 20_000
    probs = rng.dirichlet(np.ones(5), size=n)
    legal = np.ones((n, 5), dtype=bool)
    legal[:, 2:] = rng.random((n, 3)) < 0.5  # random structural legality; inert is never "legal"
    legal[:, 4] = False
    kept, fallback = verifier_masks(bn, legal)
    u = rng.random((n, 2))
    free, sv = coupled_sample(probs, u), coupled_sample(probs, u, kept, fallback)
    blocked = bn.structural_mask[free] & ~legal[np.arange(n), free]
    assert blocked.any() and (~blocked).any()
    assert (sv[~blocked] == free[~blocked]).all()  # everything SV lets through is the policy's own draw
    assert not bn.structural_mask[sv[blocked]].any()  # a blocked draw never becomes another structural action
    agent = PPORND(lambda: Observer(KeyDoorLine(), bn), PPORNDConfig(total_steps=256, seed=0, **TINY))
    obs = np.zeros((n, 3), dtype=np.float32)
    det = agent.act(obs[:50], kept[:50], deterministic=True, fallback=fallback[:50])
    assert all(kept[i, a] for i, a in enumerate(det))


@pytest.mark.expensive
def test_tiny_se_training_learns():
    agent = PPORND(se_env, PPORNDConfig(total_steps=12_800, seed=0, **TINY))
    rows = agent.learn()
    first = np.mean([r["success_recent"] for r in rows[:3]])
    last = rows[-1]["success_recent"]
    assert last >= 0.9 and last > first + 0.2, (first, last)
    assert rows[-1]["per_episode_autofired"] >= 1.9  # pickup and toggle fired by the BN
    assert rows[-1]["per_episode_illegal"] == 0


def test_masks_are_stored_and_reapplied():
    tracer = MemoryTracer()
    agent = PPORND(lambda: Observer(KeyDoorLine(max_steps=30), key_door_bn(), tracer=tracer),
                   PPORNDConfig(total_steps=2048, seed=1, masked=True, **TINY))
    rows = agent.learn()
    assert rows and all(np.isfinite(r["pg_loss"]) for r in rows)
    counts = tracer.counts()
    assert counts["illegal"] == 0 and counts["fired"] > 0  # masked sampling never picks an illegal action
    # the update re-applied the stored masks: masked-out actions keep (numerically) zero probability
    obs = np.array([[0.0, 0.0, 0.0]], np.float32)  # at 0: pickup and toggle illegal
    logits = agent.net(torch.as_tensor(obs))[0]
    mask = torch.as_tensor(key_door_bn().evaluate(obs[0]).action_mask[None].copy())
    probs = torch.softmax(masked_logits(logits, mask), -1)[0]
    assert probs[PICKUP] < 1e-6 and probs[TOGGLE] < 1e-6


def _sl_env():
    return gym.wrappers.FlattenObservation(PreconditionFeatures(Observer(KeyDoorLine(max_steps=30), key_door_bn())))


@pytest.mark.expensive
def test_sl_head_learns_the_bn_labels():
    bn = key_door_bn()
    sl = SLSpec(bn, tail=bn.feature_dim + bn.n_subgoals + 1)
    agent = PPORND(_sl_env, PPORNDConfig(total_steps=8192, seed=0, sl_lambda=1.0, **TINY), sl=sl)
    rows = agent.learn()
    assert rows[-1]["sl_loss"] < 0.3 * rows[0]["sl_loss"]
    assert rows[-1]["per_episode_illegal"] < rows[0]["per_episode_illegal"] + 1e-9
    # the learnt head reproduces the rule: at the key with empty hands -> pickup_key (label 1)
    env = _sl_env()
    obs, _ = env.reset(seed=0)
    for _ in range(2):
        obs, *_ = env.step(1)
    acts = agent.act(obs[None], deterministic=True)
    assert acts.tolist() == [PICKUP]


def test_sl_needs_the_full_action_space():
    bn = key_door_bn()
    with pytest.raises(ValueError, match="Observer"):
        PPORND(se_env, PPORNDConfig(**TINY), sl=SLSpec(bn, tail=3))


def test_checkpoint_resume_and_errors(tmp_path):
    run = tmp_path / "run"
    a = PPORND(se_env, PPORNDConfig(total_steps=512, seed=0, checkpoint_every=1, **TINY))
    a.learn(run)
    assert (run / "checkpoint.pt").exists() and a.global_step == 512
    with (run / "metrics.jsonl").open("a") as fh:  # a row logged after the checkpoint, then interrupted
        fh.write('{"global_step": 99999}\n')
    b = PPORND(se_env, PPORNDConfig(total_steps=1024, seed=0, checkpoint_every=1, **TINY))
    rows = b.learn(run, resume=True)
    assert b.global_step == 1024 and rows[0]["global_step"] == 768
    import json

    steps = [json.loads(x)["global_step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and 99999 not in steps and steps[-1] == 1024
    for k, v in a.net.state_dict().items():  # b started from a's weights, then trained on
        assert v.shape == b.net.state_dict()[k].shape
    with pytest.raises(CheckpointError, match="does not exist"):
        PPORND(se_env, PPORNDConfig(**TINY)).learn(tmp_path / "nothing", resume=True)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        PPORND(se_env, PPORNDConfig(**TINY)).learn(tmp_path / "bad", resume=True)


def test_checkpoint_every_counts_updates_and_warns_when_it_looks_like_env_steps(tmp_path):
    with pytest.raises(ValueError, match="checkpoint_every counts PPO updates"):
        PPORNDConfig(checkpoint_every=0)
    a = PPORND(se_env, PPORNDConfig(total_steps=512, seed=0, checkpoint_every=100_000, **TINY))
    with pytest.warns(UserWarning, match=r"checkpoints only at the end.*checkpoint_every=K // 256"):
        a.learn(tmp_path / "run")
    assert (tmp_path / "run" / "checkpoint.pt").exists()  # still written once, at the end


def test_needs_flat_box_observations():
    with pytest.raises(ValueError, match="FlatObservation"):
        PPORND(lambda: PreconditionFeatures(Enforcer(KeyDoorLine(), key_door_bn())), PPORNDConfig(**TINY))


@pytest.mark.expensive
def test_async_rollouts_learn_and_are_reproducible():
    cfg = dict(total_steps=12_800, seed=0, async_rollout=True, **TINY)
    rows = PPORND(se_env, PPORNDConfig(**cfg)).learn()
    assert rows[-1]["success_recent"] >= 0.9, rows[-1]
    assert rows[-1]["per_episode_illegal"] == 0
    again = PPORND(se_env, PPORNDConfig(**{**cfg, "total_steps": 2048})).learn()
    keys = ("global_step", "episodes", "success_recent", "pg_loss", "v_loss")
    assert [[r[k] for k in keys] for r in again] == [[r[k] for k in keys] for r in rows[:len(again)]]


class _Explodes(gym.Wrapper):
    def step(self, action):
        raise ValueError("env exploded")


def test_async_worker_errors_reach_the_learner():
    with pytest.raises(RuntimeError, match="env exploded"):
        PPORND(lambda: _Explodes(se_env()), PPORNDConfig(total_steps=1024, async_rollout=True, **TINY)).learn()


@pytest.mark.expensive
@pytest.mark.parametrize("async_rollout", [False, True])
def test_an_interrupted_run_resumed_from_its_checkpoint_is_the_uninterrupted_run(tmp_path, async_rollout):
    import json

    cfg = dict(total_steps=256 * 10, seed=0, checkpoint_every=3, async_rollout=async_rollout, **TINY)
    full = PPORND(se_env, PPORNDConfig(**cfg))
    full.learn(tmp_path / "full")

    class Killed(Exception):
        pass

    def kill_at_update_7(row):  # after update 7's row is logged, one update past the checkpoint at 6
        if row["update"] == 7:
            raise Killed

    with pytest.raises(Killed):
        PPORND(se_env, PPORNDConfig(**cfg)).learn(tmp_path / "cut", callback=kill_at_update_7)
    resumed = PPORND(se_env, PPORNDConfig(**cfg))
    rows = resumed.learn(tmp_path / "cut", resume=True)
    assert [r["update"] for r in rows] == [7, 8, 9, 10]  # the rows logged after the checkpoint are redone
    for k, v in full.net.state_dict().items():
        assert torch.equal(v, resumed.net.state_dict()[k]), k
    for k, v in full.rnd_pred.state_dict().items():
        assert torch.equal(v, resumed.rnd_pred.state_dict()[k]), k

    def metrics(run):
        timing = {"time/sps", "time/rollout_s", "time/update_s"}
        return [json.dumps({k: v for k, v in json.loads(line).items() if k not in timing})
                for line in (run / "metrics.jsonl").read_text().splitlines()]

    assert metrics(tmp_path / "full") == metrics(tmp_path / "cut")  # episodes, successes, losses: every row


def test_a_checkpoint_without_the_loop_state_still_resumes_on_fresh_env_seeds(tmp_path):
    a = PPORND(se_env, PPORNDConfig(total_steps=512, seed=0, checkpoint_every=1, **TINY))
    a.learn(tmp_path / "run")
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    del state["loop"]  # as written before the loop's state was kept
    torch.save(state, tmp_path / "run" / "checkpoint.pt")
    b = PPORND(se_env, PPORNDConfig(total_steps=1024, seed=0, checkpoint_every=1, **TINY))
    with pytest.warns(UserWarning, match="restarts its envs on fresh seeds"):
        rows = b.learn(tmp_path / "run", resume=True)
    assert b.global_step == 1024 and [r["global_step"] for r in rows] == [768, 1024]
