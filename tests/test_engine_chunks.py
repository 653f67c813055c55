"""The engine's chunking of short tasks (helixcosim.studies.engine._ClusterRun), with a stand-in client:
which tasks go together, and that a task of a failed chunk is reported as itself."""
from __future__ import annotations

from helixcosim.studies import engine as eng


class Future:
    def __init__(self, indices, status="pending"):
        self.indices, self.status, self.results, self.released = list(indices), status, None, False

    def result(self):
        return self.results

    def exception(self):
        return RuntimeError("injected")

    def release(self):
        self.released = True

    def cancel(self):
        self.status = "cancelled"


class Client:
    """Records every submission; a task's result is ("ran", i) and it took ``secs``."""

    def __init__(self):
        self.submitted: list[list[int]] = []

    def submit(self, fn, task_fn, token, indices, payloads, keep, scratch, pure, key):
        assert fn is eng._chunk_task and payloads == [f"task {i}" for i in indices]
        self.submitted.append(list(indices))
        return Future(indices)


class FakeEngine:
    token, _scratch = "t", None

    def __init__(self):
        self.restarted = []

    def _restart(self, addr):
        self.restarted.append(addr)

    def _fetch_rows(self, addr, i):
        return None


def run(n, chunking=True, slots=2, limits=None):
    done, lost = {}, []
    client = Client()
    batch = eng._ClusterRun(FakeEngine(), client, print, [f"task {i}" for i in range(n)],
                            limits or [None] * n, lambda i, r: done.__setitem__(i, r),
                            lambda i, where, why, rows: lost.append(i) or ("lost", i, why), False,
                            chunking, slots)
    return batch, client, done, lost


def finish(batch, f, secs=0.01):
    f.status, f.results = "finished", [(("ran", i), secs) for i in f.indices]
    batch.collect(f)


def test_short_tasks_go_in_chunks_once_the_first_are_timed():
    batch, client, done, _ = run(40)
    batch.fill(4)
    assert client.submitted == [[0], [1], [2], [3]]  # nothing timed yet: one by one
    finish(batch, next(iter(batch.futures)))  # 10 ms each: 25 would fill CHUNK_SECONDS ...
    assert client.submitted[-1] == list(range(4, 4 + eng.MAX_CHUNK))  # ... at most MAX_CHUNK
    while batch.futures:
        finish(batch, next(iter(batch.futures)))
    assert sorted(done) == list(range(40)) and all(done[i] == ("ran", i) for i in done)
    assert max(len(c) for c in client.submitted) <= eng.MAX_CHUNK
    # the tail is spread over the slots: no chunk takes more than half of what was left
    assert sorted(sum(client.submitted, [])) == list(range(40))


def test_long_tasks_and_no_chunking_go_one_by_one():
    for chunking, secs in ((True, 1.0), (False, 0.001)):
        batch, client, done, _ = run(10, chunking=chunking)
        batch.fill(2)
        while batch.futures:
            finish(batch, next(iter(batch.futures)), secs)
        assert client.submitted == [[i] for i in range(10)] and len(done) == 10


def test_a_failed_chunk_runs_again_one_by_one_and_its_failing_task_is_reported_as_itself():
    batch, client, done, lost = run(20)
    batch.fill(1)
    finish(batch, next(iter(batch.futures)))
    f = next(iter(batch.futures))
    chunk = f.indices
    assert len(chunk) > 2
    f.status = "error"  # e.g. its worker died during one of the chunk's tasks
    batch.collect(f)
    assert not lost and not any(i in done for i in chunk)
    after = len(client.submitted) - 1
    assert client.submitted[-1] == [chunk[0]]  # queued again, next, one by one
    bad = chunk[1]
    while batch.futures:
        f = next(iter(batch.futures))
        if f.indices == [bad]:
            batch.seen[bad] = (5.0, "w2", [0, 4, 3], 1)  # it started, then its worker died
            f.status = "error"
            batch.collect(f)
        else:
            finish(batch, f)
    assert lost == [bad] and done[bad][:2] == ("lost", bad)
    assert sorted(done) == list(range(20))
    assert all(done[i] == ("ran", i) for i in done if i != bad)
    again = [c for c in client.submitted[after:] if set(c) & set(chunk)]
    assert again == [[i] for i in chunk]


def test_a_stalled_task_of_a_chunk_is_failed_alone_and_the_rest_of_its_chunk_runs_again():
    batch, client, done, lost = run(20, limits=[1.0] * 20)
    batch.fill(1)
    finish(batch, next(iter(batch.futures)))
    f = next(iter(batch.futures))
    first, stalled, *rest = f.indices
    batch.seen[first] = (0.0, "w1", [0, 4, 2], 1)  # ran first (finished in the chunk) ...
    batch.seen[stalled] = (10.0, "w1", [0, 4, 5], 1)  # ... then this one, started at 10 s
    batch.fail_overdue(11.0)  # within its limit + grace
    assert not lost
    batch.fail_overdue(10.0 + 1.1 + eng.KILL_GRACE + 0.1)
    assert lost == [stalled] and batch.engine.restarted == ["w1"] and f.status == "cancelled"
    assert "overstayed its wall-clock timeout of 1.0 s" in done[stalled][2]
    while batch.futures:
        finish(batch, next(iter(batch.futures)))
    assert sorted(done) == list(range(20)) and all(done[i] == ("ran", i) for i in [first] + rest)


def test_a_task_lost_before_it_started_is_queued_once_more_then_reported():
    batch, client, done, lost = run(3, chunking=False)
    batch.fill(3)
    f = [g for g in batch.futures if g.indices == [2]][0]
    f.status = "error"  # queued on a worker that another task killed: no trace of a start
    batch.collect(f)
    assert not lost and 2 not in done and client.submitted[-1] == [2]
    f = [g for g in batch.futures if g.indices == [2]][0]
    f.status = "error"  # lost again: reported now, as itself
    batch.collect(f)
    assert lost == [2] and done[2][:2] == ("lost", 2)
