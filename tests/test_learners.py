"""The FPL learners of issue 12 (fpl-td3, fpl-sac, fpl-crossq) on fixed hand-made batches: learning moves the
right way, gradients stay finite at fulfillments 0 and 1, twin targets take the per-objective minimum, checkpoints
resume bit for bit, and the exported policy is the learner's deterministic action in the env's units.

No training curves: small networks, a few dozen updates per test."""

from __future__ import annotations

import importlib
import io

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.jit.script/trace, still supported
torch.set_num_threads(1)

import fplc  # noqa: E402
from fplc.runtime.learner import ALGOS, Problem, make_learner  # noqa: E402

LEARNERS = ["fpl-td3", "fpl-sac", "fpl-crossq"]
SPEC = "fulfillment a, b\nutility = a ∧^-1 b"
LOW, HIGH = np.array([-2.0, 0.0]), np.array([2.0, 1.0])  # an asymmetric box, so scale and bias both matter
OBS_DIM, ACT_DIM, BATCH = 3, 2, 32


def module(algo):
    return importlib.import_module(ALGOS[algo])


def make_problem(no_fpl=False, seed=0):
    if no_fpl:
        utility, n = (lambda fq: fq[..., 0]), 1
    else:
        utility, n = fplc.loads(SPEC).compile("torch").utility, 2
    return Problem(obs_dim=OBS_DIM, act_dim=ACT_DIM, n_objectives=n, action_low=LOW, action_high=HIGH,
                   utility=utility, no_fpl=no_fpl, seed=seed)


def small_config(algo, **overrides):
    """Small nets so that the whole file runs in seconds; the learner's own defaults otherwise."""
    values = dict(actor_hidden=(16, 16), critic_hidden=(32, 32), batch_size=BATCH, gamma=0.9)
    if algo == "fpl-crossq":
        values["renorm_warmup"] = 3  # so that a few updates also exercise the renormalising branch
    values.update(overrides)
    return module(algo).Config(**values)


def build(algo, no_fpl=False, seed=0, init_seed=0, **overrides):
    torch.manual_seed(init_seed)  # what the loop does right before constructing a learner
    return make_learner(algo, make_problem(no_fpl, seed), small_config(algo, **overrides))


def fast(algo):
    """Fast learning rates (and fast targets where there are targets), so that a few dozen steps show a trend."""
    values = dict(actor_lr=1e-2, critic_lr=1e-2)
    if "tau" in module(algo).Config.__dataclass_fields__:
        values["tau"] = 0.2
    return values


def make_batch(n=2, reward_value=None, seed=0):
    """A fixed batch whose fulfillments include exactly 0 and exactly 1 (and mostly high values, so that a
    critic fitted to it rises from the sigmoid's initial 0.5 and with it the utility)."""
    rng = np.random.default_rng(seed)
    reward = rng.uniform(0.6, 1.0, (BATCH, n))
    fv = rng.uniform(0.6, 1.0, (BATCH, n))
    reward[0], reward[1], fv[2], fv[3] = 0.0, 1.0, 0.0, 1.0
    if reward_value is not None:
        reward[:] = fv[:] = reward_value
    terminated = np.zeros((BATCH, 1))
    terminated[4] = 1.0
    batch = {
        "obs": rng.normal(size=(BATCH, OBS_DIM)),
        "action": rng.uniform(-1.0, 1.0, (BATCH, ACT_DIM)),
        "reward": reward,
        "next_obs": rng.normal(size=(BATCH, OBS_DIM)),
        "terminated": terminated,
        "fv": fv,
    }
    return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in batch.items()}


CASES = [(algo, no_fpl) for algo in LEARNERS for no_fpl in (False, True)]


# ---------------------------------------------------------------------------------------------- learning
@pytest.mark.parametrize("algo", LEARNERS)
def test_updates_lower_the_critic_loss_and_raise_the_utility(algo):
    learner = build(algo, **fast(algo))
    batch = make_batch()
    history = [learner.update(batch) for _ in range(80)]
    first, last = history[:5], history[-5:]
    mean = lambda rows, key: float(np.mean([r[key] for r in rows]))  # noqa: E731
    assert mean(last, "loss/critic") < 0.7 * mean(first, "loss/critic")
    assert mean(last, "utility") > mean(first, "utility") + 0.05
    for key in ("loss/critic", "loss/td", "loss/fv", "loss/actor", "utility", "fq/mean"):
        assert np.isfinite(history[-1][key]), key
    assert len(history[-1]["fq_pi"]) == 2


@pytest.mark.parametrize("algo,no_fpl", CASES)
@pytest.mark.parametrize("head", ["sigmoid", "linear"])
def test_gradients_finite_at_fulfillments_0_and_1(algo, no_fpl, head):
    learner = build(algo, no_fpl=no_fpl, critic_head=head)
    batch = make_batch(n=1 if no_fpl else 2)
    saw_grad = 0
    for _ in range(4):  # past TD3's and CrossQ's delayed actor steps
        metrics = learner.update(batch)
        for value in metrics.values():
            assert np.all(np.isfinite(value))
        for p in learner.parameters():
            assert torch.isfinite(p).all()
            if p.grad is not None:
                saw_grad += 1
                assert torch.isfinite(p.grad).all()
    assert saw_grad > 0


@pytest.mark.parametrize("algo", LEARNERS)
def test_no_fpl_head_is_linear(algo):
    # --no-fpl learns the env's unbounded reward: FQ must be able to leave [0, 1] (here towards r = fv = 5).
    learner = build(algo, no_fpl=True, critic_head="sigmoid", **fast(algo))
    batch = make_batch(n=1, reward_value=5.0)
    for _ in range(100):
        metrics = learner.update(batch)
    assert metrics["fq/mean"] > 1.5


# ---------------------------------------------------------------------------------------------- targets
def twin_case():
    # twin 0 is lower on objective 0, twin 1 on objective 1 (and the other way round on the second sample)
    next_fq = torch.tensor([[[0.2, 0.9], [0.7, 0.1]],
                            [[0.6, 0.3], [0.4, 0.8]]])  # (twins, batch, n)
    reward = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    terminated = torch.tensor([[0.0], [1.0]])
    return reward, terminated, next_fq


def test_td3_target_takes_the_per_objective_minimum():
    from fplc.runtime.fpl_td3 import td_target

    reward, terminated, next_fq = twin_case()
    y = td_target(reward, terminated, next_fq, gamma=0.9)
    # sample 0 bootstraps from min(0.2, 0.6) = 0.2 (twin 0) and min(0.9, 0.3) = 0.3 (twin 1); sample 1 ends
    expected = torch.tensor([[0.1 * 1.0 + 0.9 * 0.2, 0.1 * 0.0 + 0.9 * 0.3], [0.05, 0.05]])
    torch.testing.assert_close(y, expected)


def test_sac_soft_target_takes_the_per_objective_minimum_and_clips():
    from fplc.runtime.fpl_sac import soft_td_target

    reward, terminated, next_fq = twin_case()
    log_prob = torch.tensor([2.0, -3.0])
    gamma, alpha = 0.9, 0.5
    y = soft_td_target(reward, terminated, next_fq, log_prob, gamma, alpha, clip=False)
    bonus = -(1 - gamma) * alpha * 2.0  # −(1 − γ) α log π(a′|s′), the same for every objective
    expected = torch.tensor([[0.1 + 0.9 * (0.2 + bonus), 0.9 * (0.3 + bonus)], [0.05, 0.05]])
    torch.testing.assert_close(y, expected)
    # with the sigmoid head, a target pushed out of [0, 1] by the entropy term is clipped back into it
    high = soft_td_target(torch.ones(2, 2), torch.zeros(2, 1), torch.ones(2, 2, 2), torch.tensor([-30.0, 30.0]),
                          gamma, 1.0, clip=True)
    assert torch.equal(high, torch.tensor([[1.0, 1.0], [0.0, 0.0]]))


def test_sac_log_prob_is_the_squashed_gaussian_density():
    from fplc.runtime.fpl_sac import SquashedGaussianActor

    torch.manual_seed(0)
    actor = SquashedGaussianActor(OBS_DIM, ACT_DIM, (8,))
    obs = torch.randn(6, OBS_DIM)
    action, log_prob = actor.sample(obs, torch.Generator().manual_seed(0))
    mean, log_std = actor(obs)
    pre = torch.atanh(action.double())
    normal = torch.distributions.Normal(mean.double(), log_std.double().exp())
    expected = (normal.log_prob(pre) - torch.log1p(-action.double().square())).sum(-1)
    torch.testing.assert_close(log_prob.double(), expected, rtol=1e-4, atol=1e-4)


def test_sac_temperature_moves_towards_the_target_entropy():
    learner = build("fpl-sac", alpha_lr=0.1)
    before = float(learner.temperature.alpha)
    learner.temperature.update(torch.full((8,), 5.0))  # log π = 5: entropy −5 < target −2, so α must grow
    assert float(learner.temperature.alpha) > before
    learner.temperature.update(torch.full((8,), -5.0))
    learner.temperature.update(torch.full((8,), -5.0))
    assert float(learner.temperature.alpha) < before


def test_td3_smoothing_noise_is_clipped_and_target_actions_stay_in_the_box():
    learner = build("fpl-td3", policy_noise=10.0, noise_clip=0.5)
    seen = []
    learner.critic_target.forward = lambda obs, action: seen.append(action) or torch.zeros(2, len(obs), 2)
    pi = torch.tanh(learner.actor_target(make_batch()["next_obs"]))
    learner.target(make_batch())
    delta = seen[0] - pi
    assert seen[0].abs().max() <= 1.0
    assert delta.abs().max() <= 0.5 + 1e-6 and delta.abs().max() > 0.25


def test_crossq_critic_sees_the_joint_batch_and_has_no_targets():
    learner = build("fpl-crossq")
    batch = make_batch()
    first = learner.critic.q1.net[0]  # BatchRenorm on the critic's input (obs, action)
    learner.update(batch)
    joint_obs = torch.cat([batch["obs"], batch["next_obs"]])
    # one train-mode step from running mean 0: momentum × the mean over the (s, a) AND (s′, a′) halves
    torch.testing.assert_close(first.running_mean[:OBS_DIM], 0.01 * joint_obs.mean(dim=0))
    assert int(first.steps) == 1  # one pass per update: the actor's step reads the critic in eval mode
    assert not learner.critic.training
    assert not any("target" in name for name in vars(learner))


def test_batch_renorm_is_batch_norm_during_warmup_then_clips_r_and_d():
    from fplc.runtime.fpl_crossq import BatchRenorm1d

    x = torch.randn(64, 4, generator=torch.Generator().manual_seed(0)) * 10.0 + 100.0
    layer = BatchRenorm1d(4, momentum=0.01, eps=1e-3, warmup=1, relax=0)
    expected = torch.nn.functional.batch_norm(x, None, None, training=True, eps=1e-3)
    torch.testing.assert_close(layer(x), expected)  # warm-up step: plain BatchNorm
    torch.testing.assert_close(layer.running_mean, 0.01 * x.mean(dim=0))
    # renormalising: running stats (mean ≈ 1, var ≈ 2) are far from the batch's (100, 100): r, d at their limits
    out = layer(x)
    torch.testing.assert_close(out.mean(dim=0), torch.full((4,), 5.0), atol=1e-4, rtol=0)  # d = d_max
    torch.testing.assert_close(out.std(dim=0, unbiased=False), torch.full((4,), 3.0), atol=1e-3, rtol=0)  # r_max
    layer.eval()
    steps, mean = int(layer.steps), layer.running_mean.clone()
    torch.testing.assert_close(layer(x), (x - mean) / (layer.running_var + 1e-3).sqrt())
    assert int(layer.steps) == steps and torch.equal(layer.running_mean, mean)  # eval mode changes nothing


def test_batch_renorm_relaxes_its_limits_linearly():
    from fplc.runtime.fpl_crossq import BatchRenorm1d

    layer = BatchRenorm1d(2, warmup=10, relax=20)
    for steps, limits in ((0, (1.0, 0.0)), (9, (1.0, 0.0)), (20, (2.0, 2.5)), (30, (3.0, 5.0)), (99, (3.0, 5.0))):
        layer.steps.fill_(steps)
        assert layer.limits() == pytest.approx(limits)
    x = torch.zeros(8, 2, requires_grad=True)  # a constant batch: zero variance, still finite
    layer.train()
    layer(x).sum().backward()
    assert torch.isfinite(x.grad).all()


# ---------------------------------------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("algo,no_fpl", CASES)
def test_state_dict_round_trip_resumes_bit_identically(algo, no_fpl):
    n = 1 if no_fpl else 2
    batches = [make_batch(n=n, seed=s) for s in range(10)]
    obs = np.zeros(OBS_DIM, np.float32)
    a = build(algo, no_fpl=no_fpl)
    for batch in batches[:5]:
        a.explore(obs)
        a.update(batch)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    b = build(algo, no_fpl=no_fpl, seed=7, init_seed=7)  # a different initialisation and generator: all restored
    b.load_state_dict(state)
    for batch in batches[5:]:
        assert np.array_equal(a.explore(obs), b.explore(obs))
        assert a.update(batch) == b.update(batch)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


@pytest.mark.parametrize("algo", LEARNERS)
def test_parameters_cover_every_network_tensor(algo):
    learner = build(algo)
    before = [p.clone() for p in learner.parameters()]
    learner.update(make_batch())
    changed = sum(not torch.equal(p, q) for p, q in zip(before, learner.parameters(), strict=True))
    assert changed > 0


# ---------------------------------------------------------------------------------------------- acting
@pytest.mark.parametrize("algo", LEARNERS)
def test_explore_and_act_are_in_the_box(algo):
    learner = build(algo)
    for scale in (1.0, 1e4):  # 1e4: saturates tanh; still inside [-1, 1]
        obs = np.full(OBS_DIM, scale, np.float32)
        for action in (learner.act(obs), *(learner.explore(obs) for _ in range(20))):
            assert action.shape == (ACT_DIM,)
            assert np.all(np.abs(action) <= 1.0)
    explored = np.array([learner.explore(np.zeros(OBS_DIM, np.float32)) for _ in range(20)])
    assert explored.std(axis=0).min() > 0.0  # exploration does explore
    assert np.array_equal(learner.act(obs), learner.act(obs))  # act is deterministic


@pytest.mark.parametrize("algo", LEARNERS)
def test_policy_is_act_in_env_units_and_exports(algo):
    learner = build(algo)
    learner.update(make_batch())
    policy = learner.policy()
    obs = np.random.default_rng(1).normal(size=(5, OBS_DIM)).astype(np.float32)
    expected = np.stack([learner.act(o) for o in obs]) * (HIGH - LOW) / 2 + (HIGH + LOW) / 2
    with torch.no_grad():
        batched = policy(torch.from_numpy(obs)).numpy()
        single = policy(torch.from_numpy(obs[0])).numpy()
        scripted = torch.jit.script(policy)(torch.from_numpy(obs)).numpy()
        traced = torch.jit.trace(policy, torch.from_numpy(obs))(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(batched, expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(single, expected[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(scripted, batched, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(traced, batched, rtol=1e-6, atol=1e-6)
    learner.update(make_batch(seed=1))  # a snapshot: later learning does not change an exported policy
    with torch.no_grad():
        assert np.array_equal(policy(torch.from_numpy(obs)).numpy(), batched)


@pytest.mark.parametrize("algo", LEARNERS)
def test_config_validation_names_the_field(algo):
    config_class = module(algo).Config
    with pytest.raises(ValueError, match="critic_head"):
        config_class.from_dict({"critic_head": "relu"})
    with pytest.raises(ValueError, match="alpha_fv"):
        config_class.from_dict({"alpha_fv": -1.0})
    assert config_class.from_dict({}).to_dict() == config_class().to_dict()


@pytest.mark.parametrize("algo", LEARNERS)
def test_policy_exports_to_onnx(algo):
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    policy = build(algo).policy()
    obs = np.random.default_rng(2).normal(size=(4, OBS_DIM)).astype(np.float32)
    buffer = io.BytesIO()
    torch.onnx.export(policy, (torch.from_numpy(obs),), buffer, dynamo=False, input_names=["obs"],
                      dynamic_axes={"obs": {0: "batch"}})
    session = ort.InferenceSession(buffer.getvalue())
    (out,) = session.run(None, {"obs": obs})
    with torch.no_grad():
        np.testing.assert_allclose(out, policy(torch.from_numpy(obs)).numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("actor_renorm", [True, False])
def test_crossq_exported_policy_folds_the_actors_batch_renorm(actor_renorm):
    """The actor's BatchRenorm layers (running statistics far from their initial 0 and 1: momentum 1) fold into
    plain Linear layers: the exported policy is a Linear/ReLU MLP that acts exactly as the learner does."""
    from fplc.runtime.fpl_crossq import BatchRenorm1d

    learner = build("fpl-crossq", actor_renorm=actor_renorm, renorm_momentum=1.0)
    for seed in range(3):
        learner.update(make_batch(seed=seed))
    renorms = [m for m in learner.actor.modules() if isinstance(m, BatchRenorm1d)]
    assert len(renorms) == (3 if actor_renorm else 0)  # input and both hidden layers, as sb3-contrib's actor
    if actor_renorm:
        assert not torch.allclose(renorms[0].running_var, torch.ones_like(renorms[0].running_var))
    policy = learner.policy()
    assert not any(isinstance(m, BatchRenorm1d) for m in policy.modules())
    obs = np.random.default_rng(2).normal(size=(7, OBS_DIM)).astype(np.float32) * 3.0
    expected = np.stack([learner.act(o) for o in obs]) * (HIGH - LOW) / 2 + (HIGH + LOW) / 2
    with torch.no_grad():
        np.testing.assert_allclose(policy(torch.from_numpy(obs)).numpy(), expected, rtol=1e-5, atol=1e-5)


def test_crossq_actor_renorm_statistics_move_only_in_the_actor_step():
    """Acting and the critic's a′ use the actor's running statistics (eval mode); only its own loss updates them."""
    from fplc.runtime.fpl_crossq import BatchRenorm1d

    learner = build("fpl-crossq", policy_delay=2)
    first = next(m for m in learner.actor.modules() if isinstance(m, BatchRenorm1d))
    learner.update(make_batch(seed=0))  # update 0: critic and actor step
    after_actor = first.running_mean.clone()
    learner.explore(np.zeros(OBS_DIM, dtype=np.float32))
    learner.act(np.zeros(OBS_DIM, dtype=np.float32))
    learner.update(make_batch(seed=1))  # update 1: critic only (a′ sampled in eval mode)
    assert torch.equal(first.running_mean, after_actor)
    assert int(first.steps) == 1
    learner.update(make_batch(seed=2))  # update 2: the actor again
    assert int(first.steps) == 2 and not learner.actor.training


def test_crossq_critic_scale_q_is_crossq_on_q_itself():
    """critic_scale "q" (the default) lets the critic's last layer output Q = FQ / (1 − γ): with a linear head,
    fpl-crossq on rewards r is, step for step, the same learner as one whose critic outputs its value directly
    (critic_scale "fq") on rewards r / (1 − γ) with α / (1 − γ) — i.e. CrossQ on Q's own scale, the scale its
    learning rates are tuned for (Adam's step does not shrink with the loss, so an FQ-scale output moves 1/(1 − γ)
    times further per step relative to its values). Equal up to float32 rounding and Adam's ε (1e-8, against
    gradients 1 − γ times smaller in the first learner), which 12 updates amplify by an amount that depends on the
    CPU's float32 kernels: the critics to 2e-4 of their largest value (7.9e-5 measured on an AVX2 AMD EPYC); the
    actions, which the actor's batch statistics amplify most, to 5e-4 absolute (6.6e-5 measured on the machine kind
    that wrote this test, 3.8e-5 there with ε = 1e-14; 1.9e-4 on the EPYC)."""
    gamma = 0.9
    a = build("fpl-crossq", no_fpl=True, gamma=gamma, alpha_init=0.1, critic_scale="q")
    b = build("fpl-crossq", no_fpl=True, gamma=gamma, alpha_init=0.1 / (1 - gamma), critic_scale="fq")
    batch = make_batch(n=1)
    scaled = {**batch, "reward": batch["reward"] / (1 - gamma), "fv": batch["fv"] / (1 - gamma)}
    obs, action = batch["obs"], batch["action"]
    with torch.no_grad():
        torch.testing.assert_close(a.critic(obs, action), (1 - gamma) * b.critic(obs, action))
    for _ in range(12):
        a.update(batch)
        b.update(scaled)
    with torch.no_grad():
        q_a, q_b = a.critic(obs, action) / (1 - gamma), b.critic(obs, action)
        assert (q_b - b.critic.q1.net[-1].bias).abs().max() > 1e-3  # the critics did move
        torch.testing.assert_close(q_a, q_b, rtol=0, atol=2e-4 * q_b.abs().max().item())
        torch.testing.assert_close(a.actor.deterministic(obs), b.actor.deterministic(obs), rtol=0, atol=5e-4)
    torch.testing.assert_close(a.temperature.alpha, (1 - gamma) * b.temperature.alpha, rtol=1e-5, atol=0)


@pytest.mark.parametrize("algo", LEARNERS)
def test_critic_scale_is_validated_and_scales_the_last_layer(algo):
    with pytest.raises(ValueError, match="critic_scale"):
        small_config(algo, critic_scale="Q").validate()
    batch = make_batch(n=1)
    fq, q = (build(algo, no_fpl=True, critic_scale=scale).critic.q1(batch["obs"], batch["action"])
             for scale in ("fq", "q"))
    torch.testing.assert_close(q, (1 - 0.9) * fq)  # same initial weights, γ = 0.9: the output × (1 − γ)
