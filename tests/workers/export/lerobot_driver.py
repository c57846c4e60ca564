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


def main(root: str) -> None:
    _stand_in_torchvision()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("dfactory/export", root=root)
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
                "items": [
                    {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in item.items()}
                    for item in items
                ],
            },
            allow_nan=True,
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
