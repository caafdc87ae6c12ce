"""torch DDP (gloo, 2 CPU processes) through the training step gives the parameters of 1 process on the
concatenated batch: each rank takes its slice of the global batch and DDP averages the gradients."""

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp
from fixtures import write_tiny_suite
from torch import nn

from tracepolicy.training.dataset import BatchIndexSampler, DemoDataset
from tracepolicy.training.loop import LossModule, init_distributed, train_step

STEPS, PER_RANK = 5, 6


class StateToAction(nn.Module):
    """A deterministic loss (no diffusion noise) so 1- and 2-process runs must agree exactly."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.net = nn.Sequential(nn.Linear(16, 32), nn.Tanh(), nn.Linear(32, 7))

    def compute_loss(self, batch):
        pred = self.net(batch["state"].flatten(1))
        return ((pred - batch["action"][:, 1]) ** 2).mean()


def _run(files, rank, world, port, out):
    torch.set_num_threads(1)
    if world > 1:
        os.environ.update(
            MASTER_ADDR="127.0.0.1",
            MASTER_PORT=str(port),
            WORLD_SIZE=str(world),
            RANK=str(rank),
            LOCAL_RANK=str(rank),
        )
        rank, world, _ = init_distributed()
    dataset = DemoDataset(files, image_size=32, require_traces=False, progress=False)
    policy = StateToAction()
    model = LossModule(policy)
    if world > 1:
        model = nn.parallel.DistributedDataParallel(model)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    sampler = BatchIndexSampler(
        len(dataset), PER_RANK * (2 // world), seed=1, rank=rank, world_size=world
    )
    for step in range(STEPS):
        train_step(model, dataset.get_batch(sampler.indices(step)), opt, sched, 1.0, step)
    if rank == 0:
        torch.save({k: v.clone() for k, v in policy.state_dict().items()}, out)
    if world > 1:
        torch.distributed.destroy_process_group()


def _worker(rank, files, port, out):
    _run(files, rank, 2, port, out)


@pytest.mark.slow
def test_two_process_ddp_matches_one_process(tmp_path):
    files = write_tiny_suite(tmp_path, tasks=(0,), lengths=(20, 27), size=32, sidecars=False)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_worker, args=(files, port, tmp_path / "ddp.pt"), nprocs=2, join=True)
    _run(files, 0, 1, port, tmp_path / "single.pt")
    ddp, single = torch.load(tmp_path / "ddp.pt"), torch.load(tmp_path / "single.pt")
    start = StateToAction().state_dict()
    for k in single:
        assert not torch.equal(single[k], start[k])  # it trained
        torch.testing.assert_close(ddp[k], single[k], rtol=1e-5, atol=1e-6)
