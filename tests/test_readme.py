"""The README's "Declare a BN for your env" example runs as written, on a two-feature env."""

import re
from pathlib import Path

import gymnasium as gym
import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


class _Line(gym.Env):
    """obs = [pos, has_key]; the key lies at 2; actions left, right, pickup, (inert 3), noop."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(0.0, 9.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(5)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.key = 0, 0
        return np.array([self.pos, self.key], dtype=np.float32), {}

    def step(self, action):
        self.pos = int(np.clip(self.pos + (action == 1) - (action == 0), 0, 9))
        self.key |= int(action == 2 and self.pos == 2)
        return np.array([self.pos, self.key], dtype=np.float32), 0.0, False, False, {}


def test_the_declare_a_bn_example_runs(tmp_path, monkeypatch):
    block = README.read_text().split("## Declare a BN for your env", 1)[1]
    code = re.search(r"```python\n(.*?)```", block, re.S).group(1)
    monkeypatch.chdir(tmp_path)  # bn.render("bn.png") writes here
    ns = {"my_env": _Line()}
    exec(compile(code, str(README), "exec"), ns)
    bn, se = ns["bn"], ns["env"]
    assert se.action_space == gym.spaces.Discrete(2)  # as the comment says: only navigation is left
    assert (tmp_path / "bn.png").stat().st_size > 0
    # walk right: at the key, SE fires the pickup in place of the next step's navigation
    se.reset(seed=0)
    for _ in range(3):
        obs, *_ = se.step(1)
    assert obs.tolist() == [2.0, 1.0]
    assert "'at_key & ~holding' is true" in str(bn.explain(2, np.array([2.0, 0.0], dtype=np.float32)))


def test_the_fetch_section_names_an_apparatus_that_exists():
    """The Compound actions (Fetch) commands parse, and the apparatus they name is registered (not a list of flags)."""
    import shlex

    from precondrl.cli import build_parser
    from precondrl.experiments.apparatus import get_apparatus

    block = README.read_text().split("## Compound actions (Fetch)", 1)[1].split("\n## ", 1)[0]
    code = re.search(r"```bash\n(.*?)```", block, re.S).group(1)
    named = []
    for line in code.splitlines():
        words = shlex.split(line, comments=True)
        if words[:1] == ["precondrl"]:
            a = build_parser().parse_args(words[1:])
            assert not getattr(a, "set", None), line  # the apparatus by name, not its flags
            if getattr(a, "apparatus", None):
                named.append(get_apparatus(a.env, a.apparatus).name)
        elif words[:2] == ["bash", "benchmarks/fetch_variant.sh"]:
            named.append(get_apparatus("fetch-pick-place", words[2]).name)
    assert "deep-utd2-ln-ebp-rank" in named
    assert "--placement se --apparatus deep-utd2-ln-ebp-rank" in code
