"""Demonstrations on disk in the LeRobotDataset v3 layout, with milestone annotations.

    from taskanchor_data import DatasetWriter, LeRobotDataset

    with DatasetWriter(root, fps=10, robot_type="taskanchor_mocap_gripper") as writer:
        writer.add_episode(task="put the block back", frames=frames)   # frames: list of dicts
    ds = LeRobotDataset(root)
    for ep in ds.episodes(progress=True):                              # EpisodeData
        ep.images["main"], ep.state, ep.action, ep.milestone, ep.coordinate, ep.success

Layout (Hugging Face LeRobot, codebase_version "v3.0"; LeRobot's own reader opens it):

    meta/info.json            codebase_version, robot_type, fps, total_episodes/frames/tasks,
                              chunks_size, data/video_files_size_in_mb, splits, data_path,
                              video_path, features {name: {dtype, shape, names}}
    meta/stats.json           {feature: {min, max, mean, std, count, q01, q10, q50, q90, q99}}
                              over the whole dataset (quantiles merged across episodes as
                              LeRobot does: see taskanchor_data.stats)
    meta/tasks.parquet        task (the instruction string) -> task_index
    meta/episodes/chunk-000/file-000.parquet
                              one row per episode: episode_index, tasks, length,
                              data/chunk_index, data/file_index, dataset_from_index,
                              dataset_to_index (global frame index range, end exclusive),
                              success, stats/<feature>/<stat>, and for video features
                              videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp}
    data/chunk-000/file-000.parquet, file-001.parquet, ...
                              one row per frame, many episodes per file (one row group each); a
                              new file starts once data_files_size_in_mb is reached, and a new
                              chunk-XXX folder every chunks_size files
    videos/observation.images.<cam>/chunk-000/file-000.mp4
                              only with StorageSettings(camera_dtype="video") (`taskanchor-sim
                              record --video`); many episodes per file, a new file past
                              video_files_size_in_mb (200, LeRobot 0.4.4's value)

Frame columns of data/*.parquet:

    observation.images.<cam>   image  [H, W, 3]  PNG bytes in a {bytes, path} struct (lossless)
    observation.state          float32 [S]       names x, y, z, yaw, opening
    action                     float32 [A]       names x, y, z, yaw, grip
    timestamp                  float32 [1]       frame_index / fps
    frame_index, episode_index, index, task_index    int64 [1]
    annotation.milestone       int64 [1]         m: milestones completed so far, 0 .. M
    annotation.num_milestones  int64 [1]         M: milestones of the task (same on every frame)
    annotation.coordinate      float32 [1]       the task coordinate p* = m / M
    annotation.objects         float32 [K]       optional: the task's bodies minus the gripper's
                                                 position (names object<i>.x/y/z), a training
                                                 target only, which the simulator records
    annotation.on_plan         bool [1]          optional: the arm executed this frame's action
                                                 (False where the recording steered it off the
                                                 labelling expert's plan: a miss made on
                                                 purpose, a policy's step), which the simulator
                                                 records

Annotating your own LeRobot v3 recording: add the three annotation.* columns to every frame of
its data/*.parquet files (m rises from 0 to M as the demonstration completes each milestone),
and list them in meta/info.json's "features" as
`{"dtype": "int64", "shape": [1], "names": null}` (milestone, num_milestones) and
`{"dtype": "float32", "shape": [1], "names": null}` (coordinate). Optionally add a boolean
`success` column to the episodes table. `LeRobotDataset` reads recordings without these columns
too (then `ep.milestone is None`), and `require_annotations()` raises a MissingAnnotationsError
saying what is missing. Image features may be dtype "image" or "video" (decoded with PyAV).

Opening a dataset in LeRobot: `LeRobotDataset(repo_id, root=ROOT)`. For video-backed datasets
LeRobot decodes with torchcodec by default, which loads the system's FFmpeg libraries; where no
system FFmpeg exists, pass `video_backend="pyav"` (PyAV's wheels bundle their own FFmpeg, the one
this package uses too). The q01/q99 stats are what LeRobot's QUANTILES normalisation needs.

Loading cost (PNG decoding dominates; `LeRobotDataset(root, decode_threads=N)` spreads it):
`taskanchor-bench dataset-load --episodes 50 --frames 300 --size 96`.
"""

from taskanchor_data.episode import EpisodeData, episode_from_frames
from taskanchor_data.errors import DatasetFormatError, MissingAnnotationsError
from taskanchor_data.features import FeatureSpec
from taskanchor_data.reader import LeRobotDataset
from taskanchor_data.video import VideoSettings
from taskanchor_data.writer import DatasetWriter, StorageSettings

__all__ = [
    "DatasetFormatError",
    "DatasetWriter",
    "EpisodeData",
    "FeatureSpec",
    "LeRobotDataset",
    "MissingAnnotationsError",
    "StorageSettings",
    "VideoSettings",
    "episode_from_frames",
]
