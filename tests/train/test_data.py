import numpy as np

from taskanchor_train.batches import sample_episode_steps, sample_frames
from taskanchor_train.data import action_chunks, chunks_on_plan, concatenate, load_demos


def test_action_chunks_repeat_the_last_action_past_the_end():
    actions = np.arange(10, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32)
    chunks = action_chunks(actions, np.array([0, 7]), horizon=5)
    assert chunks.shape == (2, 5, 2)
    assert chunks[0, :, 0].tolist() == [0, 1, 2, 3, 4]
    assert chunks[1, :, 0].tolist() == [7, 8, 9, 9, 9]


def test_a_chunk_is_on_plan_only_where_the_arm_executed_every_label_in_it():
    on_plan = np.array([True, True, False, True, True, True, True])
    assert chunks_on_plan(on_plan, np.array([0, 2, 3, 5]), horizon=3).tolist() == [
        False,  # frames 0-2 hold the miss at 2
        False,
        True,  # 3-5
        True,  # 5, 6 and then 6 again past the end, as action_chunks cuts it
    ]


def test_misses_load_as_chunks_the_action_loss_skips_and_plain_data_as_all_on_plan(demos, tmp_path):
    from taskanchor_sim.cli import main as sim

    misses = tmp_path / "misses"
    command = ["record", "--task", "LiftThreeTimes", "--episodes", "1", "--seed-start", "300"]
    assert sim([*command, "--misses", "1", "--out", str(misses)]) == 0
    load = lambda root: load_demos(root, ("main", "wrist"), 20, 2, progress=False)  # noqa: E731
    data, plain = load(misses), load(demos)
    assert 0 < data.on_plan.mean() < 1  # a blind lift before each of the three lifts
    frames = np.arange(data.num_frames)
    np.testing.assert_array_equal(data.planned(frames), np.flatnonzero(data.on_plan))
    assert plain.on_plan.all()
    both = concatenate([plain, data])
    np.testing.assert_array_equal(both.on_plan, np.concatenate([plain.on_plan, data.on_plan]))


def test_demos_load_every_other_frame_with_labels(demos):
    data = load_demos(demos, ("main", "wrist"), horizon=20, frame_stride=2, progress=False)
    assert data.num_episodes == 8 and len(data.instructions) == 8
    assert data.images.shape[1:] == (2, 96, 96, 3)
    assert len(data.state) == len(data.chunks) == len(data.coordinate) == data.num_frames
    for e in range(data.num_episodes):
        frames = np.arange(data.offsets[e], data.offsets[e + 1])
        assert set(data.episode_of(frames)) == {e}
        assert np.all(np.diff(data.milestone[frames]) >= 0)
    # chunk k starts at raw frame 2k: its first action is the label of that frame
    np.testing.assert_array_equal(data.chunks[1][0], data.chunks[0][2])


def test_episode_steps_start_at_the_first_frame_a_replanning_stride_apart(demos):
    data = load_demos(demos, ("main", "wrist"), horizon=20, frame_stride=2, progress=False)
    rng = np.random.default_rng(0)
    steps = sample_episode_steps(
        rng, data, np.arange(8), num_episodes=6, queries=3, memory_stride=5
    )
    for i, e in enumerate(steps.episodes):
        frames = steps.frames[i][steps.valid[i]]
        assert np.all(np.diff(frames) == 5)
        # as the server sees them: step k holds k memory frames, the first at the episode start
        assert frames[0] == data.offsets[e] and data.offsets[e + 1] - 5 <= frames[-1]
        assert frames[-1] < data.offsets[e + 1]
        assert np.all(steps.valid[i][steps.query[i]])
    assert steps.samples.shape == (18,)
    np.testing.assert_array_equal(steps.samples[:3], steps.frames[0][steps.query[0]])
    frames = sample_frames(rng, data, np.array([2]), 50)
    assert np.all(data.episode_of(frames) == 2)


def test_concatenated_datasets_keep_episodes_and_match_tasks_by_instruction(demos, tmp_path):
    from taskanchor_sim.cli import main as sim

    single = tmp_path / "one"
    assert sim(["record", "--task", "Checkout", "--episodes", "1", "--out", str(single)]) == 0
    load = lambda root: load_demos(root, ("main", "wrist"), 20, 2, progress=False)  # noqa: E731
    data, extra = load(demos), load(single)
    both = concatenate([data, extra])
    assert both.num_episodes == data.num_episodes + 1
    assert both.num_frames == data.num_frames + extra.num_frames
    assert both.instructions == data.instructions
    last = both.num_episodes - 1
    assert both.instructions[both.episode_task[last]] == extra.instructions[0]
    frames = np.arange(both.offsets[last], both.offsets[last + 1])
    np.testing.assert_array_equal(both.images[frames], extra.images)
    np.testing.assert_array_equal(both.chunks[frames], extra.chunks)
    assert set(both.episode_of(frames)) == {last}
