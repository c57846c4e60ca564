"""Loads an export with LeRobot's own dataset classes and prints what a trainer would see.

Run by the LeRobot environment's python (`tests.workers.export.lerobot_env`), not by the
project's: ``python lerobot_driver.py ROOT``. Prints one JSON object.

torchvision: LeRobot's dataset module imports it at the top, for image transforms and video
decoding. The registry's torchvision wheels are built against the CUDA torch, and their
operators fail to register beside the CPU torch this environment shares with the project
(``operator torchvision::nms does not exist``), so empty stand-in modules are registered
under its name before LeRobot is imported. An export without videos never reaches them;
everything below (metadata, tasks, episodes, parquet through ``datasets``, item tensors)
is LeRobot's own code.

Videos: LeRobot decodes them with torchcodec or torchvision, neither of which loads here,
so for an export with videos the one function that decodes (``decode_video_frames``, as
``lerobot_dataset`` calls it) is replaced by a PyAV decoder with LeRobot's contract: the
frames nearest the queried timestamps, refused beyond ``tolerance_s``, as (N, C, H, W)
float32 in [0, 1]. Which file LeRobot opens for an episode and which timestamps it queries
(the episode's ``from_timestamp`` plus the frame's ``timestamp``) are LeRobot's own code;
the driver reports them with the frame each one decoded to.
"""

import importlib.machinery
import json
import sys
import types


def _stand_in_torchvision() -> None:
    for name in (
        "torchvision",
        "torchvision.transforms",
        "torchvision.transforms.v2",
        "torchvision.io",
    ):
        module = types.ModuleType(name)
        module.__path__ = []
        module.__spec__ = importlib.machinery.ModuleSpec(name, None)
        sys.modules[name] = module
    sys.modules["torchvision"].transforms = sys.modules["torchvision.transforms"]


DECODED: list[dict[str, object]] = []


def _pyav_decode(video_path, timestamps, tolerance_s, backend=None):  # type: ignore[no-untyped-def]
    import av
    import numpy as np
    import torch

    with av.open(str(video_path)) as container:
        stream = container.streams.video[0]
        decoded = [
            (float(f.pts * f.time_base), f.to_ndarray(format="rgb24"))
            for f in container.decode(stream)
        ]
    times = np.array([t for t, _ in decoded])
    images = []
    for ts in timestamps:
        k = int(np.argmin(np.abs(times - ts)))
        if abs(times[k] - ts) > tolerance_s:
            raise AssertionError(f"no frame within {tolerance_s} s of {ts} in {video_path}")
        DECODED.append(
            {"path": str(video_path), "timestamp": float(ts), "frame": k, "frames": len(decoded)}
        )
        images.append(torch.from_numpy(decoded[k][1]).permute(2, 0, 1).float() / 255)
    return torch.stack(images)


def main(root: str) -> None:
    _stand_in_torchvision()
    import lerobot.datasets.lerobot_dataset as lerobot_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("dfactory/export", root=root)
    if meta.video_keys:
        lerobot_dataset.decode_video_frames = _pyav_decode
    dataset = LeRobotDataset("dfactory/export", root=root)
    items = [dataset[i] for i in (0, len(dataset) - 1)]
    episodes = [
        {
            k: meta.episodes[e][k]
            for k in (
                "episode_index",
                "length",
                "dataset_from_index",
                "dataset_to_index",
                "episode_id",
                "tutor_id",
                "R",
                *(
                    f"videos/{key}/{column}"
                    for key in meta.video_keys
                    for column in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
                ),
            )
        }
        for e in range(meta.total_episodes)
    ]
    print(
        json.dumps(
            {
                "fps": meta.fps,
                "total_frames": meta.total_frames,
                "total_episodes": meta.total_episodes,
                "len": len(dataset),
                "num_episodes": dataset.num_episodes,
                "shapes": {k: list(v) for k, v in meta.shapes.items()},
                "names": meta.names,
                "task_index": meta.get_task_index(meta.tasks.index[0]),
                "tasks": list(meta.tasks.index),
                "episodes": episodes,
                "stats_keys": sorted(meta.stats),
                "video_keys": list(meta.video_keys),
                "video_files": [
                    str(meta.get_video_file_path(e, key))
                    for e in range(meta.total_episodes)
                    for key in meta.video_keys[:1]
                ],
                "decoded": DECODED,
                "items": [
                    {
                        k: (list(v.shape) if k in meta.video_keys else v.tolist())
                        if hasattr(v, "tolist")
                        else v
                        for k, v in item.items()
                    }
                    for item in items
                ],
            },
            allow_nan=True,
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
