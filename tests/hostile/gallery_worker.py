"""A process of the issue-11 gallery stress test: ``writer ROOT NAME ROUNDS PER_ROUND`` opens the
gallery, saves PER_ROUND pictures, closes it, ROUNDS times, printing ``saved ID`` or
``failed MESSAGE`` per picture; ``reopener ROOT STOPFILE`` opens and closes it (running the
recovery each time) until STOPFILE exists, printing ``opened N`` at the end."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from app.errors import StorageError
from app.gallery.store import GalleryStore

WAIT_S = 120.0


def writer(root: str, name: str, rounds: int, per_round: int) -> None:
    seed = sum(name.encode())
    for r in range(rounds):
        try:
            store = GalleryStore(root, budget_bytes=None, reserve_bytes=None, lock_timeout_s=WAIT_S)
        except StorageError as e:
            for _ in range(per_round):
                print(f"failed {e}", flush=True)
            continue
        with store:
            for k in range(per_round):
                image = np.random.default_rng([seed, r, k]).integers(0, 256, (48, 64, 3), dtype=np.uint8)
                try:
                    entry = store.add(image, {"writer": name, "round": r, "k": k})
                    print(f"saved {entry.id}", flush=True)
                except StorageError as e:
                    print(f"failed {e}", flush=True)


def reopener(root: str, stop: str) -> None:
    opened = 0
    while not Path(stop).exists():
        with GalleryStore(root, budget_bytes=None, reserve_bytes=None, lock_timeout_s=WAIT_S) as store:
            opened += 1
            store.scan()
        time.sleep(0.01)
    print(f"opened {opened}", flush=True)


if __name__ == "__main__":
    role, *args = sys.argv[1:]
    if role == "writer":
        writer(args[0], args[1], int(args[2]), int(args[3]))
    else:
        reopener(*args)
