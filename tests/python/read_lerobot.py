"""Reads a sonodojo LeRobot v3.0 export with pyarrow, pandas and Pillow (independent readers, the ones
LeRobot itself reads with) and prints what it found as JSON: the layout, info.json, the tasks as
LeRobot loads them (pandas, the task string as the index), the episodes file, each data file's schema
and row counts per episode, every row's values and its images decoded, and the stats' keys. The Rust
test that writes the data set compares these with the MCAP episodes it came from.

Usage: python read_lerobot.py DATASET_DIR
"""

import glob
import io
import json
import os
import sys

import pandas as pd
import pyarrow.parquet as pq
from PIL import Image


def decode(cell):
    """An image cell ({bytes, path}) decoded: its mode, size and pixel sum."""
    image = Image.open(io.BytesIO(cell["bytes"]))
    image.load()
    return {
        "format": image.format,
        "mode": image.mode,
        "size": list(image.size),
        "sum": int(sum(image.tobytes())),
    }


def main() -> None:
    root = sys.argv[1]
    files = sorted(
        os.path.relpath(p, root)
        for p in glob.glob(os.path.join(root, "**", "*"), recursive=True)
        if os.path.isfile(p)
    )
    with open(os.path.join(root, "meta", "info.json")) as f:
        info = json.load(f)
    tasks = pd.read_parquet(os.path.join(root, "meta", "tasks.parquet"))
    episodes = pq.read_table(
        os.path.join(root, "meta", "episodes", "chunk-000", "file-000.parquet")
    )
    data_files = sorted(glob.glob(os.path.join(root, "data", "*", "*.parquet")))
    schemas = {}
    rows = []
    for path in data_files:
        table = pq.read_table(path)
        schemas[os.path.relpath(path, root)] = {
            "fields": {field.name: str(field.type) for field in table.schema},
            "huggingface": json.loads(table.schema.metadata[b"huggingface"]),
        }
        for row in table.to_pylist():
            for key in ("observation.images.ultrasound", "observation.images.wrist"):
                row[key] = decode(row[key])
            row["file"] = os.path.relpath(path, root)
            rows.append(row)
    per_episode = {}
    for row in rows:
        per_episode[str(row["episode_index"])] = per_episode.get(str(row["episode_index"]), 0) + 1
    with open(os.path.join(root, "meta", "stats.json")) as f:
        stats = json.load(f)
    print(
        json.dumps(
            {
                "files": files,
                "info": info,
                "tasks": {
                    "index_name": tasks.index.name,
                    "columns": list(tasks.columns),
                    # What LeRobot does: tasks.iloc[task_index].name is the task string.
                    "by_index": [tasks.iloc[i].name for i in range(len(tasks))],
                    "task_index": [int(v) for v in tasks["task_index"]],
                },
                "episodes": {
                    "fields": {field.name: str(field.type) for field in episodes.schema},
                    "rows": episodes.to_pylist(),
                },
                "data": schemas,
                "rows_per_episode": per_episode,
                "rows": rows,
                "stats": {
                    key: {stat: value for stat, value in entry.items()}
                    for key, entry in stats.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
