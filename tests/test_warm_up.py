"""A converting process's warm-up (clmatcap.batch.worker.warm_up): once per process, before its
first file, never in the way of a run, and the same outputs."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from clmatcap.batch import worker
from clmatcap.batch.executors import InProcessExecutor, make_executor
from clmatcap.decompose import fit_helper
from clmatcap.settings import Settings
from clmatcap.validation.bench import write_case


@pytest.fixture
def cold(monkeypatch):
    """This process as if it had converted nothing yet, with the warm-up turned on."""
    monkeypatch.setenv(worker.WARM_UP_ENV, "1")
    monkeypatch.setattr(worker, "_warmed_up", False)


def _leftovers() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob("clmatcap-warm-up-*")}


def test_it_converts_its_cases_once_and_leaves_nothing(cold, monkeypatch):
    before = _leftovers()
    seen = []
    real = worker._convert

    def recording(task):
        result = real(task)
        seen.append((Path(task.source).name, result["status"]))
        return result

    monkeypatch.setattr(worker, "_convert", recording)
    assert worker.warms_up()
    assert worker.warm_up() > 0.0
    suffix = {"sharp-noisy-8-bit": ".png"}
    cases = [(f"{name}-{size}{suffix.get(name, '.exr')}", "converted") for name, size in worker.WARM_UP_CASES]
    assert seen == cases
    assert not worker.warms_up() and worker.warm_up() == 0.0 and len(seen) == 2  # once per process
    assert _leftovers() == before


def test_it_takes_the_runs_settings_less_what_belongs_to_one_image(cold, monkeypatch):
    settings = Settings(
        disk=(900.0, 900.0, 850.0),  # off the warm-up's small images
        rois_low=((10, 10, 40, 40),),
        paraboloid_size=4096,
        opening="reference",
        working_space="encoded",
    )
    used = []

    def recording(task):
        used.append(task.settings)
        return {"status": "converted"}

    monkeypatch.setattr(worker, "_convert", recording)
    worker.warm_up(None, settings)
    assert len(used) == len(worker.WARM_UP_CASES)
    for s in used:
        assert s.disk is None and s.rois_low == () and s.paraboloid_size is None
        assert s.opening == "robust" and s.working_space == "encoded"


def test_a_failing_warm_up_is_not_the_runs_failure(cold, monkeypatch, tmp_path, caplog):
    def broken(task):
        raise RuntimeError("no device today")

    monkeypatch.setattr(worker, "_convert", broken)
    with caplog.at_level("DEBUG", logger="clmatcap.batch.worker"):
        assert worker.warm_up() >= 0.0
    assert "warm-up failed: no device today" in caplog.text
    monkeypatch.undo()
    monkeypatch.setattr(worker, "_warmed_up", True)
    source = write_case("constant", 64, tmp_path)
    task = worker.Task(0, str(source), str(tmp_path / "out"), "c", Settings(), False, None)
    assert worker.convert_task(task)["status"] == "converted"


def test_the_first_task_warms_the_process_up_first_and_only_it(cold, monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(worker, "warm_up", lambda device=None, settings=None: calls.append(settings) or 0.0)
    source = write_case("constant", 64, tmp_path)
    for k in range(2):
        task = worker.Task(k, str(source), str(tmp_path / "out"), f"c{k}", Settings(), False, None)
        assert worker.convert_task(task)["status"] == "converted"
        monkeypatch.setattr(worker, "_warmed_up", True)  # what the real warm_up sets
    assert len(calls) == 1 and calls[0] == Settings()


def test_the_outputs_are_the_same_after_a_warm_up(cold, ctx, tmp_path):
    source = write_case("sharp-noisy-8-bit", 96, tmp_path)
    worker.warm_up()
    warm = worker.convert_task(worker.Task(0, str(source), str(tmp_path / "a"), "m", Settings(), False, None))
    assert warm["status"] == "converted"
    from clmatcap.decompose.pipeline import decompose

    again = decompose(ctx, source)
    assert warm["components"]["low"]["nu"] == pytest.approx(again.low.estimate.nu, rel=0, abs=1e-6)
    assert np.isfinite(again.high.pmap).all()


def test_the_environment_turns_it_off(monkeypatch):
    monkeypatch.setattr(worker, "_warmed_up", False)
    monkeypatch.setenv(worker.WARM_UP_ENV, "0")
    assert not worker.warms_up() and worker.warm_up() == 0.0


def test_one_file_gets_the_fit_helper_while_the_process_is_still_to_warm_up(cold, monkeypatch):
    monkeypatch.setattr(fit_helper, "_helper", None)
    monkeypatch.setenv("CLMATCAP_FIT_HELPER", "1")
    single = make_executor(jobs=1, todo=1)
    try:
        assert isinstance(single, InProcessExecutor) and fit_helper.current() is not None
    finally:
        single.close()
    assert fit_helper.current() is None


def test_the_in_process_executor_warms_up_then_waits_for_its_helper_once(monkeypatch, tmp_path):
    order = []

    class Helper:
        def wait_ready(self, timeout):
            order.append(("helper", timeout))
            return True

    monkeypatch.setattr(worker, "warm_up", lambda device=None, settings=None: order.append("warm-up") or 0.0)
    monkeypatch.setattr(worker, "convert_task", lambda task: order.append(("convert", task.index)) or {})
    executor = InProcessExecutor()
    executor._helper = Helper()
    for k in range(2):
        executor.submit(worker.Task(k, "m.png", str(tmp_path), f"m{k}", Settings(), False, None))
    executor._helper = None
    from clmatcap.batch.executors import HELPER_READY_WAIT_S

    assert order == ["warm-up", ("helper", HELPER_READY_WAIT_S), ("convert", 0), ("convert", 1)]
