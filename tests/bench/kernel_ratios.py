"""The compositor's kernels as a shot calls them, against a copy of the same bytes.

:func:`recording` wraps the fused kernels of :mod:`app.compose.kernels` while a shot runs and keeps
the arguments of each one's last call (copies); :func:`ratios` then times each kernel on exactly
those arrays beside a numpy copy of every array it reads or writes (each copied once into a
scratch array of its size: the same bytes through memory), interleaved round by round so a burst
of other work on this shared machine hits both sides alike, and gives the median ratio.
"""

from __future__ import annotations

import contextlib
import os
import statistics

import numpy as np

from tests.bench.harness import Bench

#: The kernels a shot calls, and which of their results they write (for the copy of the bytes).
KERNELS = ("matte_scene_under", "accumulate_under", "picture", "linearise")


def _copy_arg(value):
    return value.copy() if isinstance(value, np.ndarray) else value


@contextlib.contextmanager
def recording():
    """``with recording() as calls:`` a shot; ``calls[name] = (args, kwargs, result)`` of each
    kernel's last call (arrays copied: the accumulators change after the call)."""
    from app.compose import kernels

    calls: dict[str, tuple] = {}
    originals = {name: getattr(kernels, name) for name in KERNELS}

    def wrap(name, function):
        def recorded(*args, **kwargs):
            before = ([_copy_arg(a) for a in args], {k: _copy_arg(v) for k, v in kwargs.items()})
            result = function(*args, **kwargs)
            calls[name] = (*before, result)
            return result
        return recorded

    for name, function in originals.items():
        setattr(kernels, name, wrap(name, function))
    try:
        yield calls
    finally:
        for name, function in originals.items():
            setattr(kernels, name, function)


def _arrays(value) -> list[np.ndarray]:
    if isinstance(value, np.ndarray):
        return [value] if value.size > 1 else []
    if isinstance(value, (tuple, list)):
        return [a for v in value for a in _arrays(v)]
    return []


def ratios(calls: dict, *, rounds: int = 7, repeat: int = 5) -> dict[str, dict]:
    """For each recorded kernel: its median time, the copy's, their ratio (median over ``rounds``
    interleaved rounds, each the median of ``repeat`` runs), the bytes it touches, and the
    ratio against copying its layer's colour and alpha only (the issue's first reference)."""
    from app.compose import kernels

    results = {}
    for name, (args, kwargs, result) in calls.items():
        function = getattr(kernels, name)
        touched = _arrays(args) + _arrays(list(kwargs.values())) + _arrays(result)
        scratch = [np.empty_like(a) for a in touched]
        layer = [a for a in touched if a.ndim == 3 and a.shape[2] == 3][:1] + \
                [a for a in touched if a.ndim == 2][:1]
        layer_scratch = [np.empty_like(a) for a in layer]

        def run_kernel():
            function(*args, **kwargs)

        def copy_touched():
            for source, target in zip(touched, scratch):
                np.copyto(target, source)

        def copy_layer():
            for source, target in zip(layer, layer_scratch):
                np.copyto(target, source)

        run_kernel(), copy_touched(), copy_layer()
        per_round = []
        for _ in range(rounds):
            t_copy = _median_time(copy_touched, repeat)
            t_kernel = _median_time(run_kernel, repeat)
            t_layer = _median_time(copy_layer, repeat)
            per_round.append((t_kernel, t_copy, t_layer))
        t_kernel = statistics.median(r[0] for r in per_round)
        results[name] = {
            "kernel_ms": 1e3 * t_kernel,
            "copy_ms": 1e3 * statistics.median(r[1] for r in per_round),
            "ratio": statistics.median(r[0] / r[1] for r in per_round),
            "ratios": [r[0] / r[1] for r in per_round],
            "ratio_layer_copy": statistics.median(r[0] / r[2] for r in per_round),
            "mb": sum(a.nbytes for a in touched) / 1e6,
            "shapes": [tuple(a.shape) for a in touched],
            "load": os.getloadavg()[0],
        }
    return results


def _median_time(fn, repeat: int) -> float:
    return Bench.timeit(fn, repeat=repeat, warmup=0)