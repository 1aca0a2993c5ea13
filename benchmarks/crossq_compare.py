"""sb3-contrib's CrossQ against fplc's fpl-crossq (--no-fpl, linear head) from the same weights, on the same
batches, with zero sampling noise (the actors' Gaussian noise set to 0 in both), SB3's clamped log σ and MSE
critic loss patched into fpl-crossq: prints, every few updates, the largest difference of the critics' values and
of the deterministic actions on 64 probe states (the issue-12 investigation; runtime/fpl_crossq.py cites it).

    .venv/bin/python benchmarks/crossq_compare.py 1 30            # policy_delay 1, 30 updates, FQ's own scale
    SCALE=1 .venv/bin/python benchmarks/crossq_compare.py 1 30    # rewards / (1 − γ), α / (1 − γ): Q's scale

With SCALE unset, fpl-crossq's critic starts as (1 − γ) × sb3's and is fed the env's rewards; with SCALE=1 it is a
copy of sb3's fed rewards / (1 − γ) and α₀ / (1 − γ), which is sb3-contrib's CrossQ step for step in exact
arithmetic. Run with --no-fpl's old critic_scale "fq" (the script sets it), as in the investigation."""
import sys, math
import numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
from sb3_contrib import CrossQ
import fplc.runtime.fpl_crossq as fc
import fplc.runtime.fpl_sac as fs
from fplc.runtime.learner import Problem

G = 0.99
env = gym.make("Pendulum-v1")
torch.manual_seed(0)
m = CrossQ("MlpPolicy", env, learning_starts=0, policy_delay=int(sys.argv[1]) if len(sys.argv) > 1 else 3,
           policy_kwargs=dict(net_arch=[256, 256]), seed=0, batch_size=256, gamma=G)
prob = Problem(3, 1, 1, np.array([-2.0]), np.array([2.0]), lambda fq: fq[..., 0], True, 0)
SCALE = float(__import__("os").environ.get("SCALE") or "0")
cfg = fc.Config(critic_scale="fq", alpha_init=1.0 / (1 - G) if SCALE else 1.0, alpha_fv=0.0, policy_delay=m.policy_delay, gamma=G, learning_starts=0)
L = fc.Learner(prob, cfg)

# zero noise in both
import torch.distributions as D
D.Normal.rsample = lambda self, sample_shape=torch.Size(): self.loc.expand(sample_shape + self.loc.shape) if len(sample_shape) else self.loc.clone()
orig_randn = torch.randn
def zr(*a, generator=None, **k):
    return torch.zeros(*a, **k)
fs.torch.randn = zr
# clamp log std like sb3
def fwd(self, obs):
    mean, raw = self.net(obs).split(self.act_dim, dim=-1)
    return mean, raw.clamp(-20.0, 2.0)
fc.RenormActor.forward = fwd
# mse loss like sb3 (0.5*sum over twins of mse)
def mse(fq, target, fv, alpha_fv):
    per = torch.stack([0.5 * (target - q).square().mean() for q in fq])
    return per.sum(), {"loss/critic": per.mean()}
fc.fpl_critic_loss = mse

def copy_bn(dst, src):
    with torch.no_grad():
        dst.weight.copy_(src.scale); dst.bias.copy_(src.bias)
        dst.running_mean.copy_(src.ra_mean); dst.running_var.copy_(src.ra_var)
def copy_lin(dst, src, scale=1.0):
    with torch.no_grad():
        dst.weight.copy_(src.weight * scale); dst.bias.copy_(src.bias * scale)

sb_q = [m.critic.qf0, m.critic.qf1]
for mine, theirs in zip([L.critic.q1.net, L.critic.q2.net], sb_q):
    mods = list(theirs)
    assert len(mods) == len(mine), (len(mods), len(mine))
    for i, (a, b) in enumerate(zip(mine, mods)):
        if isinstance(a, fc.BatchRenorm1d): copy_bn(a, b)
        elif isinstance(a, torch.nn.Linear): copy_lin(a, b, 1.0 if SCALE else ((1 - G) if i == len(mine) - 1 else 1.0))
act = m.actor
lat = list(act.latent_pi)
mine = list(L.actor.net)
for a, b in zip(mine[:-1], lat):
    if isinstance(a, fc.BatchRenorm1d): copy_bn(a, b)
    elif isinstance(a, torch.nn.Linear): copy_lin(a, b)
with torch.no_grad():
    mine[-1].weight.copy_(torch.cat([act.mu.weight, act.log_std.weight])); mine[-1].bias.copy_(torch.cat([act.mu.bias, act.log_std.bias]))
with torch.no_grad():
    L.temperature.log_alpha.copy_(m.log_ent_coef.detach().squeeze() + (math.log(1 / (1 - G)) if SCALE else 0.0))
# fresh optimisers already fresh in both. Check the betas
print("sb3 betas", m.critic.optimizer.defaults["betas"], m.actor.optimizer.defaults["betas"], "lr", m.critic.optimizer.defaults["lr"], "ent lr", m.ent_coef_optimizer.defaults)
print("mine betas", L.critic_opt.defaults["betas"], L.actor_opt.defaults["betas"], L.temperature.opt.defaults)

rng = np.random.default_rng(0)
N = 4000
th = rng.uniform(-np.pi, np.pi, N); thd = rng.uniform(-8, 8, N)
obs = np.stack([np.cos(th), np.sin(th), thd], 1).astype(np.float32)
acts = rng.uniform(-1, 1, (N, 1)).astype(np.float32)
rew = -(th**2 + 0.1 * thd**2 + 0.001 * (2 * acts[:, 0])**2).astype(np.float32)
nth = th + thd * 0.05; nobs = np.stack([np.cos(nth), np.sin(nth), np.clip(thd, -8, 8)], 1).astype(np.float32)
from stable_baselines3.common.type_aliases import ReplayBufferSamples

class FakeBuf:
    def __init__(self): self.idx = None
    def sample(self, bs, env=None):
        t = lambda x: torch.as_tensor(x)
        i = self.idx
        return ReplayBufferSamples(t(obs[i]), t(acts[i]), t(nobs[i]), t(np.zeros((len(i), 1), np.float32)), t(rew[i, None]), None)
buf = FakeBuf(); m.replay_buffer = buf
m._logger = __import__("stable_baselines3.common.logger", fromlist=["x"]).configure(None, [""])
probe = torch.as_tensor(obs[:64]); pa = torch.as_tensor(acts[:64])
with torch.no_grad():
    m.critic.set_bn_training_mode(False); m.actor.set_bn_training_mode(False)
    print("init dQ", (m.critic(probe, pa)[0][:, 0] * (1.0 if SCALE else (1 - G)) - L.critic.q1(probe, pa)[:, 0]).abs().max().item(),
          "dA", (torch.tanh(m.actor.mu(m.actor.latent_pi(probe)))[:, 0] - L.actor.deterministic(probe)[:, 0]).abs().max().item())
for step in range(int(sys.argv[2]) if len(sys.argv) > 2 else 30):
    buf.idx = rng.integers(0, N, 256)
    m.train(1, 256)
    b = {"obs": torch.as_tensor(obs[buf.idx]), "action": torch.as_tensor(acts[buf.idx]), "reward": torch.as_tensor(rew[buf.idx, None]) / ((1 - G) if SCALE else 1.0),
         "next_obs": torch.as_tensor(nobs[buf.idx]), "terminated": torch.zeros(256, 1), "fv": torch.zeros(256, 1)}
    L.update(b)
    with torch.no_grad():
        m.critic.set_bn_training_mode(False); m.actor.set_bn_training_mode(False)
        q_sb = m.critic(probe, pa)[0][:, 0] * (1.0 if SCALE else (1 - G))
        q_me = L.critic.q1(probe, pa)[:, 0]
        a_sb = torch.tanh(m.actor.mu(m.actor.latent_pi(probe)))[:, 0]
        a_me = L.actor.deterministic(probe)[:, 0]
    if step % 5 == 0 or step < 5:
        print(step, "dQ %.2e (|Q| %.3f)" % ((q_sb - q_me).abs().max(), q_sb.abs().mean()), "dA %.2e" % (a_sb - a_me).abs().max(),
              "alpha sb %.4f me %.4f" % (m.log_ent_coef.exp().item(), L.temperature.alpha.item() * ((1 - G) if SCALE else 1)))
