"""The resumable training loader: per-epoch order from (seed, epoch), skip on resume."""

import torch

from datamodules.resumable import EpochShuffleSampler, ResumableDataLoader


def test_epoch_order_is_a_function_of_seed_and_epoch():
    a, b = EpochShuffleSampler(50, seed=7), EpochShuffleSampler(50, seed=7)
    torch.manual_seed(0)
    first = list(a)
    torch.manual_seed(123)  # the global RNG does not enter
    assert list(b) == first and sorted(first) == list(range(50)) and first != list(range(50))
    a.set_epoch(1)
    assert list(a) != first and sorted(a) == list(range(50))
    assert list(EpochShuffleSampler(50, seed=8)) != first
    assert list(EpochShuffleSampler(5, seed=7, shuffle=False)) == [0, 1, 2, 3, 4]


def test_loader_state_resumes_the_epoch_after_the_batches_served():
    data = list(range(20))
    full = ResumableDataLoader(data, sampler=EpochShuffleSampler(20, seed=3), batch_size=4)
    full.sampler.set_epoch(2)
    batches = [b.tolist() for b in full]
    run = ResumableDataLoader(data, sampler=EpochShuffleSampler(20, seed=3), batch_size=4)
    run.sampler.set_epoch(2)
    it = iter(run)
    seen = [next(it).tolist(), next(it).tolist()]
    state = run.state_dict()
    assert state == {"epoch": 2, "batches_served": 2} and seen == batches[:2]
    resumed = ResumableDataLoader(data, sampler=EpochShuffleSampler(20, seed=3), batch_size=4)
    resumed.load_state_dict(state)
    rest = [b.tolist() for b in resumed]
    assert rest == batches[2:] and resumed.state_dict() == {"epoch": 2, "batches_served": 5}
    assert [b.tolist() for b in resumed] == batches  # the skip applies once; the next pass is whole
    # saved at the end of an epoch: nothing to skip in the next
    after = ResumableDataLoader(data, sampler=EpochShuffleSampler(20, seed=3), batch_size=4)
    after.load_state_dict({"epoch": 2, "batches_served": 5})
    after.sampler.set_epoch(3)
    assert sum(len(b) for b in after) == 20
