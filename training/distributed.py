"""Multi-process training on CPU (``torchrun --nproc_per_node K``, gloo): the one setup both trainers use.

Without torchrun (or with one process) every helper is a no-op and the trainers run as a single process.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


def world_size() -> int:
    """Processes launched together (torchrun's ``WORLD_SIZE``; 1 without torchrun)."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def setup() -> tuple[int, int]:
    """(rank, world size); initialises the gloo process group when several processes were launched."""
    world = world_size()
    if world == 1:
        return 0, 1
    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return dist.get_rank(), dist.get_world_size()


def rank() -> int:
    """This process's rank (0 when not distributed)."""
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def teardown() -> None:
    """Destroy the process group if one was initialised."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(world: int) -> None:
    if world > 1:
        dist.barrier()


def average_gradients(module: torch.nn.Module, world: int) -> None:
    """All-reduce each parameter's gradient and divide by ``world`` (DDP's maths, written out)."""
    if world == 1:
        return
    for prm in module.parameters():
        if prm.grad is not None:
            dist.all_reduce(prm.grad)
            prm.grad /= world


def any_process(flag: bool, world: int) -> bool:
    """True on every process when any process says so (so all processes stop together)."""
    if world == 1:
        return flag
    t = torch.tensor([float(flag)])
    dist.all_reduce(t)
    return bool(t.item() > 0)


def launch_command(module: str) -> str:
    """How this process was launched, for the training command recorded in checkpoints."""
    world = world_size()
    return (f"torchrun --nproc_per_node {world} -m {module}" if world > 1 else f"python -m {module}")


def gather(tensor: torch.Tensor, world: int) -> list[torch.Tensor]:
    """Every process's ``tensor`` (same shape on all), in rank order; ``[tensor]`` when not distributed."""
    if world == 1:
        return [tensor]
    out = [torch.zeros_like(tensor) for _ in range(world)]
    dist.all_gather(out, tensor)
    return out
