"""The host loop's cadence (gem_mjx/host/cadence.py) against a direct reference: the chunk
boundaries that evaluate and checkpoint, for random chunk lengths and intervals."""

import numpy as np
import pytest

from gem_mjx import config
from gem_mjx.host.cadence import Cadence
from gem_mjx.schedule import Schedule


def _boundaries(cadence):
    return [(i + 1) * cadence.steps_per_chunk for i in range(cadence.chunks)]


def _reference_evaluations(cadence):
    """Each positive multiple of eval_every up to the end, moved to the first boundary at or
    after it; and the last boundary."""
    ends = _boundaries(cadence)
    out = {ends[-1]}
    if cadence.eval_every:
        for m in range(cadence.eval_every, ends[-1] + 1, cadence.eval_every):
            out.add(min(b for b in ends if b >= m))
    return sorted(out)


def _reference_checkpoints(cadence):
    """The boundaries whose chunk contains a positive multiple of checkpoint_every (its last
    step included), and the last boundary."""
    ends = _boundaries(cadence)
    out = {ends[-1]}
    for b in ends:
        if cadence.checkpoint_every and any(m % cadence.checkpoint_every == 0
                                            for m in range(b - cadence.steps_per_chunk + 1, b + 1)):
            out.add(b)
    return sorted(out)


def _run(cadence, start=0, next_eval=None):
    """The loop's use of the cadence: boundaries that evaluate and checkpoint."""
    step = start
    next_eval = cadence.next_evaluation(0) if start == 0 else next_eval
    evaluations, checkpoints = [], []
    for index in range(cadence.chunk_at(step), cadence.chunks):
        previous, step = step, cadence.step_after(index)
        if cadence.evaluates(index, step, next_eval):
            evaluations.append(step)
            next_eval = cadence.next_evaluation(step)
        if cadence.checkpoints(index, previous, step, stop_requested=False):
            checkpoints.append(step)
    return evaluations, checkpoints


@pytest.mark.parametrize("trial", range(200))
def test_evaluations_and_checkpoints_match_the_reference(trial):
    rng = np.random.default_rng(trial)
    per_chunk = int(rng.integers(1, 50))
    cadence = Cadence(steps_per_chunk=per_chunk, chunks=int(rng.integers(1, 40)),
                      eval_every=int(rng.choice([0, rng.integers(1, 300)])),
                      checkpoint_every=int(rng.choice([0, rng.integers(1, 300)])))
    evaluations, checkpoints = _run(cadence)
    assert evaluations == _reference_evaluations(cadence)
    assert checkpoints == _reference_checkpoints(cadence)


@pytest.mark.parametrize("trial", range(50))
def test_a_resume_goes_on_as_the_job_that_ran_through(trial):
    rng = np.random.default_rng(1000 + trial)
    cadence = Cadence(steps_per_chunk=int(rng.integers(1, 30)), chunks=int(rng.integers(2, 30)),
                      eval_every=int(rng.integers(1, 200)), checkpoint_every=int(rng.integers(1, 200)))
    through, _ = _run(cadence)
    stop = cadence.step_after(int(rng.integers(0, cadence.chunks - 1)))  # stopped after that chunk
    before = [s for s in through if s <= stop]
    saved = cadence.next_evaluation(before[-1]) if before else cadence.next_evaluation(0)
    resumed, _ = _run(cadence, start=stop, next_eval=cadence.resumed_next_evaluation(stop, saved))
    assert before + resumed == through
    # Resumed with eval_every changed to 0: only the last chunk evaluates; from 0 to E: the
    # next multiple of E after the resume step.
    assert Cadence(cadence.steps_per_chunk, cadence.chunks, 0, 0).resumed_next_evaluation(stop, saved) is None
    assert cadence.resumed_next_evaluation(stop, None) == (stop // cadence.eval_every + 1) * cadence.eval_every


def test_a_stop_request_checkpoints_at_once_and_steps_round_up_to_whole_chunks():
    cfg = config.load(["preset=tiny", "steps=1001", "eval_every=0", "checkpoint_every=0"])
    schedule = Schedule(num_envs=2, seed_steps=10, updates_per_step=2, pretrain_updates=10, scan_steps=50,
                        replay_rows=10)
    cadence = Cadence.of(cfg, schedule)
    assert (cadence.steps_per_chunk, cadence.chunks, cadence.total_steps) == (100, 11, 1100)
    assert not cadence.checkpoints(3, 300, 400, stop_requested=False)
    assert cadence.checkpoints(3, 300, 400, stop_requested=True)
    assert not cadence.evaluates(3, 400, None) and cadence.evaluates(10, 1100, None)
