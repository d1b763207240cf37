#!/usr/bin/env python3
"""Plain PyTorch peer of `warpzone bench learner`: the same DDQN update on the Nature CNN
(uint8 input scaled on the device, Huber loss with importance weights, double-Q target,
Adam, grad-norm clip 10) on one synthetic batch resident on the device.

With --json the last line is {"updates_per_s": ...}.
"""
import argparse
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class NatureCNN(nn.Module):
    def __init__(self, stack=4, actions=7):
        super().__init__()
        self.c1 = nn.Conv2d(stack, 32, 8, stride=4)
        self.c2 = nn.Conv2d(32, 64, 4, stride=2)
        self.c3 = nn.Conv2d(64, 64, 3, stride=1)
        self.fc = nn.Linear(64 * 7 * 7, 512)
        self.out = nn.Linear(512, actions)

    def forward(self, x):
        x = x.float() * (1.0 / 255.0)
        x = F.relu(self.c1(x))
        x = F.relu(self.c2(x))
        x = F.relu(self.c3(x))
        x = F.relu(self.fc(x.flatten(1)))
        return self.out(x)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--amp", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    dev = torch.device("cuda" if a.device == "auto" and torch.cuda.is_available() else
                       ("cpu" if a.device == "auto" else a.device))
    torch.manual_seed(0)
    online = NatureCNN().to(dev)
    target = NatureCNN().to(dev)
    target.load_state_dict(online.state_dict())
    for p in target.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam(online.parameters(), lr=1e-4, eps=1.5e-4)
    b = a.batch
    obs = torch.randint(0, 256, (b, 4, 84, 84), dtype=torch.uint8, device=dev)
    nxt = torch.randint(0, 256, (b, 4, 84, 84), dtype=torch.uint8, device=dev)
    act = torch.randint(0, 7, (b,), device=dev)
    ret = torch.rand(b, device=dev) * 2 - 1
    disc = torch.full((b,), 0.99, device=dev)
    w = torch.rand(b, device=dev) * 0.5 + 0.5

    def step():
        with torch.autocast(device_type="cuda", enabled=a.amp and dev.type == "cuda"):
            q = online(obs).gather(1, act[:, None]).squeeze(1).float()
            with torch.no_grad():
                a_star = online(nxt).argmax(1, keepdim=True)
                y = ret + disc * target(nxt).gather(1, a_star).squeeze(1).float()
        loss = (w * F.smooth_l1_loss(q, y, reduction="none")).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(online.parameters(), 10.0)
        opt.step()
        return loss

    for _ in range(a.warmup):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < a.seconds:
        loss = step()
        n += 1
    loss.item()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    ups = n / (time.perf_counter() - t0)
    if a.json:
        print(json.dumps({"updates_per_s": ups, "device": str(dev), "batch": b, "threads": torch.get_num_threads()}))
    else:
        print(f"pytorch peer: {ups:.1f} updates/s ({dev}, batch {b}, {torch.get_num_threads()} threads)")


if __name__ == "__main__":
    main()
