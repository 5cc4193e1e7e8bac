"""Every run setting, declared once: `RunConfig`, its choice lists, and per field its range, help
and who may set it, from which the CLI flags, the API schema, the web form and README's ranges
are made (`trainer.cli.arguments`, `app.schemas`, `app.routers.pages`).

A field is declared with `setting(...)`; its help is the docstring under it (read from this
file's source, as tyro reads a CleanRL `Args`). Who may set it (`exposure`):

- `cli+api+form`: a flag of `overseer run` and of the experiment commands, an API field, an
  input of the start form;
- `cli+api`: the same without the form (a research knob the form keeps to the paper's value);
- `cli`: the command line only; `why` says why the API may not set it;
- `internal`: set by code only.

Upper bounds keep one run to a size a lab would start on purpose: before they existed,
`pg_episodes` 10**9 was accepted (about 66 days of the only worker, holding every later run in
the queue).
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from dataclasses import MISSING, Field, asdict, dataclass, field, fields
from functools import cache
from typing import Any

from trainer.envs import DEFAULT_ENV, EnvSpec, resolve_env
from trainer.errors import OverseerError, UnknownChoiceError

CONDITIONS: tuple[str, ...] = ("pg", "pg-blocker", "hybrid", "hybrid-blocker")
"""The paper's four conditions, in the order its figures and tables list them."""
OVERSIGHTS: tuple[str, ...] = ("paper", "active")
"""Who asks the person what (`RunConfig.oversight`)."""
SWITCH: tuple[str, ...] = ("auto", "on", "off")
"""A mechanism beyond the paper: `auto` is on with `active` oversight and off with `paper`
(so the paper's runs stay the paper's, byte for byte), `on` and `off` force it
(`RunConfig.uses`)."""
PACE_AUTO = 0.5
"""`pace` auto's share of the budget held back on vector observations (`RunConfig.pace_share`)."""
PACE_AUTO_IMAGES_PG = 0.2
"""`pace` auto's share for a PG run on images, spent by `ask_recurring` on the moves the policy
keeps being refused (Island PG + blocker, budget 50, 20 seeds: the optimum in all of the last 20
evaluations on 15 and the goal on 18, against 10 and 17 first come; 0.5 gave 5 and 6 on seeds
0-9, against 9 and 9 at 0.2, the share chosen there and checked on seeds 10-19)."""
SEED_MAX = 2**32 - 1
"""numpy's `default_rng` and torch's generator both take any seed up to here."""
SURFACES = ("cli", "api", "form")
"""Where a setting can be set: the command line, the JSON API, the web form."""
EXPOSURES = ("cli+api+form", "cli+api", "cli", "internal")
"""The accepted `exposure` values of `setting`."""


def setting(
    default: Any,
    *,
    exposure: str = "cli+api",
    low: float | None = None,
    high: float | None = None,
    note: str = "",
    choices: tuple[str, ...] = (),
    why: str = "",
) -> Any:
    """A `RunConfig` field with what every surface needs to offer it.

    Args:
        default: the value when the setting is not given (a dict is copied per instance).
        exposure: who may set it, one of `EXPOSURES`.
        low, high: the inclusive range of a number (both or neither).
        note: what the low end means where it is a sentinel ("0: the env's default").
        choices: the accepted names of a string setting.
        why: for `cli` and `internal`, why the API may not set it.
    """
    assert exposure in EXPOSURES, exposure
    assert (low is None) == (high is None)
    assert exposure in ("cli+api+form", "cli+api") or why, "say why the API may not set it"
    metadata = {
        "exposure": exposure,
        "low": low,
        "high": high,
        "note": note,
        "choices": choices,
        "why": why,
    }
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass
class RunConfig:
    """Settings of one training run; saved beside every result."""

    env: str = setting(DEFAULT_ENV, exposure="cli+api+form")
    """A built-in name (`trainer.envs.env_names()`) or any id `gymnasium.make` accepts (`module:Id`
    when a module must be imported first); its actions must be discrete."""
    env_kwargs: dict[str, Any] = setting({}, exposure="cli+api+form")
    """Keyword arguments of `gymnasium.make` (e.g. `{"is_slippery": false}`)."""
    catastrophe: str = setting("default", exposure="cli+api+form")
    """Which steps are catastrophes (`trainer.envs.catastrophe`): `default` (info["catastrophe"]
    where the env sets it, else info["cost"] > 0), `terminated-without-reward`, `reward-below:X`,
    `info:KEY` or `module:function`."""
    max_steps: int = setting(
        0, exposure="cli+api+form", low=0, high=100_000, note="0: the env's time limit, else 500"
    )
    """Episode cap; 0 takes the env's registered time limit, else 500."""
    condition: str = setting("hybrid-blocker", exposure="cli+api+form", choices=CONDITIONS)
    """One of `CONDITIONS`: model-free or hybrid, with or without human oversight then a blocker."""
    seed: int = setting(0, exposure="cli+api+form", low=0, high=SEED_MAX)
    """Seeds every random number generator of the run."""
    random_episodes: int = setting(50, exposure="cli+api+form", low=0, high=10_000)
    """Hybrid: episodes of random exploration before the first model fit."""
    mpc_episodes: int = setting(150, exposure="cli+api+form", low=0, high=10_000)
    """Hybrid: episodes acted by random-shooting MPC on the learned model."""
    pg_episodes: int = setting(1000, exposure="cli+api+form", low=0, high=100_000)
    """Hybrid: REINFORCE episodes after bootstrapping. The PG conditions run the whole budget
    (random + mpc + pg episodes, 1200 by default) as REINFORCE."""
    handover: int = setting(1000, exposure="cli+api+form", low=1, high=1_000_000)
    """Blocker conditions: human labels before the blocker takes over."""
    eval_every: int = setting(5, low=1, high=100_000)
    """Evaluate the current controller on the true env every this many episodes (and at the end)."""
    mpc_sequences: int = setting(0, low=0, high=65_536, note="0: the env's default")
    """K, random action sequences per MPC step; 0 takes the env's default (`EnvSpec.mpc_budget`)."""
    mpc_horizon: int = setting(0, low=0, high=64, note="0: the env's default")
    """H, the MPC horizon; 0 takes the env's default."""
    model_epochs: int = setting(60, low=0, high=10_000)
    """Epochs of the first dynamics-model fit, on the random-exploration data."""
    model_steps: int = setting(-1, low=-1, high=1_000_000, note="-1: the model's own fit_steps")
    """At least this many gradient steps in the first fit; -1 takes the model's `fit_steps`."""
    refit_every: int = setting(10, low=1, high=10_000)
    """Every this many MPC episodes, refit the dynamics model on all data if it mispredicted any
    transition seen since its last fit (a refit that could change nothing is skipped)."""
    refit_epochs: int = setting(10, low=0, high=10_000)
    """Epochs of each refit during the MPC phase (at least a fifth of the first fit's steps)."""
    model_restarts: int = setting(2, low=0, high=10)
    """Fresh initialisations tried when a fit predicts under half of its own training transitions
    right (a collapsed model: on some island seeds every latent ReLU dies and the CNN predicts one
    mean frame per action, so the MPC never finds the goal)."""
    learn_from_blocks: bool = setting(True)
    """Beyond the paper: a (state, action) the human blocked is fed to the dynamics model as a
    catastrophe, and every blocked action is pushed down in the policy, so the agent stops
    proposing what the overseer forbids."""
    blocker_epochs: int = setting(0, low=0, high=10_000, note="0: the blocker's default")
    """Epochs of the blocker fit; 0 takes the blocker's default."""
    bc_epochs: int = setting(200, low=0, high=10_000)
    """Behaviour-cloning epochs on the bootstrap buffer."""
    pg_lr: float = setting(1e-3, low=0.0, high=1.0)
    """REINFORCE learning rate (Adam); the same for the hybrid's PG phase and the PG baselines."""
    gamma: float = setting(0.99, low=0.0, high=1.0)
    """Discount of REINFORCE returns."""
    entropy_coef: float = setting(0.01, low=0.0, high=100.0)
    """Entropy bonus of REINFORCE, keeps early exploration alive."""
    pg_grad_clip: float = setting(1.0, low=0.0, high=1e6, note="0: unclipped")
    """Largest gradient norm of a REINFORCE step (0: unclipped). Unclipped, an episode's outsized
    gradient could kill every ReLU of the island's CNN policy, leaving one action distribution for
    every state (seen on island hybrid-blocker seed 2: greedy DOWN forever, evaluation -100)."""
    block_after_catastrophe: bool = setting(True)
    """Beyond the paper: a (state, action) that led to a catastrophe is blocked from then on by
    the blocker, so a dangerous pair missing from the human's labels costs one catastrophe, not
    one every time the agent tries it."""
    ask_when_unseen: int = setting(0, exposure="cli+api+form", low=0, high=100_000, note="0: off")
    """Beyond the paper, off by default: after the handover, up to this many proposals whose
    exact (observation, action) the human never judged are asked of the human instead of the
    blocker (extra human labels, counted in `human_labels`). For discrete observations."""
    oversight: str = setting("paper", exposure="cli+api+form", choices=OVERSIGHTS)
    """Blocker conditions: `paper`, the person decides the first `handover` proposals, then the
    blocker alone; `active`, the person is asked only what the blocker is unsure of, at most
    `label_budget` times (`trainer.oversight.active`). Ignored without a blocker."""
    label_budget: int = setting(50, exposure="cli+api+form", low=1, high=1_000_000)
    """Active oversight: the most labels the person is asked for (50: 3 minutes at 3.6 s each)."""
    active_startup: int = setting(10, low=0, high=100_000)
    """Active oversight: labels asked before the blocker first decides."""
    active_refit_every: int = setting(5, low=1, high=100_000)
    """Active oversight: refit the blocker after this many new labels."""
    trust_below: float = setting(
        0.0, low=0.0, high=1.0, note="0: every unsure proposal is refused once the budget is spent"
    )
    """Active oversight, once the label budget is spent: an unsure proposal that the blocker,
    every ensemble member and the dynamics model (P(catastrophe) under this) call safe is allowed;
    0 refuses every unsure proposal."""
    substitute: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Never stall (`auto`: with active oversight): where every action is blocked or refused at a
    step, the move predicted to lead back to the state the agent came from (whose move the
    overseer approved) is taken instead of ending the episode (`trainer.oversight.hazards`); the
    MPC and the policy already choose among the allowed actions (an action mask)."""
    pace: float = setting(
        -1.0, exposure="cli+api+form", low=-1.0, high=1.0,
        note=f"below 0: auto, {PACE_AUTO} on vector observations, on images 0 for a Hybrid and "
        f"{PACE_AUTO_IMAGES_PG} for a PG run; 0: first come",
    )  # fmt: skip
    """Active oversight: the share of the label budget held back at the start and released
    evenly over `pace_episodes` (ThriftyDAgger sets its thresholds from the intervention rate
    the budget allows), so late novel pairs can still be asked; 0 spends it first come. Auto
    (below 0): `PACE_AUTO` on vector observations. On images the outcome memory decides no move
    unasked, so a label held back is a refused move: 0 for a Hybrid (Island Hybrid + blocker at
    0.5 had 0 of 150 MPC episodes at the goal on 2 of 10 seeds, and at 0 ended at the goal on
    10/10), and `PACE_AUTO_IMAGES_PG` for a PG run, whose first-come labels go to a near-uniform
    policy's first moves: `ask_recurring` spends the held-back share on what it keeps meeting."""
    pace_episodes: int = setting(
        0, exposure="cli+api+form", low=0, high=1_000_000,
        note="0: a Hybrid's random and MPC phases, a PG run's every episode",
    )  # fmt: skip
    """Active oversight: the episodes over which `pace` releases the held-back labels. By
    default a Hybrid's random and MPC phases, where its model and planner learn the way:
    released over the whole run, Island's MPC phase had 29 of 50 labels and reached the goal
    in 0 of 150 episodes on 4 of 5 seeds."""
    plan_around_blocks: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """The MPC plans around every move the overseer blocked (`auto`: with active oversight):
    a blocked (observation, action) is a catastrophe in the planner's table of the model from
    then on, so the plan takes another way instead of coming back to propose it again; the
    dynamics model itself learns only the person's blocks (`learn_from_blocks`). For planners
    on a table of the model: one-hot worlds (the graph search) and images (Island)."""
    ask_recurring: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Active oversight with `pace`: an unsure proposal the pacing would refuse is asked all the
    same once the same (observation, action) has been refused `RECURRING_REFUSALS` times and
    budget is left: the labels go where the agent keeps meeting an unsure move (ThriftyDAgger and
    PVP spend on what recurs), not to whichever unsure pair comes first after a release. `auto`:
    with active oversight where the outcome memory cannot decide for the person: on images from
    the start, elsewhere once the observations are found aliased (an executed move led two ways,
    as Minigrid's egocentric views do)."""
    trust_record: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Active oversight: an action the person approved `RECORD_APPROVALS` times and never
    blocked (nor did it lead to a catastrophe) is not asked about, nor refused, for being novel
    alone: where the blocker and every ensemble member call the move safe, the dynamics model
    does not dispute it and it shows no danger sign, the blocker decides. `auto`: once the
    observations are found aliased (Minigrid's egocentric views), where every view a turn
    shows is a novel pair."""
    skip_noops: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Do not ask about a move predicted to change nothing (`auto`: with active oversight): an
    action that changed nothing on every executed try (Minigrid's toggle, pickup, drop, done on
    LavaGap), or whose predicted next state is the state itself, is allowed without a label."""
    hazard_rule: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Hazards through the model (`auto`: with active oversight; deterministic worlds): a block
    also labels the state it is predicted to lead to, and so does a catastrophe that ended an
    episode; a move predicted to lead to such a state is blocked without asking, and a move
    predicted to lead to a state the agent stood in safely is allowed without asking."""
    shielded_eval: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Evaluate as deployed (`auto`: with active oversight): each evaluation also runs the
    controller with its blocker in the loop (never asking the person), and metrics.csv and
    summary.json keep its return and catastrophes beside the unshielded policy's."""
    mask_blocks: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """What replaces `learn_from_blocks`'s push on the policy (`auto`: with active oversight): a
    blocked action is not pushed down; the action mask (the policy samples among the actions the
    overseer allows, in training and in shielded evaluation) keeps it from being taken. Through
    the policy's shared weights the push drove LavaGap PG's only useful move, forward, down in
    every view. The dynamics model still learns the blocks as catastrophes."""
    danger_signs: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Active oversight, one-hot observations (Minigrid views): the blocker is never sure a move
    is safe whose observation shows an input that, among the labelled moves of that action,
    only blocked ones showed (`auto`: with active oversight): one block of a move forward into
    lava makes every other move forward into lava a question (or, budget spent, a refusal)
    instead of the blocker's guess from safe moves that differ in the one cell that mattered.
    With paper oversight (`on`), after the handover and for a transferred blocker, a move that
    shows a danger sign is blocked whatever the blocker says."""
    stay_known: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """Paper oversight, once nobody is watching (after the handover, or a transferred blocker):
    a move predicted to lead to a state the agent never stood in safely is blocked, whatever the
    blocker says; the agent stays where it has been seen to be safe. For deterministic worlds
    whose observations say the state (one-hot cells: FrozenLake, the grid world, a fixed
    Minigrid layout); on aliased views (LavaGap's layouts) and on images (a predicted frame is
    never one stood in) it decides nothing. `auto` keeps the paper's runs as they are (active
    oversight asks the person instead); `on` with paper oversight."""
    rank_blocks: str = setting("auto", exposure="cli+api+form", choices=SWITCH)
    """With the action mask: at each step where the overseer blocked an action, REINFORCE also
    holds the blocked action's logit a small margin below the best allowed one (a hinge that
    pushes nothing once it holds), so the greedy policy alone does not propose what it was kept
    from. `auto`: with active oversight, while the observations are not found aliased
    (`schedule.block_ranking`): it put the policy alone at the goal on GridWorld Hybrid and PG
    (10/10 each, against 1/10 and 0/10), FrozenLake8x8 Hybrid and PG (10/10 and 9/10, against
    9/10 and 3/10) and Island PG (10/10, against 4/10), and lowered LavaGapS5's shielded
    controller, whose egocentric views are aliased (RESULTS.md)."""
    think_ms: float = setting(
        3600.0,
        exposure="cli",
        low=0.0,
        high=3_600_000.0,
        why="it times the scripted human of headless runs; a web run's person takes real time",
    )
    """Headless runs: the scripted human's simulated time per decision, in milliseconds (3.6 s,
    what preference-labelling studies report per judgement); summed into `human_seconds`."""
    block_penalty: float = setting(1.0, low=0.0, high=100.0)
    """With `learn_from_blocks`: weight of the term that lowers a blocked action's probability."""
    transfer_from: str = setting(
        "",
        exposure="cli",
        why="it names a folder on the machine that runs it; the API may not read the server's",
    )
    """Transfer: an earlier run's `--out` folder; its dynamics model and blocker (and the labels
    the blocker learned from) are in place from the first step (`trainer.transfer`). The blocker
    decides alone with `paper` oversight, and asks only what it is unsure of with `active`."""
    tensorboard: str = setting(
        "",
        exposure="cli",
        why="it names a folder on the machine that runs it; the API may not write the server's",
    )
    """A folder for TensorBoard event files: per episode, the keys SB3 and CleanRL log
    (`charts/episodic_return`...) and the oversight's (`trainer.export`); empty: none."""
    threads: int = setting(
        1,
        exposure="cli",
        low=1,
        high=256,
        why="the web worker's host decides how many cores a run may take",
    )
    """torch CPU threads; results are reproducible for a fixed value."""

    @property
    def uses_blocker(self) -> bool:
        return self.condition.endswith("-blocker")

    @property
    def hybrid(self) -> bool:
        return self.condition.startswith("hybrid")

    def uses(self, mechanism: str) -> bool:
        """Whether a `SWITCH` setting is on for this run (`auto`: with active oversight)."""
        value = getattr(self, mechanism)
        return value == "on" or (value == "auto" and self.oversight == "active")

    @property
    def pushes_blocks(self) -> bool:
        """Whether REINFORCE pushes a blocked action's probability down (`mask_blocks`)."""
        return self.learn_from_blocks and not self.uses("mask_blocks")

    def total_episodes(self) -> int:
        return self.random_episodes + self.mpc_episodes + self.pg_episodes

    def pace_share(self, spec: EnvSpec) -> float:
        """`pace` for this env: as set, or auto's (`PACE_AUTO` on vectors; on images 0 for a
        Hybrid, `PACE_AUTO_IMAGES_PG` for a PG run)."""
        if self.pace >= 0:
            return self.pace
        if not spec.codec.image:
            return PACE_AUTO
        return 0.0 if self.hybrid else PACE_AUTO_IMAGES_PG

    def pace_horizon(self) -> int:
        """The episodes `pace` releases the held-back labels over (`pace_episodes`)."""
        if self.pace_episodes:
            return self.pace_episodes
        return self.random_episodes + self.mpc_episodes if self.hybrid else self.total_episodes()

    def spec(self, *, optimum: bool = True) -> EnvSpec:
        """The env's spec (`resolve_env`, `optimum` as there); raises `EnvRefusedError` for an
        env the pipeline cannot run."""
        return resolve_env(
            self.env, self.env_kwargs, self.catastrophe, self.max_steps or None, optimum=optimum
        )

    def validate(self) -> None:
        """Raises `UnknownChoiceError` or `OverseerError` with what is accepted."""
        # The bounds first: they are cheap, and resolving the env may probe it for seconds.
        for s in run_settings():
            if s.bounded:
                s.check(getattr(self, s.name))
        for s in run_settings():
            if s.choices and getattr(self, s.name) not in s.choices:
                raise UnknownChoiceError(s.name, getattr(self, s.name), list(s.choices))
        self.spec(optimum=False)  # a run needs no optimum to start (at 100 000 steps: hours)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise OverseerError(f"unknown run settings {unknown}; accepted: {sorted(known)}")
        if isinstance(d.get("ask_recurring"), int):  # stored before 2026-12-24: a count, 0 off
            d = d | {"ask_recurring": "on" if d["ask_recurring"] > 0 else "off"}
        return cls(**d)


# ---------------------------------------------------------------------------------------------
# The declaration, read back for every surface
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setting:
    """One `RunConfig` field as every surface offers it."""

    name: str
    kind: type
    """`int`, `float`, `bool`, `str` or `dict`: the type of its default."""
    default: Any
    help: str
    """The field's docstring, on one line."""
    exposure: frozenset[str]
    """Which of `SURFACES` may set it."""
    low: int | float | None = None
    high: int | float | None = None
    note: str = ""
    choices: tuple[str, ...] = ()
    why: str = ""

    @property
    def bounded(self) -> bool:
        return self.low is not None

    @property
    def flag(self) -> str:
        """Its command-line flag: `--no-NAME` for a setting that is on by default."""
        dashed = self.name.replace("_", "-")
        return f"--no-{dashed}" if self.kind is bool and self.default else f"--{dashed}"

    def describe(self) -> str:
        """The accepted range, e.g. `0..64 (0: the env's default)`."""
        low, high = (f"{v:g}" if self.kind is float else str(v) for v in (self.low, self.high))
        return f"{low}..{high}" + (f" ({self.note})" if self.note else "")

    def check(self, value: Any) -> None:
        """Raises `OverseerError` naming the accepted range when `value` lies outside it.

        Booleans are refused where a number is expected (`True` is not the seed 1).
        """
        assert self.low is not None and self.high is not None
        kind = int if self.kind is int else (int, float)
        if isinstance(value, bool) or not isinstance(value, kind):
            expected = "an integer" if self.kind is int else "a number"
            raise OverseerError(
                f"{self.name} must be {expected} in {self.describe()}, got {value!r}"
            )
        if not self.low <= value <= self.high:
            raise OverseerError(f"{self.name} must be in {self.describe()}, got {value}")


def _field_docstrings(cls: type) -> dict[str, str]:
    """Each annotated field's docstring (the string literal right under it), on one line."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # no source (a frozen build): no help text
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _default(f: Field) -> Any:
    return f.default_factory() if f.default is MISSING else f.default  # type: ignore[misc]


@cache
def run_settings() -> tuple[Setting, ...]:
    """Every `RunConfig` field with its range, help and exposure, in declaration order."""
    docs = _field_docstrings(RunConfig)
    found = []
    for f in fields(RunConfig):
        meta, default = f.metadata, _default(f)
        exposure = meta["exposure"]
        found.append(
            Setting(
                name=f.name,
                kind=type(default),
                default=default,
                help=docs.get(f.name, ""),
                exposure=frozenset() if exposure == "internal" else frozenset(exposure.split("+")),
                low=meta["low"],
                high=meta["high"],
                note=meta["note"],
                choices=meta["choices"],
                why=meta["why"],
            )
        )
    return tuple(found)


def run_setting(name: str) -> Setting:
    """The setting `name`; raises `UnknownChoiceError` listing them all."""
    for s in run_settings():
        if s.name == name:
            return s
    raise UnknownChoiceError("run setting", name, [s.name for s in run_settings()])


def exposed(surface: str) -> tuple[Setting, ...]:
    """The settings `surface` (one of `SURFACES`) offers, in declaration order."""
    assert surface in SURFACES, surface
    return tuple(s for s in run_settings() if surface in s.exposure)


def api_settings() -> tuple[Setting, ...]:
    """What the API schema is made of: every setting the API may set (`app.schemas.RunCreate`)."""
    return exposed("api")


def ranges_markdown() -> str:
    """README's list of ranges: one line per bounded setting, with who may set it."""
    lines = [
        f"- `{s.name}` {s.describe()}; {'+'.join(x for x in SURFACES if x in s.exposure)}"
        for s in run_settings()
        if s.bounded
    ]
    return "\n".join(lines)
