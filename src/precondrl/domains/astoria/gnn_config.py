"""Hyper-parameters of the taxi's GNN + HER trainer (:class:`GNNHERConfig`, saved to ``config.json``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from precondrl.agents.goal_vin import VinBackup
from precondrl.agents.graph_tensors import GNNConfigError

__all__ = ["GNNArch", "GNNHERConfig", "GNNPlacement", "VinBackup"]

GNNPlacement = Literal["se", "sv", "sl"]
"""Where the taxi's BN enters the trainer: see :data:`GNNHERConfig.placement`."""
GNNArch = Literal["mpnn", "vin", "metric"]
"""The goal-conditioned value net: :class:`~precondrl.agents.goal_gnn.GoalGNN`, :class:`~precondrl.agents.goal_vin.GoalVIN`
or :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`."""


@dataclass
class GNNHERConfig:
    """Hyper-parameters of the taxi trainer (:class:`~precondrl.domains.astoria.gnn_trainer.GNNHERTrainer`).

    All of them are saved to the run's ``config.json``.

    Counts of "env steps" are summed over the ``n_envs`` lockstep envs; schedules keyed on them are
    checked after each lockstep round. Costs and rewards are in ``cost_unit`` metres.
    """

    placement: GNNPlacement = "se"
    """Where the BN enters: ``"se"`` two-leg trips through an Enforcer (g* picks each leg's goal), ``"sv"``
    BN-unaware training on single navigation legs of the raw env (the Verifier only at inference), ``"sl"``
    trips through an Observer with a learned head P_psi over (phi, sigma) combined with the navigation Q."""
    graph: str = "astoria"
    """Street network to train on: a bundled name (``"astoria"``, ``"astoria-zone7"``) or a path to an OSMnx
    ``.graphml`` file (``load_network``)."""
    seed: int = 0
    """Seeds the trainer's numpy generator (env seeds, exploration, replay sampling) and torch (initial weights)."""
    steps: int = 1_000_000
    """Training length in env steps, summed over the ``n_envs`` envs (>= 1); also the length the epsilon
    schedule's ``eps_fraction`` refers to."""
    hidden: int = 32
    """Width of the value net (>= 1): node states of ``mpnn`` and ``metric``, the move-cost MLP of ``vin``."""
    arch: GNNArch = "mpnn"
    """Value net: ``"mpnn"`` (:class:`~precondrl.agents.goal_gnn.GoalGNN`, recurrent message passing with a
    straight-line readout), ``"vin"`` (:class:`~precondrl.agents.goal_vin.GoalVIN`, max-plus Bellman backups over
    learned move costs) or ``"metric"`` (:class:`~precondrl.agents.metric_gnn.GoalMetricGNN`, a learned quasimetric
    between node embeddings)."""
    embed: int = 32
    """``arch="metric"`` only: dimensions of each half (asymmetric and symmetric) of the node embedding (>= 1)."""
    refine: int = 0
    """``arch="metric"`` only: goal-conditioned refinement rounds on top of the quasimetric (0: none,
    :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`; > 0: :class:`~precondrl.agents.metric_gnn.GoalRefinedMetricGNN`)."""
    lap_pe: int = 0
    """``arch="metric"`` only: the street graph's smoothest Laplacian eigenvectors added to each node's inputs
    (>= 0; 0: none), a positional encoding of where a node sits in the graph's connectivity
    (:meth:`~precondrl.agents.graph_tensors.GraphTensors.laplacian_pe`)."""
    move_head: int = 0
    """``arch="metric"`` without ``refine`` only: width of a per-move, goal-conditioned correction of Q (>= 0; 0: none;
    :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`'s ``move_head``)."""
    iterations: int = 24
    """Propagation steps per forward (>= 1): shared-layer applications of ``mpnn`` (its receptive field in
    hops), Bellman backups of ``vin`` (it stops earlier at the exact fixed point), message-passing rounds of
    ``metric``."""
    vin_backup: VinBackup = "pyg"
    """``arch="vin"`` only: ``"pyg"`` (a PyTorch Geometric ``MessagePassing`` layer over the edge list) or
    ``"gather"`` (one gather and max over the padded slot table: the same numbers, faster on CPU)."""
    grad_iterations: int = 0
    """``arch="mpnn"`` only: backpropagate through the last this many iterations, in 0..``iterations``
    (0: all); the early hops then cost a no-grad pass."""
    cost_unit: float = 100.0
    """Metres per unit of cost (> 0): the reward of a move is ``-edge_length / cost_unit``, and Q values,
    the Huber loss and ``huber_delta`` are in this unit."""
    lr: float = 1e-3
    """Adam learning rate of the value net (> 0)."""
    n_envs: int = 16
    """Envs stepped in lockstep in this process (>= 1); each acts from its goal's cached Q table."""
    horizon: int = 200
    """Env steps before an episode (a trip, or an SV leg) is truncated (>= 1)."""
    buffer_size: int = 1_000_000
    """Capacity of the HER replay in transitions (>= 1; the oldest are dropped first)."""
    learning_starts: int = 2_000
    """Transitions the replay must hold before TD updates start (>= 0; P_psi trains from its first label)."""
    train_every: int = 128
    """Env steps between training rounds (>= 1); a round runs ``updates_per_train`` TD steps (and, for SL,
    ``sl_updates_per_train`` P_psi steps). Below ``n_envs`` (one lockstep step of every env), several
    rounds run after each lockstep step: ``n_envs / train_every`` on average."""
    updates_per_train: int = 1
    """TD gradient steps per training round (>= 0)."""
    goals_per_batch: int = 8
    """Goals per TD gradient step (>= 1): each costs one online and one target forward over the graph."""
    uniform_per_goal: int = 256
    """Transitions drawn uniformly from the whole replay and added to each goal's HER segment (>= 0; valid
    because the reward depends on the goal only through termination); unused with ``sweep``."""
    her_ratio: float = 0.8
    """Probability in [0, 1] that a sampled anchor's goal is relabelled with a later achieved node of its
    episode (HER ``future``), restricted to the training endpoints."""
    return_bound: bool = True
    """Floor the TD target of a stretch that reached its goal at that stretch's observed return (moves are
    deterministic, so the return bounds ``Q*`` from below): long routes then teach in one update."""
    sweep: bool = False
    """Train each goal on every distinct move stored so far instead of ``uniform_per_goal`` random
    transitions (one forward values every node, so a full backup over the known moves is cheap)."""
    cost_loss: float = 0.0
    """``arch="vin"`` only: weight (>= 0) of a reward-model loss, the MSE of the learned move costs against the
    sampled moves' observed costs, added to the TD loss; 0 trains by the TD loss alone."""
    target_every: int = 50
    """TD gradient steps between hard syncs of the target network (>= 1)."""
    eps_start: float = 0.5
    """Epsilon-greedy exploration probability at step 0, in [0, 1]."""
    eps_end: float = 0.05
    """Exploration probability at the end of the schedule and after it, in [0, 1]."""
    eps_fraction: float = 0.3
    """Fraction in (0, 1] of ``steps`` over which epsilon falls linearly from ``eps_start`` to ``eps_end``."""
    table_refresh: int = 2_000
    """Env steps between refreshes of the acting Q tables (>= 1): the envs act from tables this stale (a
    lagged actor, one no-grad forward per goal)."""
    huber_delta: float = 1.0
    """Huber loss threshold of the TD loss, in cost units (> 0)."""
    grad_clip: float = 10.0
    """Maximum global gradient norm of a TD step (> 0)."""
    held_out_fraction: float = 0.2
    """Fraction in (0, 1) of the graph's nodes held out as evaluation endpoints, never training goals."""
    split_seed: int = 0
    """Seed of the train / held-out node split (independent of ``seed``, so seeds share one split)."""
    checkpoint_every: int = 50_000
    """Env steps between checkpoints written during training (>= 1; only with a run directory; the end of
    training always writes one)."""
    log_every: int = 10_000
    """Env steps between rows of ``metrics.jsonl`` (>= 1)."""
    sl_temperature: float = 1.0
    """``placement="sl"`` only: the navigation Q enters the joint argmax with P_psi as logits
    ``Q / sl_temperature`` (> 0; smaller trusts the Q values more)."""
    sl_lr: float = 3e-3
    """``placement="sl"`` only: Adam learning rate of the head P_psi (> 0)."""
    sl_updates_per_train: int = 4
    """``placement="sl"`` only: P_psi cross-entropy steps per training round (>= 0)."""
    sl_batch: int = 256
    """``placement="sl"`` only: minibatch size of a P_psi step (>= 1; capped by the labels stored)."""
    sl_buffer: int = 100_000
    """``placement="sl"`` only: capacity of P_psi's ring buffer of (features, BN label) pairs (>= 1)."""
    threads: int = 1
    """torch's intra-op thread count for this process (>= 1)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form JSON entries recorded in ``config.json`` (e.g. notes, tags); the trainer does not read them."""

    def validate(self) -> None:
        """Check the string options and ranges (the trainer calls it).

        Raises:
            GNNConfigError: an unknown ``placement``, ``arch`` or ``vin_backup`` (the message names the options),
                or an out-of-range value.
        """
        if self.placement not in get_args(GNNPlacement):
            raise GNNConfigError(f"placement must be 'se', 'sv' or 'sl', got {self.placement!r}")
        if self.arch not in get_args(GNNArch):
            raise GNNConfigError(f"arch must be 'mpnn' (GoalGNN), 'vin' (GoalVIN) or 'metric' (GoalMetricGNN), "
                                 f"got {self.arch!r}")
        if self.vin_backup not in get_args(VinBackup):
            raise GNNConfigError(f"vin_backup must be one of {get_args(VinBackup)}, got {self.vin_backup!r}")
        ints = ("steps", "hidden", "iterations", "n_envs", "horizon", "buffer_size", "train_every", "goals_per_batch", "target_every")
        for name in ints:
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise GNNConfigError(f"{name} must be a positive int, got {v!r}")
        if not isinstance(self.move_head, int) or self.move_head < 0 or (self.move_head and (self.arch != "metric" or self.refine)):
            raise GNNConfigError(f"move_head must be an int >= 0, and > 0 only with arch='metric' and refine=0; got "
                                 f"move_head={self.move_head!r} (arch={self.arch!r}, refine={self.refine!r})")
        if not 0.0 <= self.her_ratio <= 1.0:
            raise GNNConfigError(f"her_ratio must be in [0, 1], got {self.her_ratio!r}")
        if not (0.0 <= self.eps_end <= 1.0 and 0.0 <= self.eps_start <= 1.0 and 0.0 < self.eps_fraction <= 1.0):
            raise GNNConfigError("eps_start/eps_end must be in [0, 1] and eps_fraction in (0, 1]")
        if self.lr <= 0 or self.cost_unit <= 0:
            raise GNNConfigError("lr and cost_unit must be > 0")
