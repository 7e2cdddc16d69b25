"""Where a torch learner runs: ``--device auto|cpu|cuda[:N]``, said once.

torch is imported where it is used: the command-line parsers read DEVICE_CHOICES
without paying for it."""

from __future__ import annotations

__all__ = ["DEVICE_CHOICES", "default_threads", "resolve_device", "to_cpu"]

DEVICE_CHOICES = ("auto", "cpu", "cuda")

# Algorithms whose networks gain from every CPU core: ppo-batched's minibatches of 4,096
# (measured on 2 cores: the twin at B = 1,024 went from 0.68 to 0.91 of in-process with a
# 2-thread agent, docs/performance.md); the paper's 50-unit networks at B = 16 run
# fastest on one.
_ALL_CORES = frozenset({"ppo-batched"})


def default_threads(algo: str | None) -> int:
    """torch's CPU threads for ``algo`` when the user gives none."""
    import os

    if algo in _ALL_CORES:
        return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                   else (os.cpu_count() or 1))
    return 1


def resolve_device(device):
    import torch

    """``auto``: CUDA where torch sees a GPU, else the CPU; ``cpu``; ``cuda[:N]``.

    Raises ValueError naming the device when it is not one of these or is absent."""
    name = "auto" if device is None else str(device)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit()):
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r}: torch sees no CUDA GPU on this machine "
                             f"(torch {torch.__version__}); use 'cpu' or 'auto'")
        return torch.device(name)
    raise ValueError(f"device must be 'auto', 'cpu' or 'cuda[:N]', got {device!r}")


def to_cpu(obj, copy: bool = True):
    """A checkpoint's tree with every tensor on the CPU: a run trained on a GPU resumes
    and evaluates on a machine without one. ``copy=False`` keeps CPU tensors as they
    are (for a tree that is already a copy)."""
    import torch

    if isinstance(obj, torch.Tensor):
        return obj.detach().to("cpu", copy=copy)
    if isinstance(obj, dict):
        return {k: to_cpu(v, copy) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(to_cpu(v, copy) for v in obj)
    return obj
