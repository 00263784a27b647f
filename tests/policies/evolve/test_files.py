"""Run configs, checkpoints and history files: round trips and refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paretochair.daemon.cli import main
from paretochair.policies.errors import EvolutionError, PolicyError
from paretochair.policies.evolve.checkpoint import CheckpointStore, decode, encode
from paretochair.policies.evolve.config import (
    RunConfig,
    config_from_mapping,
    differences,
    load_run_config,
)
from paretochair.policies.evolve.history import History, read_history
from paretochair.policies.plot import plot_history


def test_run_config_from_yaml_with_types_checked(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("problem: anthrax\nseed: 3\nevaluations: 500\ntime: 10\np_min: 0.02\n")
    config = load_run_config(path)
    assert (config.problem, config.seed, config.evaluations) == ("anthrax", 3, 500)
    assert config.time == 10.0
    assert isinstance(config.time, float)
    for text, message in [
        ("seeds: 3\n", "unknown setting 'seeds'"),
        ("seed: true\n", "seed must be int"),
        ("population: 1\n", "population must be >= 2"),
        ("- 1\n", "mapping"),
        ("window: 4\nbatch: 8\n", "batch must be in"),
        ("local_search: newton\n", "local_search"),
    ]:
        path.write_text(text)
        with pytest.raises(EvolutionError, match=message) as err:
            load_run_config(path)
        assert str(path) in str(err.value)


def test_cli_budget_replaces_the_files_budget_and_workers_replace_a_scheduler():
    base = RunConfig(evaluations=5000, scheduler="tcp://127.0.0.1:1")
    changed = base.with_overrides({"time": 60.0, "workers": 2})
    assert (changed.evaluations, changed.time, changed.workers, changed.scheduler) == (
        None,
        60.0,
        2,
        None,
    )
    assert base.with_overrides({"seed": None}) == base


def test_differences_ignore_budget_and_execution_settings():
    recorded = RunConfig(seed=1, evaluations=100, workers=2).to_dict()
    assert differences(recorded, RunConfig(seed=1, evaluations=900, workers=0, batch=3)) == []
    assert differences(recorded, RunConfig(seed=2, population=50)) == ["population", "seed"]


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 5).flatmap(
        lambda n: st.tuples(
            st.just(n), st.lists(st.floats(allow_nan=False), min_size=n, max_size=n)
        )
    ),
    st.dictionaries(st.text(min_size=1, max_size=5), st.integers(), max_size=3),
)
def test_checkpoint_bytes_round_trip(data, meta):
    n, values = data
    arrays = {"a": np.array(values, dtype=np.float64), "b": np.arange(n, dtype=np.uint64)}
    back, back_meta = decode(encode(arrays, meta), "mem")
    assert back_meta == meta
    np.testing.assert_array_equal(back["a"], arrays["a"])
    assert back["b"].dtype == np.uint64


def test_damaged_checkpoints_are_refused_and_the_older_one_is_used(tmp_path):
    store = CheckpointStore(tmp_path, 0)
    store.save(10, {"x": np.arange(3.0)}, {"k": 1})
    store.save(20, {"x": np.arange(4.0)}, {"k": 2})
    store.save(30, {"x": np.arange(5.0)}, {"k": 3})
    assert sorted(p.name for p in store.directory.iterdir()) == [
        "ckpt-000000000020.npz",
        "ckpt-000000000030.npz",
    ]
    newest = store.directory / "ckpt-000000000030.npz"
    data = bytearray(newest.read_bytes())
    data[-5] ^= 0xFF
    newest.write_bytes(bytes(data))
    (store.directory / ".ckpt-000000000040.npz.abc.tmp").write_bytes(b"partial")
    latest = store.latest()
    assert latest is not None
    _, meta = latest
    assert meta == {"k": 2}
    with pytest.raises(EvolutionError, match="checksum"):
        decode(bytes(data), "x")
    with pytest.raises(EvolutionError, match="not a paretochair checkpoint"):
        decode(b"junk", "x")
    (store.directory / "ckpt-000000000020.npz").write_bytes(b"junk")
    with pytest.raises(EvolutionError, match="no usable checkpoint"):
        store.latest()


def test_history_round_trip_and_plot(tmp_path, capsys):
    history = History(problem="tiger", reference_point=(10.0, 1098.0), operators=("sbx", "ls-cg"))
    for run in (0, 1):
        for k in range(5):
            history.record(
                run=run,
                children=100 * k,
                evaluations=150 * k + 100,
                seconds=0.1 * k,
                hypervolume=1000.0 * k + run,
                archive_size=3 + k,
                shares=[0.9, 0.1],
            )
    path = tmp_path / "h.csv"
    history.save(path)
    back = read_history(path)
    assert back.problem == "tiger"
    assert back.reference_point == (10.0, 1098.0)
    np.testing.assert_array_equal(back.as_array(), history.as_array())
    png = tmp_path / "h.png"
    assert main(["policies", "plot", "--history", str(path), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(PolicyError, match="no rows"):
        plot_history(History("x", (1.0,), ("sbx",)), tmp_path / "e.png")
    path.write_text("run,children\n")
    with pytest.raises(EvolutionError, match="line 1"):
        read_history(path)
    assert main(["policies", "plot", "-o", str(png)]) == 1
    assert "either" in capsys.readouterr().err


def test_config_mapping_refuses_non_string_keys():
    with pytest.raises(EvolutionError, match="unknown setting 3"):
        config_from_mapping({3: 1})
