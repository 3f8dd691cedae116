"""torchrun-compatible data parallelism: active only when several processes are launched.

Each process trains on its own GPU when CUDA is available (``LOCAL_RANK`` picks it; NCCL
then carries the gradients), else on the CPU with gloo. ``STACKLENS_DEVICE=cpu`` forces the
CPU. Only rank 0 writes files; every collective below is called by all ranks alike.
"""
from __future__ import annotations

import os

import torch
import torch.distributed as dist


def device() -> torch.device:
    """This process's device: its local GPU under torchrun when CUDA is available, else CPU."""
    wanted = os.environ.get("STACKLENS_DEVICE", "").strip().lower()
    if wanted == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))


def backend(dev: torch.device) -> str:
    """NCCL moves CUDA tensors only; CPU tensors need gloo."""
    return "nccl" if dev.type == "cuda" else "gloo"


def world() -> tuple[int, int]:
    """(rank, world size); (0, 1) for a plain single process."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size > 1 and not dist.is_initialized():
        dev = device()
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend(dev))
    if size > 1:
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _active() -> bool:
    return dist.is_initialized() and dist.get_world_size() > 1


def is_main() -> bool:
    """True on the process that writes files (rank 0, or the only process)."""
    return not _active() or dist.get_rank() == 0


def wrap(model: torch.nn.Module) -> torch.nn.Module:
    if _active():
        dev = next(model.parameters()).device
        return torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[dev.index] if dev.type == "cuda" else None)
    return model


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def shard(indices: list[int], rank: int, size: int) -> list[int]:
    """This process's share of an epoch's indices (every process gets the same count)."""
    per = len(indices) // size
    return indices[rank * per:(rank + 1) * per] if size > 1 else indices


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


def _device_of_group() -> torch.device:
    return device() if dist.get_backend() == "nccl" else torch.device("cpu")


def average_gradients(params) -> None:
    """Average every parameter's gradient over the processes in one all-reduce. A parameter
    without a gradient on this rank (unused this step) contributes zeros, so all ranks always
    reduce the same tensors and never wait on each other."""
    if not _active():
        return
    params = [p for p in params if p.requires_grad]
    for p in params:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
    flat = torch.cat([p.grad.reshape(-1) for p in params])
    dist.all_reduce(flat)
    flat /= dist.get_world_size()
    offset = 0
    for p in params:
        n = p.grad.numel()
        p.grad.copy_(flat[offset:offset + n].view_as(p.grad))
        offset += n


def mean_over_ranks(total: float, count: int) -> float:
    """The mean of values summed to ``total`` over ``count`` items on each rank, over all ranks
    (the same float on every rank)."""
    if not _active():
        return total / count if count else 0.0
    t = torch.tensor([float(total), float(count)], dtype=torch.float64, device=_device_of_group())
    dist.all_reduce(t)
    return float(t[0] / t[1]) if t[1] > 0 else 0.0


def any_rank(flag: bool) -> bool:
    """True on every rank when ``flag`` is True on at least one."""
    if not _active():
        return flag
    t = torch.tensor([int(flag)], device=_device_of_group())
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def rank0_decides(flag: bool) -> bool:
    """Rank 0's ``flag`` on every rank (e.g. "the time limit is reached": all stop together)."""
    if not _active():
        return flag
    t = torch.tensor([int(flag)], device=_device_of_group())
    dist.broadcast(t, 0)
    return bool(t.item())


def average_weighted(tensors: list[torch.Tensor], weight: float) -> float:
    """Replace each tensor by the ``weight``-weighted mean of its values over the ranks, then
    broadcast rank 0's result so every rank holds bit-identical tensors. Returns the total
    weight."""
    if not _active():
        return weight
    dev = _device_of_group()
    w = torch.tensor([float(weight)], dtype=torch.float64, device=dev)
    dist.all_reduce(w)
    for t in tensors:
        buf = t.detach().to(dev, torch.float64) * weight
        dist.all_reduce(buf)
        buf /= max(float(w.item()), 1e-12)
        dist.broadcast(buf, 0)
        t.copy_(buf.to(t.device, t.dtype))
    return float(w.item())
