"""The run executor shared by sweep and tune: every kind gives the same results in the tasks' order; bad
settings are refused before anything starts; run ids and configuration keys are stable; a configuration
change is named key by key."""
import pytest

from orchestrate import runs

TASKS = [({"plant.m": m, "seed": i},) for i, m in enumerate((1.5, 3.0, 4.5, 6.0, 7.5))]


@pytest.mark.parametrize("kind,workers", [("inprocess", 1), ("processes", 2)])
def test_every_executor_gives_the_results_in_the_tasks_order(kind, workers):
    want = [runs.config_key(*t) for t in TASKS]
    with runs.Executor(kind, workers, label="test") as ex:
        assert ex.map(runs.config_key, TASKS) == want
        assert sorted(ex.imap(runs.config_key, TASKS)) == list(enumerate(want))
        assert ex.slots == workers
    assert ex.scratch is None or not __import__("os").path.exists(ex.scratch)  # the scratch folder is removed


@pytest.mark.parametrize("args,message", [
    (("threads",), "executor 'threads': allowed inprocess, processes, dask"),
    (("processes", 0), "--workers = 0: must be >= 1"),
    (("processes", 2, "tcp://127.0.0.1:8786"), "runs on Dask, not on executor 'processes'"),
])
def test_bad_executor_settings_are_refused(args, message):
    with pytest.raises(runs.SweepError, match=message):
        runs.Executor(*args)


def test_run_ids_and_configuration_keys_are_stable():
    # the ids of existing results folders: a change here would rerun every stored run on resume
    assert runs.run_id({"plant.m": 3.0}) == runs.run_id({"plant.m": 3.0}) != runs.run_id({"plant.m": 3.0}, "k")
    assert runs.run_id({"b": 1, "a": 2}) == runs.run_id({"a": 2, "b": 1})
    assert len(runs.run_id({})) == 12 and len(runs.config_key({})) == 16
    assert runs.run_id({"plant.m": 3.0}) == "242501184d20"
    assert runs.config_key({"stop_time": 1.0}) == "0f04fefa1261ffb7"


def test_changed_keys_are_named():
    before = {"stop_time": 1.0, "signals": [[0.0, 1.0]], "backend": "fmu"}
    assert runs.changed_keys(before, {"stop_time": 1.0, "signals": ((0.0, 1.0),), "backend": "fmu"}) == []
    assert runs.changed_keys(before, {"stop_time": 2.0, "signals": [[0.0, 1.0]], "fmus": "x"}) == \
        ["backend", "fmus", "stop_time"]
