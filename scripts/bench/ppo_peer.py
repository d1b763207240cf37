#!/usr/bin/env python3
"""Plain PyTorch peer of `warpzone bench ppo`: one PPO epoch pass over a synthetic rollout,
doing the work warpzone's APPO-style learner does, in the same order:

1. score every step (and each segment's bootstrap frame) with the current network, no grad;
2. V-trace targets and advantages per segment (lambda in the traces, clipped ratios);
3. one epoch of shuffled minibatches: clipped surrogate, value loss, entropy bonus,
   per-minibatch advantage normalisation, global grad-norm clip 0.5, Adam (2.5e-4, eps 1e-5).

The network is the Nature CNN actor-critic (uint8 frames scaled on the device, 512-unit
shared layer, 7 logits and a value), orthogonally initialised as CleanRL does. The rollout
is rebuilt from host arrays each pass, as warpzone's learner builds it from received
segments. With --json the last line is {"samples_per_s": ...}.
"""
import argparse
import warnings
import json
import math
import time

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
import torch  # noqa: E402
import torch.nn as nn
import torch.nn.functional as F

SEGMENT = 128
ACTIONS = 7
GAMMA, LAMBDA, RHO_BAR, C_BAR = 0.99, 0.95, 1.0, 1.0
CLIP, VF_COEF, ENT_COEF, MAX_GRAD = 0.1, 0.5, 0.01, 0.5


def layer(m, gain):
    nn.init.orthogonal_(m.weight, gain)
    nn.init.zeros_(m.bias)
    return m


class ActorCritic(nn.Module):
    def __init__(self):
        super().__init__()
        g = math.sqrt(2)
        self.body = nn.Sequential(
            layer(nn.Conv2d(4, 32, 8, stride=4), g), nn.ReLU(),
            layer(nn.Conv2d(32, 64, 4, stride=2), g), nn.ReLU(),
            layer(nn.Conv2d(64, 64, 3, stride=1), g), nn.ReLU(),
            nn.Flatten(),
            layer(nn.Linear(64 * 7 * 7, 512), g), nn.ReLU(),
        )
        self.policy = layer(nn.Linear(512, ACTIONS), 0.01)
        self.value = layer(nn.Linear(512, 1), 1.0)

    def forward(self, x):
        h = self.body(x.float() * (1.0 / 255.0))
        return self.policy(h), self.value(h).squeeze(-1)


def vtrace(rewards, values, boot, done, log_rho):
    """[segments, T] tensors; returns (advantages, returns)."""
    rho = log_rho.exp()
    rho_c = rho.clamp(max=RHO_BAR)
    c = LAMBDA * rho.clamp(max=C_BAR)
    not_done = 1.0 - done
    next_v = torch.cat([values[:, 1:], boot[:, None]], 1)
    delta = rho_c * (rewards + GAMMA * not_done * next_v - values)
    acc = torch.zeros_like(boot)
    vs_minus_v = torch.empty_like(values)
    for t in reversed(range(values.shape[1])):
        acc = delta[:, t] + GAMMA * not_done[:, t] * c[:, t] * acc
        vs_minus_v[:, t] = acc
    vs = values + vs_minus_v
    next_vs = torch.cat([vs[:, 1:], boot[:, None]], 1)
    adv = rho_c * (rewards + GAMMA * not_done * next_vs - values)
    return adv.flatten(), vs.flatten()


def one_pass(net, opt, host, mb, dev, gen):
    # copy=True: the rollout is built anew each pass, as the learner builds it from the
    # segments it received.
    obs_h, boot_h, act_h, blp_h, rew_h, done_h = host
    segs = act_h.shape[0]
    obs = obs_h.to(dev, copy=True).view(-1, 4, 84, 84)
    boot_obs = boot_h.to(dev, copy=True)
    actions = act_h.to(dev, copy=True).flatten()
    behaviour = blp_h.to(dev, copy=True)
    rewards = rew_h.to(dev, copy=True)
    done = done_h.to(dev, copy=True)
    n = actions.shape[0]
    with torch.no_grad():
        lps, vals = [], []
        for s in range(0, n, 1024):
            logits, v = net(obs[s:s + 1024])
            lps.append(F.log_softmax(logits, -1).gather(1, actions[s:s + 1024, None]).squeeze(1))
            vals.append(v)
        old_lp, old_v = torch.cat(lps), torch.cat(vals)
        _, boot = net(boot_obs)
        adv, ret = vtrace(rewards, old_v.view(segs, -1), boot, done,
                          old_lp.view(segs, -1) - behaviour)
    order = torch.randperm(n, generator=gen).to(dev)
    stats = []
    for s in range(0, n, mb):
        idx = order[s:s + mb]
        logits, v = net(obs[idx])
        logp = F.log_softmax(logits, -1)
        taken = logp.gather(1, actions[idx, None]).squeeze(1)
        log_ratio = taken - old_lp[idx]
        ratio = log_ratio.exp()
        a = adv[idx]
        a = (a - a.mean()) / (a.std() + 1e-8)
        pg = -torch.min(a * ratio, a * ratio.clamp(1 - CLIP, 1 + CLIP)).mean()
        v_loss = 0.5 * F.mse_loss(v, ret[idx])
        entropy = -(logp.exp() * logp).sum(-1).mean()
        loss = pg + VF_COEF * v_loss - ENT_COEF * entropy
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), MAX_GRAD)
        opt.step()
        with torch.no_grad():
            kl = ((ratio - 1) - log_ratio).mean()
            frac = ((ratio - 1).abs() > CLIP).float().mean()
        # Read on the host per minibatch, as the learner logs them.
        stats.append((pg.item(), v_loss.item(), entropy.item(), kl.item(), frac.item()))
    return stats


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--steps", type=int, default=1024)
    ap.add_argument("--minibatch", type=int, default=256)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    dev = torch.device("cuda" if a.device == "auto" and torch.cuda.is_available() else
                       ("cpu" if a.device == "auto" else a.device))
    torch.manual_seed(0)
    net = ActorCritic().to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=2.5e-4, eps=1e-5)
    segs = max(1, -(-a.steps // SEGMENT))
    host = (
        torch.randint(0, 256, (segs, SEGMENT, 4, 84, 84), dtype=torch.uint8),
        torch.randint(0, 256, (segs, 4, 84, 84), dtype=torch.uint8),
        torch.randint(0, ACTIONS, (segs, SEGMENT)),
        torch.full((segs, SEGMENT), -math.log(ACTIONS)),
        torch.rand(segs, SEGMENT) * 2 - 1,
        (torch.arange(SEGMENT)[None, :].repeat(segs, 1) % 97 == 96).float(),
    )
    gen = torch.Generator().manual_seed(1)
    for _ in range(a.warmup):
        one_pass(net, opt, host, a.minibatch, dev, gen)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    passes = 0
    t0 = time.perf_counter()
    while passes == 0 or time.perf_counter() - t0 < a.seconds:
        one_pass(net, opt, host, a.minibatch, dev, gen)
        passes += 1
    if dev.type == "cuda":
        torch.cuda.synchronize()
    secs = time.perf_counter() - t0
    rate = passes * segs * SEGMENT / secs
    if a.json:
        print(json.dumps({"samples_per_s": rate, "passes": passes, "device": str(dev),
                          "steps": segs * SEGMENT, "minibatch": a.minibatch,
                          "threads": torch.get_num_threads()}))
    else:
        print(f"pytorch ppo peer: {rate:.0f} samples/s ({dev}, {segs * SEGMENT} steps, "
              f"minibatch {a.minibatch}, {torch.get_num_threads()} threads)")


if __name__ == "__main__":
    main()
