"""What each recipe key means: the rows of docs/training.md's key table.

The table is written from these rows and the recipe's dataclasses (each key's default
is read from :class:`~uavrl.config.recipes.Recipe`), by ``python scripts/key_table.py``;
``tests/test_docs.py`` fails when docs/training.md differs from what it writes, or
when a key of the recipe has no row here. A new key needs its row.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import yaml

from uavrl.config.recipes import Recipe, flatten, recipe_to_dict

__all__ = ["KEY_DOCS", "OPERATIONAL", "KeyDoc", "key_table", "recipe_leaves", "is_operational", "undocumented_keys"]

#: Keys of how a run is carried out, not of what it learns or how it is judged: where
#: outputs and tracking go, the progress bar, how the loss is computed (compiled, or in
#: bfloat16: benchmarks/update_throughput.py). A user sets them on the command line or
#: in their own recipe; every other key is set by a shipped, study or ablation recipe
#: (tests/test_docs.py).
OPERATIONAL = ("name", "training.output_dir", "training.progress", "training.compile", "training.precision",
               "tracking.*")


@dataclass(frozen=True)
class KeyDoc:
    """One row: its keys (a leaf, several leaves of one section, or ``section.*`` for
    every leaf of a section not in a row of its own), what they do, and the default
    column where the recipe's values would not say it (``None``: the values)."""

    keys: tuple[str, ...]
    meaning: str
    default: str | None = None


KEY_DOCS: tuple[KeyDoc, ...] = (
    KeyDoc(('name',),
           "the run's name", default='file name'),
    KeyDoc(('env.num_envs',),
           'UAVs stepped in parallel (one collector batch = one step of each)'),
    KeyDoc(('env.apf.*',),
           '`k_att`, `alpha_rep`, `beta_rep`, `rho0`, `k_rep`, `attractive`/`repulsive` (`improved`, `classic`), `walls`', default="the paper's"),
    KeyDoc(('env.world.*',),
           '`step_length`, `turn_limit_deg`, `max_steps`, `arrival_reward`, `failure_reward`', default="the paper's"),
    KeyDoc(('env.reward_baseline',),
           '`R_0`'),
    KeyDoc(('env.action_rate_penalty',),
           'smoothness term: `reward -= c · |a_t − a_{t−1}|` each step (not in the paper): a steady turn costs nothing, the left-right alternation does; `a_{t−1}` rides along as the state key `prev_action` (0 after a reset)'),
    KeyDoc(('env.observe_previous_action',),
           'append `a_{t−1}` to the observation (34 numbers), so the policy and critic see what an action-rate penalty charges against; networks, evaluation, planning and the gymnasium view follow the size'),
    KeyDoc(('env.route_preview',),
           'a distance > 0 (at most 100) appends two numbers to the observation: (sin, cos) of the angle from the heading to the point that far down the geodesic field, following its slope (needs `env.attraction: geodesic`; docs/environment.md). The 26 probes see the field 5 ahead; this sees where the shortest route goes next. It is solved from the whole map at flight time, so the policy is `map-wide`. Networks, evaluation, planning, export and the gymnasium view follow the size'),
    KeyDoc(('env.critic_preview',),
           "a distance > 0 gives the critics (not the policy) the route preview at that distance, two numbers beside the observation under `critic_preview` (asymmetric actor-critic, not in the paper): training-time help, recorded as such; the policy stays `local`. `sac`, `sac_v2`, `ppo` (TorchRL's TD3Loss gives its Q nets only the actor's inputs at the next state); not with `route_preview`"),
    KeyDoc(('env.shaping',),
           "the per-step potential reward: `paper` is `U_t − U_{t+1} − R_0` (eqs. 23-24); `potential` is `U_t − γ·U_{t+1} − R_0` with `U` of a terminal state 0 and `γ` = `algorithm.gamma` (Ng et al. 1999: the discounted sum telescopes, so the optimal policy is the sparse reward's plus the step cost, the shortest safe route); `geodesic` is `D_t − D_{t+1} − R_0`, `D` the length of the shortest route to the goal round the circles, keeping 5 from them where it can (`uavrl/world/geodesic.py`: a grid of 100 cells a side, solved when a row's map changes), scaled by `k_att / 2` so that it equals the paper's attraction in open space: a policy greedy on the paper's reward flies down the potential field, straight at the goal and round a circle once it feels it, where one greedy on this flies the shortest route. The observation stays the paper's (the input class does not change; the run records the geodesic reward as training help). `M_r` is always scored with the paper's reward (docs/evaluation.md)"),
    KeyDoc(('env.attraction',),
           "what the potential field's attraction (eq. 12, `½·k_att·ρ`) measures: `paper` is the straight-line distance to the goal; `geodesic` is the length of the shortest route to it round the active circles, keeping 5 from them where it can (`uavrl/world/geodesic.py`, one grid of 100 cells a side solved per map and remembered, `GeodesicFields`). The field then slopes down the shortest route instead of straight at the goal, so the observation's 26 probe potentials show which way round a circle is shorter before its repulsion is felt, and the paper's reward (`shaping: paper`) pays for flying that way. The observation keeps its 33 numbers, but they are solved from every active circle of the map at flight time, so the policy is `map-wide` (the paper's field and nearest obstacle are `local`). In open space it equals the paper's field. `M_r` is still scored with the paper's reward on the paper's field (docs/evaluation.md); `M_t` counts solving the map's field (at the start and when a threat appears) and compiles the step with the field as an input; `uavrl export --graph planner` takes the map's field as an input (docs/deploy.md solves it in numpy); the geodesic distance keeps a clearance of 5 from each circle where it can (its cost rises over that band), solved on a 100 x 100 grid (`uavrl.world.geodesic`; `make_env` also takes `geodesic_margin`, `geodesic_solver`)"),
    KeyDoc(('algorithm.name',),
           '`sac` (paper), `sac_v2`, `td3`, `ppo`'),
    KeyDoc(('algorithm.lr', 'algorithm.gamma', 'algorithm.batch_size', 'algorithm.buffer_size', 'algorithm.tau'),
           "as named; `batch_size` is PPO's minibatch; the critics' loss is the squared error"),
    KeyDoc(('algorithm.n_steps',),
           "SAC, TD3: the critic's target from n-step returns (the discounted rewards of the next n steps, then gamma^n times the target Q of the state n steps on; cut where the episode ends), through TorchRL's `MultiStepTransform` on each collected batch (`uavrl.learning.train.NStepReturns`: the done flags moved with the observation, which the transform alone leaves at the window's first step); CAPS's temporal term still compares one step apart; each UAV's last steps wait for their future (up to 16 + n - 1: the transform runs once per 16 env steps; a new stage drops them, a checkpoint keeps them, so a resume is exact); the n-step targets are not corrected for the replay buffer's older actions, and SAC's leave out the entropy of the steps between; refused for PPO"),
    KeyDoc(('algorithm.learning_starts',),
           'random-action timesteps before the first update (off-policy)'),
    KeyDoc(('algorithm.updates_per_step',),
           'gradient updates per collected timestep (off-policy)'),
    KeyDoc(('algorithm.sac.alpha',),
           "the temperature: `auto` learns it, from 1.0, towards `target_entropy`; a number > 0 fixes it at that value (no alpha optimiser; TorchRL's `fixed_alpha=True`). Recipes saved with the older `alpha_init` / `fixed_alpha` load in this form"),
    KeyDoc(('algorithm.sac.*',),
           '`target_entropy` (null: −dim a = −1), `alpha_lr` (null: `algorithm.lr`)'),
    KeyDoc(('algorithm.td3.*',),
           '`policy_delay`, `policy_noise`, `noise_clip`, `exploration_noise`, `preactivation_l2` (weight of the mean squared pre-tanh output in the actor loss, 0 by default: keeps a deterministic actor out of saturation)'),
    KeyDoc(('algorithm.ppo.*',),
           "`frames_per_batch`, `epochs`, `clip_epsilon`, `gae_lambda`, `entropy_coef`; the critic weighs 0.5 in the loss and the gradient's norm is clipped at 0.5"),
    KeyDoc(('algorithm.smoothness.*',),
           "`temporal`, `spatial`: CAPS policy regularisation (Mysore et al. 2021, not in the paper) for every algorithm: `temporal · ‖π(s_t) − π(s_t+1)‖ + spatial · ‖π(s) − π(s + ε)‖`, `ε ~ N(0, 0.05²)` per observation number, `π` the deterministic action, added to the actor's loss; unlike `env.action_rate_penalty` it does not go through the critic; logged as `loss/loss_smooth_temporal`, `loss/loss_smooth_spatial` (unweighted)"),
    KeyDoc(('algorithm.guidance.*',),
           "`weight`, `teacher`, `lookahead`, `gain`: guidance by a teacher (`uavrl/learning/guidance.py`, not in the paper), every algorithm: each collected batch is labelled with the teacher's action at every state the policy flew (DAgger inside training), and `weight · ‖π(s) − a_teacher(s)‖²` (`π` the deterministic action) over every transition is added to the actor's loss; logged as `loss/loss_guidance` (unweighted). `teacher: pilot`: the shortest-route pilot (`uavrl/pilots/experts.py`), keeping a clearance of 4 from the circles (a circle whose nearest neighbour is less than twice that away, but 3 or more, keeps half the gap less 0.5 all round, so no passage closes), aiming `lookahead` along its route and planning again from where a UAV is once it is 3 off its route; it reads the whole map, in training only: the policy still flies on its observation (the run records the teacher as training help; the input class is the observation's). `teacher: preview`: field pursuit (`guidance.PreviewLabels`), `clamp(gain · θ / turn limit, −1, 1)` with θ the angle the observation's route preview gives (`env.route_preview` > 0 required), the action `uavrl evaluate --planner field-pursuit --pursuit-distance D` takes at that distance when `gain` is 0.5 (the planner's); the label is then an exact function of the observation. With `gain` < 1 either teacher turns only that share of the heading error to the point it pursues each step, within the turn limit, so a UAV beside its route is labelled with a gentle turn back, not the turn limit"),
    KeyDoc(('network.actor', 'network.critic', 'network.activation'),
           'hidden layers'),
    KeyDoc(('curriculum',),
           'a list of `{scenario, timesteps, name}`; a scenario is a paper name, a YAML file, or a mapping (random obstacles per episode included)', default='train I (`train_open`, 100000)'),
    KeyDoc(('training.seed', 'training.device'),
           "the whole run follows the recipe's device (`cuda` works the same)"),
    KeyDoc(('training.carry_buffer',),
           'the replay buffer carries into the next stage (the paper recipes set false; see [Curriculum and transfer](#curriculum-and-transfer))'),
    KeyDoc(('training.checkpoint_every',),
           "timesteps between checkpoints (and one at every stage's end); each is also the run's MLflow artifact `checkpoint/checkpoint.pt`, so `uavrl train --resume RUN_ID` on a machine without the run's disk fetches it through the tracking server and continues there"),
    KeyDoc(('training.checkpoint_buffer',),
           'save the replay buffer (its filled part) in checkpoints too; `false`: a resume starts with an empty buffer and waits `learning_starts` timesteps before updating again'),
    KeyDoc(('training.log_every',),
           'timesteps between logged points'),
    KeyDoc(('training.precision',),
           '`bf16`: autocast the losses in bfloat16 (on 2 CPU cores about 1.4x faster at 3 x 512, `benchmarks/update_throughput.py`; learning with it is not yet compared over seeds, see docs/benchmarks.md)'),
    KeyDoc(('training.compile',),
           "`torch.compile` the loss (forward and backward), compiled on the first update (13-38 s here with a cold cache): pays off for small networks, whose update TorchRL's Python overhead dominates (about 1.6x at 64 x 64, `benchmarks/update_throughput.py`); little at 3 x 512, which is bound by its matmuls. The shipped recipes train eagerly; for a run of a few thousand timesteps the compile's seconds cost more than it saves"),
    KeyDoc(('training.select.every', 'training.select.episodes', 'training.select.modes'),
           "policy selection (`uavrl/learning/selection.py`): every `every` timesteps of the last curriculum stage, and at its end, the actor flies `training.select.episodes` (200) episodes, each on its own validation map (the scenario `validation`: test I's start and target, four random circles, one across the start-target line in half of them; a generator seeded the same for every candidate, never the test maps or the generalisation set), in each of `training.select.modes` (`[deterministic]`), from starts jittered by 5 / 10° (the studies'); the run ends with the best actor: highest mean success over the modes, then least `M_a` of the first mode. Logged as `select/*` per validation (success, `M_a`, `M_l` per mode), the chosen timestep as the tag `uavrl.selected_timestep`; the chosen actor is in every checkpoint, so a resumed run selects the same one. `best-sac.yaml`: every 5,000 timesteps, both modes (with `env.attraction: geodesic` the validation maps' fields are solved at the first validation and reused by the later ones: `benchmarks/selection_speed.py`, docs/benchmarks.md)"),
    KeyDoc(('training.progress',),
           'a progress bar per curriculum stage on stderr (timesteps, the return and success rate of the last 50 episodes, steps per second); `false` turns it off (the study scripts do)'),
    KeyDoc(('training.output_dir',),
           'checkpoints, the final model and plots go to `output_dir/RUN_ID/`'),
    KeyDoc(('evaluation.*',),
           'end-of-run evaluation (the final table: nothing is chosen on it): `scenarios`, `episodes`, `mode` (`deterministic`, `stochastic`), `jitter_radius`, `jitter_heading_deg`', default=''),
    KeyDoc(('tracking.*',),
           '`enabled`, `experiment`, `run_name`, `tracking_uri` (null: `$MLFLOW_TRACKING_URI`, else `sqlite:///mlflow.db`), `drain_timeout` (30: seconds the end of a run waits for an unreachable server, see below)', default=''),
)


def recipe_leaves() -> dict[str, object]:
    """Every leaf key of a default recipe with its value (``curriculum.N.x`` as ``curriculum.x``)."""
    return {re.sub(r"^curriculum\.\d+\.", "curriculum.", k): v for k, v in flatten(recipe_to_dict(Recipe())).items()}


def _covers(key: str, leaf: str) -> bool:
    base = key.removesuffix(".*")
    return leaf == key or leaf.startswith(base + ".")


def _leaves_of(doc: KeyDoc, leaves: dict[str, object]) -> list[str]:
    """The leaves a row stands for: its own keys, a family's leaves less those of other rows."""
    own = {k for d in KEY_DOCS for k in d.keys if not k.endswith(".*")}
    out = []
    for key in doc.keys:
        out += [leaf for leaf in leaves if _covers(key, leaf) and (leaf == key or leaf not in own)]
    return out


def is_operational(leaf: str) -> bool:
    """Whether ``leaf`` is one of the :data:`OPERATIONAL` keys."""
    return any(_covers(key, leaf) for key in OPERATIONAL)


def undocumented_keys() -> list[str]:
    """Leaves of the recipe that no row stands for."""
    leaves = recipe_leaves()
    covered = {leaf for d in KEY_DOCS for leaf in _leaves_of(d, leaves)}
    return sorted(set(leaves) - covered)


def _value(v: object) -> str:
    if isinstance(v, str):
        return f"`{v}`"
    return yaml.safe_dump(v, default_flow_style=True).removesuffix("\n...\n").strip()


def _key_cell(keys: tuple[str, ...]) -> str:
    """``a.b``, then siblings by their last name: ```a.b`, `c```."""
    parent = keys[0].rsplit(".", 1)[0]
    return ", ".join(f"`{k}`" if i == 0 or k.rsplit(".", 1)[0] != parent else f"`{k.rsplit('.', 1)[1]}`"
                     for i, k in enumerate(keys))


def key_table() -> str:
    """docs/training.md's key table (markdown)."""
    leaves = recipe_leaves()
    rows = ["| key | default | meaning |", "|---|---|---|"]
    for doc in KEY_DOCS:
        default = doc.default
        if default is None:
            default = ", ".join(_value(leaves[leaf]) for leaf in _leaves_of(doc, leaves))
        meaning = doc.meaning.replace("|", "\\|")  # a bar in a code span would end GitHub's table cell
        rows.append(f"| {_key_cell(doc.keys)} | {default} | {meaning} |")
    return "\n".join(rows) + "\n"
