"""Helpers shared by tests: small datasets written through the public writer."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd

from benchmark.data.format import DatasetWriter, SplitArrays


def random_walks(n: int, steps: int, rng: np.random.Generator, dt: float = 0.1) -> np.ndarray:
    """(n, steps, 2) pedestrian-like tracks: walking at 0-2 m/s with gentle turns; a third
    of them start from standstill half-way, so constant velocity fails on those."""
    speed = rng.uniform(0.0, 2.0, size=(n, 1))
    heading = rng.uniform(-np.pi, np.pi, size=(n, 1)) + np.cumsum(
        rng.normal(0.0, 0.05, size=(n, steps)), axis=1
    )
    starts = rng.random(n) < 1 / 3
    moving = np.ones((n, steps))
    moving[starts, : steps // 2] = 0.0
    velocity = speed[..., None] * moving[..., None] * np.stack(
        [np.cos(heading), np.sin(heading)], axis=-1
    )
    origin = rng.uniform(-20, 20, size=(n, 1, 2))
    return origin + np.cumsum(velocity * dt, axis=1)


def write_tiny_dataset(
    out: Path,
    *,
    seed: int = 0,
    counts: dict[str, int] | None = None,
    history_steps: int = 10,
    future_steps: int = 30,
    rate_hz: float = 10.0,
    horizons_s: tuple[float, ...] = (1.0, 2.0, 3.0),
    crop_size: int | None = 16,
    with_keypoints: bool = True,
    name: str = "tiny",
    subsets: dict[str, list[int]] | None = None,
    with_views: bool = True,
) -> Path:
    """A small dataset of random walks; ``subsets`` adds evaluation sets: name -> sorted rows
    of the test split (an empty list gives an empty set); with crops, ``with_views`` adds
    random camera views (positions within 30 m, any bearing)."""
    rng = np.random.default_rng(seed)
    counts = counts or {"train": 64, "val": 16, "test": 48}
    steps = history_steps + future_steps
    next_instance = 0
    tracks, frames = [], []
    with DatasetWriter(out, name=name, crop_size=crop_size, with_keypoints=with_keypoints) as w:
        for split, n in counts.items():
            walks = random_walks(n, steps, rng, dt=1.0 / rate_hz)
            track_id = np.arange(next_instance, next_instance + n, dtype=np.int64)
            crop_index = np.full((n, history_steps), -1, dtype=np.int64)
            if crop_size is not None:
                crops = rng.integers(0, 256, size=(n * history_steps, crop_size, crop_size, 3),
                                     dtype=np.uint8)
                keypoints = None
                if with_keypoints:
                    keypoints = rng.random((n * history_steps, 17, 3), dtype=np.float32)
                first = w.append_crops(crops, keypoints)
                crop_index = first + np.arange(n * history_steps).reshape(n, history_steps)
            w.write_split(split, SplitArrays(
                history=walks[:, :history_steps].copy(),
                future=walks[:, history_steps:].copy(),
                crop_index=crop_index.astype(np.int64),
                instance_id=track_id.copy(),
                track_id=track_id,
            ))
            tracks.append(pd.DataFrame({"track_id": track_id, "split": split}))
            frames.append(pd.DataFrame({"track_id": np.repeat(track_id, steps),
                                        "step": np.tile(np.arange(steps), n)}))
            next_instance += n
        w.write_table("tracks", pd.concat(tracks, ignore_index=True))
        w.write_table("frames", pd.concat(frames, ignore_index=True))
        views = None
        if crop_size is not None and with_views:
            views = np.concatenate([rng.uniform(-30, 30, size=(w.num_crops, 2)),
                                    rng.uniform(-np.pi, np.pi, size=(w.num_crops, 1))], axis=1)
        w.finish(source={"kind": "test", "seed": seed}, builder={}, rate_hz=rate_hz,
                 history_steps=history_steps, future_steps=future_steps, horizons_s=horizons_s,
                 views=views, subsets={k: (np.asarray(rows, dtype=np.int64), {"kind": "test"})
                          for k, rows in (subsets or {}).items()})
    return out


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (Linux /proc)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@contextmanager
def not_a_dask_scheduler(kind: str) -> Iterator[str]:
    """The address of a service on 127.0.0.1 that is not a Dask scheduler: an HTTP server
    (it waits for a request line that never comes) or one that answers every connection
    with an HTTP error at once."""
    import http.server
    import socket
    import threading

    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:  # the test reads pedbench's stderr
            pass

    if kind == "http":
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        try:
            yield f"tcp://127.0.0.1:{server.server_address[1]}"
        finally:
            server.shutdown()
            server.server_close()
        return
    listener = socket.create_server(("127.0.0.1", 0))

    def answer() -> None:
        while True:
            try:
                connection, _ = listener.accept()
            except OSError:
                return
            connection.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")
            connection.close()

    threading.Thread(target=answer, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    finally:
        listener.close()
