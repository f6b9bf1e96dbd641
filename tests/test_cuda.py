"""The engine on CUDA (``--device cuda``): skipped where torch sees no CUDA device.

``benchmarks/device_check.sh`` runs these first on a GPU machine (``pytest -m cuda``). They
check that every tensor of the update lives on the device, that a group update on CUDA agrees
with the same update on the CPU (different kernels: a loose tolerance), and that a tiny run
trains and writes its files on CUDA.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from harness.batches import gather_batch
from harness.config import Config
from harness.engine import execute
from harness.envs import make_envs
from harness.policy import build_algorithm
from harness.seeding import seed_everything
from harness.update import GroupedSAC
from tests.helpers import TINY_CONFIG

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]
CUDA = torch.device("cuda")


def cpu_group(dist: str) -> GroupedSAC:
    cfg = Config(dist=dist, hidden_sizes=[64, 64], ad_backend="torch", envpool=False)
    envs = make_envs(cfg.task, 0, 1, False)
    algos = []
    for seed in (0, 1):
        seed_everything(seed)
        algos.append(build_algorithm(cfg, envs, torch.device("cpu")))
    return GroupedSAC(algos, noise="per_member", generators=[torch.Generator() for _ in algos])


@pytest.mark.parametrize("dist", ["beta_omt", "tanh_normal", "beta_ad"])
def test_group_on_cuda_agrees_with_cpu(dist: str) -> None:
    """The same weights on both devices give the same actor outputs and Q-values (to float32
    kernel rounding); updates on CUDA keep every tensor there and stay finite."""
    from benchmarks.grouped_update import random_buffer

    group = cpu_group(dist)
    gpu = copy.deepcopy(group).to(CUDA)
    gpu.generators = [torch.Generator(device=CUDA).manual_seed(k) for k in range(2)]
    buffer = random_buffer(1000, 0, 11, 3)
    idx = [np.random.default_rng(k).integers(0, 1000, 64) for k in range(2)]
    batch_cpu = gather_batch([buffer, buffer], idx, torch.device("cpu"))
    batch_gpu = gather_batch([buffer, buffer], idx, CUDA)
    with torch.no_grad():
        for a, b in zip(group.actor_raw(batch_cpu.obs), gpu.actor_raw(batch_gpu.obs)):
            torch.testing.assert_close(b.cpu(), a, rtol=1e-4, atol=1e-5)
        q_cpu = group.q_values(batch_cpu.obs, batch_cpu.act)
        q_gpu = gpu.q_values(batch_gpu.obs, batch_gpu.act)
        for a, b in zip(q_cpu, q_gpu):
            torch.testing.assert_close(b.cpu(), a, rtol=1e-4, atol=1e-5)
    for _ in range(5):
        stats = gpu.update(batch_gpu)
        assert bool(stats.finite.all())
    tensors = [*gpu.parameters(), *gpu.buffers()]
    for optim in (gpu.actor_optim, gpu.critic_optim):
        tensors += [v for state in optim.state.values() for v in state.values()]
    assert all(t.device.type == "cuda" for t in tensors if t.dim() > 0)


def test_tiny_run_on_cuda(tmp_path: Path) -> None:
    extra = {"total_steps": 400, "test_episodes": 1, "buffer_size": 1000, "device": "cuda"}
    cfg = Config(**{**TINY_CONFIG, **extra, "logdir": str(tmp_path)})
    assert execute(cfg, [0, 1]) == 0
    for seed in (0, 1):
        run = next(tmp_path.rglob(f"seed_{seed}"))
        result = json.loads((run / "result.json").read_text())
        assert result["status"] == "finished"
        config = json.loads((run / "config.json").read_text())
        assert config["machine"].get("gpu_name")
