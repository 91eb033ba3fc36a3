"""Agent configurations: frozen pydantic models with the presets ``paper``, ``default``,
``authors-text`` (``authors`` is its old name, still accepted), ``authors-code`` and
``paper-best``.

``paper`` is the paper's hyperparameter table (values it does not state take the usual PPO/TD3
defaults, marked "unstated" below). ``default`` is tuned for the fastest honest path to a high
success rate on this machine; :data:`DEFAULT_DIFFERENCES` states every difference.

PPO data layout: each update collects ``rollout_steps`` steps from each of ``num_envs``
parallel episodes (all sub-envs are reset at the start of an update), i.e. ``num_envs``
episode-length sequences. The paper's "256 episodes per update, minibatches of 128" is
``num_envs=256, rollout_steps=80`` (80 = the episode limit) and ``minibatch_size=128*80`` steps.
The table's "30 SGD steps per epoch" contradicts 256/128 = 2 minibatches per epoch; we follow
batch and minibatch sizes.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from uavflow.agents.schedules import ScheduleKind
from uavflow.errors import ConfigError

PresetName = Literal["paper", "default", "authors-text", "authors-code", "paper-best",
                     "authors"]
#: Old preset names still accepted (committed runs and sweep specs name them) -> today's.
PRESET_ALIASES: dict[str, str] = {"authors": "authors-text"}


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _PPOBase(_Frozen):
    num_envs: int = Field(256, ge=1, description="parallel episodes per update")
    rollout_steps: int = Field(80, ge=1, description="steps per sub-env per update")
    minibatch_size: int = Field(10240, ge=1, description="env steps per minibatch (constant)")
    epochs: int = Field(4, ge=1)
    lr: float = Field(1e-4, gt=0)
    lr_value: float | None = Field(None, gt=0, description="learning rate of the value head "
                                   "(None: lr); the shared trunk learns at lr")
    anneal_lr: bool = False
    gamma: float = Field(0.99, gt=0, le=1)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    clip: float = Field(0.2, gt=0)
    value_coef: float = Field(0.5, ge=0, description="c_v (unstated in the paper)")
    entropy_coef: float = Field(0.0, ge=0, description="c_e (the paper's loss has none)")
    max_grad_norm: float | None = Field(0.5, gt=0, description="unstated in the paper")
    normalize_advantages: bool = True
    target_kl: float | None = Field(None, gt=0, description="stop the update's epochs once an "
                                    "epoch's mean approximate KL exceeds this (None: all)")
    complete_episodes: bool = Field(False, description="each sub-env flies exactly one episode "
                                    "per update, the steps after its end are left out (batches "
                                    "of complete episodes when rollout_steps >= max_steps)")
    reward_scale: float = Field(1.0, gt=0, description="rewards are multiplied by this")
    obs_norm: bool = Field(True, description="running mean/std normalisation of observations")
    hidden: tuple[int, int] = (64, 32)
    init_std: float = Field(0.6, gt=0, description="initial std of the Gaussian (unit actions)")
    min_std: float = Field(1e-3, gt=0)
    adam_eps: float = Field(1e-5, gt=0, description="Adam's epsilon")
    #: "authors": the bootstrap and the GAE chain are cut one step early (at the step before an
    #: episode's last, as well as at it) and a timeout ends the chain like a termination.
    gae_indexing: Literal["standard", "authors"] = "standard"
    #: The authors' padding values (reward and value -10, done 1.5) reach the GAE of the last
    #: step of every episode shorter than the batch's longest (needs complete_episodes and
    #: gae_indexing="authors").
    gae_pad_leak: bool = False
    #: "padded": the loss terms are averaged over every position of the minibatch's episodes
    #: padded to the batch's longest (valid or not), and the entropy also counts the pads'
    #: (needs complete_episodes); "valid": over the valid steps only.
    loss_mean: Literal["valid", "padded"] = "valid"
    #: "gymnasium": gymnasium's NormalizeObservation (initial count 1e-4, no clip), updated by
    #: every observation a policy acts on, evaluation included; "ours": clip at 10, frozen
    #: while evaluating.
    obs_norm_mode: Literal["ours", "gymnasium"] = "ours"
    #: "env": the Gaussian's mean and std are in env units and its sample goes to the env
    #: (and to the LSTM as the previous action) unclipped; "unit": in [-1, 1] scaled to the
    #: action bounds, clipped.
    action_units: Literal["unit", "env"] = "unit"
    #: "torch": torch's default initialisation of every layer (the std head's bias too);
    #: "orthogonal": ours (see GaussianHeads, Trunk).
    init: Literal["orthogonal", "torch"] = "orthogonal"
    # -- knobs for the search; every default leaves the agent as it was ------------------
    lr_schedule: ScheduleKind = Field("constant", description="learning-rate factor over the "
                                      "run's budget: linear or cosine to lr_final, or a step "
                                      "to lr_final at lr_drop_at (uavflow.agents.schedules)")
    lr_final: float = Field(0.1, ge=0, le=1, description="the lr factor at the end (linear, "
                            "cosine) or after the drop (step)")
    lr_drop_at: float = Field(0.5, gt=0, lt=1, description="fraction of the budget where "
                              "the step schedule drops")
    entropy_schedule: ScheduleKind = Field("constant", description="entropy_coef's factor, "
                                           "as lr_schedule")
    entropy_final: float = Field(0.0, ge=0, le=1)
    entropy_drop_at: float = Field(0.5, gt=0, lt=1)
    privileged_critic: bool = Field(False, description="the value also reads the env's "
                                    "privileged state (own and flow velocity, height), at "
                                    "training time only; the policy's inputs are unchanged")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps

    @model_validator(mode="after")
    def _check_minibatch(self) -> Self:
        if self.steps_per_update % self.minibatch_size:
            raise ValueError(
                f"minibatch_size {self.minibatch_size} must divide num_envs * rollout_steps "
                f"= {self.steps_per_update}"
            )
        if self.loss_mean == "padded" and not self.complete_episodes:
            raise ValueError("loss_mean='padded' needs complete_episodes (padded episodes)")
        if self.gae_pad_leak and not (self.complete_episodes and self.gae_indexing == "authors"):
            raise ValueError("gae_pad_leak needs complete_episodes and gae_indexing='authors'")
        if self.anneal_lr and self.lr_schedule != "constant":
            raise ValueError("anneal_lr and lr_schedule both schedule the learning rate: "
                             "use lr_schedule=linear, lr_final=0 for anneal_lr")
        return self


class PPOConfig(_PPOBase):
    """PPO with the PPO+LSTM network minus the LSTM (obs -> 64 tanh -> 32 tanh -> heads)."""

    algo: Literal["ppo"] = "ppo"

    @classmethod
    def preset(cls, name: PresetName) -> PPOConfig:
        return cls.model_validate(_preset_values("ppo", name))


class PPOLSTMConfig(_PPOBase):
    """PPO+LSTM as the paper: 64 tanh -> 32 tanh -> LSTM 16 (+ previous action and reward)."""

    algo: Literal["ppo-lstm"] = "ppo-lstm"
    lstm_hidden: int = Field(16, ge=1)
    lstm_layers: int = Field(1, ge=1, le=2, description="stacked LSTM layers, each "
                             "lstm_hidden wide; the heads read the top one (1: as the paper)")
    #: Heads read the 32 trunk features beside the LSTM output (False: the LSTM output only,
    #: as the paper).
    skip: bool = False
    chunk_len: int = Field(80, ge=1, description="BPTT length; the chunk's initial state is stored")
    #: The value has its own trunk and LSTM (False: one network for actor and critic, as the
    #: paper), so the value loss no longer moves the policy's features; twice the compute.
    separate_value: bool = False
    #: Weight of the auxiliary self-motion loss: a linear head on the LSTM output predicts
    #: the UAV's ground velocity (heading frame, normalised), training only (0: off).
    aux_motion_coef: float = Field(0.0, ge=0)

    @model_validator(mode="after")
    def _check_chunks(self) -> Self:
        if self.rollout_steps % self.chunk_len or self.minibatch_size % self.chunk_len:
            raise ValueError(
                f"chunk_len {self.chunk_len} must divide rollout_steps {self.rollout_steps} "
                f"and minibatch_size {self.minibatch_size}"
            )
        return self

    @classmethod
    def preset(cls, name: PresetName) -> PPOLSTMConfig:
        return cls.model_validate(_preset_values("ppo-lstm", name))


class TD3Config(_Frozen):
    """TD3 as the paper: actor/critics 256-128-64-32, ReLU, lr 1e-4 / 1e-3."""

    algo: Literal["td3"] = "td3"
    num_envs: int = Field(8, ge=1)
    iteration_steps: int = Field(4000, ge=1, description="env steps per logged iteration")
    learning_starts: int = Field(10000, ge=0, description="uniform random actions before this")
    buffer_size: int = Field(1_000_000, ge=1)
    batch_size: int = Field(256, ge=1)
    updates_per_step: float = Field(1.0, gt=0, description="gradient steps per env step")
    lr_actor: float = Field(1e-4, gt=0)
    lr_critic: float = Field(1e-3, gt=0)
    gamma: float = Field(0.99, gt=0, le=1)
    tau: float = Field(0.005, gt=0, le=1)
    policy_delay: int = Field(2, ge=1)
    exploration_noise: float = Field(0.1, ge=0, description="std, in units of the action bound")
    target_noise: float = Field(0.2, ge=0)
    target_noise_clip: float = Field(0.5, ge=0)
    reward_scale: float = Field(1.0, gt=0)
    obs_norm: bool = True
    hidden: tuple[int, ...] = (256, 128, 64, 32)
    # -- knobs for the search, as PPO's; the defaults leave TD3 as it was ----------------
    lr_schedule: ScheduleKind = Field("constant", description="factor on lr_actor and "
                                      "lr_critic over the run's budget (as PPO's)")
    lr_final: float = Field(0.1, ge=0, le=1)
    lr_drop_at: float = Field(0.5, gt=0, lt=1)
    privileged_critic: bool = Field(False, description="the critics also read the env's "
                                    "privileged state; the actor's inputs are unchanged")

    @model_validator(mode="after")
    def _check_iteration(self) -> Self:
        if self.iteration_steps % self.num_envs:
            raise ValueError(
                f"iteration_steps {self.iteration_steps} must be a multiple of num_envs "
                f"{self.num_envs}"
            )
        return self

    @classmethod
    def preset(cls, name: PresetName) -> TD3Config:
        return cls.model_validate(_preset_values("td3", name))


AgentConfig = Annotated[PPOLSTMConfig | PPOConfig | TD3Config, Field(discriminator="algo")]
CONFIG_CLASSES: dict[str, type[PPOConfig | PPOLSTMConfig | TD3Config]] = {
    "ppo-lstm": PPOLSTMConfig,
    "ppo": PPOConfig,
    "td3": TD3Config,
}

# Every difference of the `default` preset from `paper`, with the reason.
DEFAULT_DIFFERENCES: dict[str, dict[str, tuple[Any, str]]] = {
    "ppo-lstm": {
        "num_envs": (64, "4x more updates per env step: on-policy learning is update-bound"),
        "minibatch_size": (1280, "4 minibatches of 16 sequences: more gradient steps per batch"),
        "epochs": (8, "re-use each batch more (clip keeps it safe)"),
        "lr": (1e-3, "Adam 1e-4 is slow for a net this small"),
        "reward_scale": (0.1, "terminal rewards of +-50 make value targets ~100"),
        "entropy_coef": (0.001, "keeps exploring until the target is found reliably"),
    },
    "ppo": {
        "num_envs": (64, "as ppo-lstm"),
        "minibatch_size": (1280, "as ppo-lstm"),
        "epochs": (8, "as ppo-lstm"),
        "lr": (1e-3, "as ppo-lstm"),
        "reward_scale": (0.1, "as ppo-lstm"),
        "entropy_coef": (0.001, "as ppo-lstm"),
    },
    "td3": {
        "learning_starts": (2000, "the tiny nets need little warm-up data"),
        "updates_per_step": (0.25, "4x fewer gradient steps per env step: 4x faster per step"),
        "reward_scale": (0.1, "as ppo"),
    },
}


# The `authors-text` preset (formerly `authors`, a name that still loads): the authors'
# optimisation as the paper's text describes it and their code confirms it, the critic at the
# text's 1e-3 included. Values only: why each, and every remaining difference
# from the authors' script, are in docs/training.md ("The authors' code schedule"), rendered
# from benchmarks/authors_code.py.
AUTHORS_TEXT: dict[str, dict[str, Any]] = {
    "ppo-lstm": {"epochs": 120, "lr_value": 1e-3, "entropy_coef": 0.01, "max_grad_norm": 1.0,
                 "normalize_advantages": False, "complete_episodes": True},
    "td3": {},  # the paper's TD3 table: `paper` as it stands
}
AUTHORS_TEXT["ppo"] = AUTHORS_TEXT["ppo-lstm"]

# The `authors-code` preset: PPO+LSTM as PPO_LSTM/navigation/Masked_torch_PPO_logged.py
# (github federicatonti/2D-navigation-in-urban-environments-with-obstacles, bc366e7) trains it:
# one Adam (1e-4, eps 1e-8) on every parameter; their entropy coefficient 0.01 multiplies a
# mean over the 2 action dimensions, i.e. 0.005 times our per-step sum. The authors have no
# PPO or TD3 script, so the preset is PPO+LSTM's only.
AUTHORS_CODE: dict[str, dict[str, Any]] = {
    "ppo-lstm": {**{k: v for k, v in AUTHORS_TEXT["ppo-lstm"].items() if k != "lr_value"},
                 "entropy_coef": 0.005, "adam_eps": 1e-8, "gae_indexing": "authors",
                 "gae_pad_leak": True, "loss_mean": "padded", "obs_norm_mode": "gymnasium",
                 "action_units": "env", "init": "torch"},
}


# The `paper-best` preset: issue 28's search on the paper's task (the `paper` env preset), the
# configuration rule R2 of benchmarks/results/paper_best_plan.md chose on validation episodes
# in the screen (benchmarks/results/paper_best/screen.md): the `default` preset plus these
# keys, exactly the chosen trial's (a test keeps them equal to screen.json). PPO+LSTM's only:
# PPO was not searched and TD3's search has not chosen.
PAPER_BEST: dict[str, dict[str, Any]] = {
    "ppo-lstm": {
        "lr": 0.0013927974730341356,
        "lr_schedule": "constant",
        "lr_final": 0.21366984692418017,
        "entropy_coef": 0.0013816356822574799,
        "entropy_schedule": "linear",
        "lstm_hidden": 64,
        "lstm_layers": 2,
        "privileged_critic": False,
        "separate_value": True,
        "aux_motion_coef": 1.0,
        "gamma": 0.99,
        "gae_lambda": 0.98,
        "clip": 0.2,
        "epochs": 6,
        "num_envs": 64,
        "rollout_steps": 160,
        "minibatch_size": 1280,
        "chunk_len": 40,
    },
}
#: Presets that exist for some agents only: their values, the preset they sit on, and the
#: reason given to the other agents.
ONLY_FOR: dict[str, tuple[dict[str, dict[str, Any]], str, str]] = {
    "authors-code": (AUTHORS_CODE, "paper", "the authors' code trains no other agent"),
    "paper-best": (PAPER_BEST, "default", "issue 28's search chose PPO+LSTM's configuration "
                   "only"),
}


def _preset_values(algo: str, name: PresetName) -> dict[str, Any]:
    name = PRESET_ALIASES.get(name, name)  # type: ignore[assignment]
    if name == "paper":
        return {}
    if name == "default":
        return {k: v for k, (v, _why) in DEFAULT_DIFFERENCES[algo].items()}
    if name == "authors-text":
        return dict(AUTHORS_TEXT[algo])
    if name in ONLY_FOR:
        table, base, why = ONLY_FOR[name]
        if algo not in table:
            raise ConfigError(f"agent preset {name} is for {', '.join(table)} only, not "
                              f"{algo}: {why}")
        return {**_preset_values(algo, base), **table[algo]}  # type: ignore[arg-type]
    raise ConfigError(f"unknown agent preset {name!r}; choose one of "
                      f"{', '.join(get_args(PresetName))}")


def agent_preset(algo: str, name: PresetName) -> PPOLSTMConfig | PPOConfig | TD3Config:
    """The preset ``name`` of the agent ``algo`` ("ppo-lstm", "ppo", "td3")."""
    if algo not in CONFIG_CLASSES:
        raise ValueError(f"unknown algo {algo!r} ({', '.join(CONFIG_CLASSES)})")
    return CONFIG_CLASSES[algo].preset(name)
