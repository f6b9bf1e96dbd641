#!/usr/bin/env python
"""A plain single-file SAC in CleanRL's shape: the "no framework" yardstick of
``benchmarks/throughput.py``.

    python benchmarks/plain_sac.py --task Hopper-v4 --total-steps 20000 --seed 0

One EnvPool environment, a NumPy ring buffer, a tanh-Gaussian actor (log std clipped to
[-20, 2]) and twin critics (ReLU MLPs), ``torch.optim.Adam``, a fixed temperature, one
gradient step per env step and a Polyak update after each: the paper's SAC settings (Table 3:
256x256, batch 256, lr 1e-3, gamma 0.99, tau 0.005, alpha 0.2, 10^4 uniform-random steps) with
Tianshou's TanhNormal policy, and nothing else: no evaluation, no logging, no checkpoints, no
checks. It prints each finished training episode's return and the learning phase's steps/s.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class Args:
    task: str = "Hopper-v4"
    seed: int = 0
    total_steps: int = 20_000
    start_steps: int = 10_000
    buffer_size: int = 1_000_000
    batch_size: int = 256
    hidden: int = 256
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    alpha: float = 0.2
    threads: int = 1


def mlp(n_in: int, n_out: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, n_out),
    )  # fmt: skip


class Actor(nn.Module):
    """a = tanh(u), u ~ N(mean(s), std(s)); log pi(a|s) with tanh's change of variables."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, 2 * act_dim, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.trunk(obs).chunk(2, dim=-1)
        log_std = log_std.clamp(-20.0, 2.0)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        act = torch.tanh(u)
        log_prob = -0.5 * ((u - mean) / std).pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        log_prob = log_prob - torch.log(1.0 - act.pow(2) + 1e-6)
        return act, log_prob.sum(-1)


class Buffer:
    """A FIFO ring of transitions in NumPy arrays; uniform mini-batches."""

    def __init__(self, size: int, obs_dim: int, act_dim: int, seed: int) -> None:
        self.obs = np.zeros((size, obs_dim), np.float32)
        self.next_obs = np.zeros((size, obs_dim), np.float32)
        self.act = np.zeros((size, act_dim), np.float32)
        self.rew = np.zeros(size, np.float32)
        self.term = np.zeros(size, np.float32)
        self.size, self.pos, self.full = size, 0, False
        self.rng = np.random.default_rng(seed)

    def add(
        self, obs: np.ndarray, act: np.ndarray, rew: float, nxt: np.ndarray, term: bool
    ) -> None:
        i = self.pos
        self.obs[i], self.act[i], self.rew[i], self.next_obs[i], self.term[i] = (
            obs,
            act,
            rew,
            nxt,
            term,
        )
        self.pos = (i + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, n: int) -> tuple[torch.Tensor, ...]:
        idx = self.rng.integers(0, self.size if self.full else self.pos, n)
        arrays = (self.obs, self.act, self.rew, self.next_obs, self.term)
        return tuple(torch.from_numpy(a[idx]) for a in arrays)


class PlainSAC:
    """The whole agent; :meth:`warmup` and :meth:`step` are what the benchmark times."""

    def __init__(self, args: Args) -> None:
        import envpool

        torch.set_num_threads(args.threads)
        torch.manual_seed(args.seed)
        self.args = args
        self.env = envpool.make_gymnasium(args.task, num_envs=1, seed=args.seed)
        space = self.env.action_space
        self.low, self.high = space.low, space.high
        self.space_rng = np.random.default_rng(args.seed)
        obs_dim, act_dim = self.env.observation_space.shape[0], space.shape[0]
        self.actor = Actor(obs_dim, act_dim, args.hidden)
        self.q1, self.q2 = (
            mlp(obs_dim + act_dim, 1, args.hidden),
            mlp(obs_dim + act_dim, 1, args.hidden),
        )
        self.q1_target, self.q2_target = (
            mlp(obs_dim + act_dim, 1, args.hidden),
            mlp(obs_dim + act_dim, 1, args.hidden),
        )
        self.q1_target.load_state_dict(self.q1.state_dict())
        self.q2_target.load_state_dict(self.q2.state_dict())
        self.critic_params = [*self.q1.parameters(), *self.q2.parameters()]
        self.target_params = [*self.q1_target.parameters(), *self.q2_target.parameters()]
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=args.lr)
        self.critic_opt = torch.optim.Adam(self.critic_params, lr=args.lr)
        self.buffer = Buffer(args.buffer_size, obs_dim, act_dim, args.seed)
        self.obs, _ = self.env.reset()
        self.episode_return, self.returns = 0.0, []

    def _env_step(self, act: np.ndarray) -> None:
        """Step with ``act`` in [-1, 1] (scaled to the action bounds); store; reset at an end."""
        env_act = self.low + (act + 1.0) * 0.5 * (self.high - self.low)
        nxt, rew, term, trunc, _ = self.env.step(env_act[None])
        self.buffer.add(self.obs[0], act, float(rew[0]), nxt[0], bool(term[0]))
        self.episode_return += float(rew[0])
        if term[0] or trunc[0]:
            self.returns.append(self.episode_return)
            self.episode_return = 0.0
            nxt, _ = self.env.reset()
        self.obs = nxt

    def warmup(self, n: int) -> None:
        """``n`` uniform-random steps."""
        for _ in range(n):
            self._env_step(self.space_rng.uniform(-1.0, 1.0, self.low.shape).astype(np.float32))

    def step(self) -> None:
        """One env step with a ~ pi(.|s), then one SAC update."""
        with torch.no_grad():
            act, _ = self.actor(torch.as_tensor(self.obs, dtype=torch.float32))
        self._env_step(act[0].numpy())
        self.update()

    def update(self) -> None:
        a = self.args
        obs, act, rew, nxt, term = self.buffer.sample(a.batch_size)
        with torch.no_grad():
            act2, logp2 = self.actor(nxt)
            x2 = torch.cat([nxt, act2], -1)
            q_next = torch.min(self.q1_target(x2), self.q2_target(x2)).squeeze(-1)
            target = rew + a.gamma * (1.0 - term) * (q_next - a.alpha * logp2)
        x = torch.cat([obs, act], -1)
        q1, q2 = self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)
        critic_loss = (q1 - target).pow(2).mean() + (q2 - target).pow(2).mean()
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        pi, logp = self.actor(obs)
        xp = torch.cat([obs, pi], -1)
        actor_loss = (a.alpha * logp - torch.min(self.q1(xp), self.q2(xp)).squeeze(-1)).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()
        with torch.no_grad():
            for target_p, p in zip(self.target_params, self.critic_params):
                target_p.lerp_(p, a.tau)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name, value in vars(Args()).items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    args = Args(**vars(p.parse_args()))
    agent = PlainSAC(args)
    agent.warmup(args.start_steps)
    t0, shown = time.perf_counter(), 0
    for step in range(args.start_steps, args.total_steps):
        agent.step()
        for ret in agent.returns[shown:]:
            print(f"env_step {step + 1:>8d} | episode return {ret:9.2f}", flush=True)
        shown = len(agent.returns)
    learning = args.total_steps - args.start_steps
    print(f"{learning / (time.perf_counter() - t0):.1f} learning steps/s", flush=True)


if __name__ == "__main__":
    main()
