"""Time alignment: frames matched to trajectory rows by capture time, with dropped and duplicated
frames and per-camera clock offsets (estimated from image motion vs the robot's motion)."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.annotate import load_episode


@pytest.fixture(scope="module")
def degraded(sample_episode, tmp_path_factory):
    from pwkit.data.droid import read_droid_episode, read_droid_ground_truth, write_droid_episode
    from pwkit.sim._timing import degrade_camera_timing

    ep = read_droid_episode(sample_episode)
    gt, arrays = read_droid_ground_truth(sample_episode)
    faults = {}
    ext = [c for c in ep.cameras.values() if c.role != "wrist"]
    for c, (drop, dup, off) in zip(ext, [(3, 2, 150.0), (2, 3, -100.0)], strict=True):
        src = degrade_camera_timing(
            c, ep.timestamps_ms, drop=drop, duplicate=dup, clock_offset_ms=off, rng=1
        )
        faults[c.serial] = dict(drop=drop, dup=dup, offset=off, src=src)
    d = tmp_path_factory.mktemp("timing") / "ep"
    write_droid_episode(d, ep, ground_truth=gt, ground_truth_arrays=arrays)
    return d, faults


def test_drops_duplicates_and_offsets_are_found_and_reported(degraded):
    d, faults = degraded
    a = load_episode(d, work_width=320)
    for s, f in faults.items():
        rep = a.alignment["cameras"][s]
        assert rep["dropped_frames"] == f["drop"] and rep["duplicated_frames"] == f["dup"], rep
        assert rep["clock_offset_applied"], rep
        assert abs(rep["clock_offset_ms"] - f["offset"]) < 30, rep  # under half a 67 ms frame
        # each canonical frame shows the trajectory row it is matched to (a neighbour only
        # where that row's frame was dropped)
        shown = f["src"][a.cameras[s].frame_index]
        off = np.abs(shown - a.recording_index)
        assert off.max() <= 1 and (off > 0).sum() <= f["drop"], (shown, a.recording_index)


def test_frame_index_alignment_would_be_wrong(degraded):
    """Without the timestamps (frame i = row i) the same episode is off by several frames."""
    _, faults = degraded
    for f in faults.values():
        n = len(f["src"])
        shifted = np.abs(f["src"] - np.arange(n)) + abs(f["offset"]) / 67.0
        assert shifted.max() >= 2


def test_clean_episode_needs_no_correction(sample_episode):
    a = load_episode(sample_episode, work_width=320)
    for rep in a.alignment["cameras"].values():
        assert rep["dropped_frames"] == 0 and rep["duplicated_frames"] == 0
        assert not rep["clock_offset_applied"] or abs(rep["clock_offset_ms"]) < 30, rep
        assert rep["max_match_gap_ms"] <= 34
