"""The lobe fit's helper process (clmatcap.decompose.fit_helper): the same fits, and a fit that
goes on alone when the helper cannot help."""

from __future__ import annotations

import logging
import os
import signal

import numpy as np
import pytest

from clmatcap.batch.executors import InProcessExecutor, make_executor
from clmatcap.conventions import disk_mask, luminance
from clmatcap.decompose import fit_helper, lobes
from clmatcap.decompose.pipeline import decompose, matcap_from_array
from clmatcap.validation.bench import generate
from clmatcap.validation.groundtruth import Scene, SGLight, _unit, render_scene

# Three lights, two of them close (their highlights merge), on a noisy 8-bit-like image: not
# the model exactly, so the search takes both holds, its scans and one more light.
THREE = (
    SGLight(_unit((0.5, 0.6, 0.62)), 1.0),
    SGLight(_unit((0.42, 0.66, 0.62)), 0.6),
    SGLight(_unit((-0.7, -0.3, 0.6)), 0.5),
)


@pytest.fixture
def helper(monkeypatch):
    """A started helper, made this process's for the test."""
    h = fit_helper.Helper()
    assert h.wait_ready(120), "the fit helper did not start"
    monkeypatch.setattr(fit_helper, "_helper", h)
    yield h
    h.close()


def _scene_fit_args(seed: int = 0):
    scene = Scene("t", THREE, (0.5, 0.5, 0.5), 0.6, (0.4, 0.4, 0.4), 0.02)
    parts = render_scene(scene, 128)
    rng = np.random.default_rng(seed)
    lum = luminance(parts["image"]) + rng.normal(0.0, 0.004, parts["image"].shape[:2])
    disk = parts["disk"]
    return (lum, disk), {
        "trusted": disk_mask(disk),
        "seeds_high": luminance(parts["high"]),
        "seeds_low": luminance(parts["low"]),
        "nu_high_start": 0.01,
    }


def _same_fit(a: lobes.LobeFit, b: lobes.LobeFit) -> None:
    assert a.nu == b.nu and a.residual == b.residual and a.samples == b.samples
    np.testing.assert_array_equal(a.lights, b.lights)
    assert a.amplitudes.keys() == b.amplitudes.keys()
    for key in a.amplitudes:
        np.testing.assert_array_equal(a.amplitudes[key], b.amplitudes[key])


@pytest.mark.parametrize("seed", [0, 1])
def test_the_fit_is_the_same_bit_for_bit_with_the_helper(helper, monkeypatch, seed):
    args, kwargs = _scene_fit_args(seed)
    with_helper = lobes.fit_lobes(*args, **kwargs)
    assert helper.handed["refine"] >= 1  # it took part (the second hold's placement, at least)
    monkeypatch.setattr(fit_helper, "_helper", None)
    alone = lobes.fit_lobes(*args, **kwargs)
    _same_fit(with_helper, alone)


def test_a_decomposition_is_the_same_with_the_helper(ctx, helper, monkeypatch):
    matcap = matcap_from_array(generate("sharp-noisy-8-bit", 160), name="noisy")
    with_helper = decompose(ctx, matcap)
    assert helper.handed["refine"] > 0
    monkeypatch.setattr(fit_helper, "_helper", None)
    alone = decompose(ctx, matcap)
    for a, b in zip(with_helper.components, alone.components, strict=True):
        assert a.estimate.to_json() == b.estimate.to_json()
        np.testing.assert_array_equal(a.pmap, b.pmap)


def test_each_piece_handed_over_is_the_same_as_made_here(helper):
    model, z0 = _small_model()
    starts = [z0, z0 + np.array([0.5, -0.3, 0.1, 0.2])]
    here = [lobes._least_squares(model, z, tol=lobes.SEARCH_TOL) for z in starts]
    assert all(_same_refined(a, b) for a, b in zip(lobes._refine_each(model, starts), here, strict=True))
    assert helper.handed["refine"] == 1
    grid = [z0 + 0.05 * k for k in range(6)]
    assert lobes._costs(model, grid) == [model.cost(z) for z in grid]
    assert helper.handed["costs"] == 1


class _BusyAtFirst:
    """A helper that refuses the first ``busy`` requests, then computes the costs it is given
    (here, at once) and records which z's it took."""

    def __init__(self, busy: int):
        self.busy, self.taken = busy, []

    def try_costs(self, model, zs):
        if self.busy:
            self.busy -= 1
            return None
        self.taken.append(len(zs))
        answer = [model.cost(z) for z in zs]
        return type("Done", (), {"result": lambda self: answer})()


@pytest.mark.parametrize("busy", [0, 1, 3, 7, 20])
def test_a_helper_free_midway_takes_the_back_half_of_the_costs_left(monkeypatch, busy):
    model, z0 = _small_model()
    grid = [z0 + 0.05 * k for k in range(16)]
    fake = _BusyAtFirst(busy)
    monkeypatch.setattr(fit_helper, "_helper", fake)
    assert lobes._costs(model, grid) == [model.cost(z) for z in grid]
    # refused before each of this process's first costs, it takes half of what is left then
    assert fake.taken == ([(16 - busy) // 2] if busy < 15 else [])


def test_a_dead_helper_leaves_the_fit_to_this_process(helper, monkeypatch, caplog):
    args, kwargs = _scene_fit_args()
    helper._process.kill()
    helper._process.wait()
    with caplog.at_level(logging.WARNING, logger="clmatcap.decompose.fit_helper"):
        fit = lobes.fit_lobes(*args, **kwargs)
    assert not helper.alive
    assert "fit helper process stopped" in caplog.text
    monkeypatch.setattr(fit_helper, "_helper", None)
    _same_fit(fit, lobes.fit_lobes(*args, **kwargs))


def _same_refined(a, b) -> bool:
    """Two refinements (``_Refined``) equal bit for bit."""
    return a.x.tobytes() == b.x.tobytes() and a[1:] == b[1:]


def _small_model():
    theta = np.linspace(0.0, 1.2, 200)
    phi = np.linspace(-3.0, 3.0, 200)
    data = np.exp(-theta * theta / 0.2) + 0.5 * np.exp(-((theta - 0.5) ** 2) / 0.01) + 0.1
    return lobes._Model(theta, phi, data, ("low", "high"), 0.01), np.array([0.0, 0.0, 0.4, 0.5])


def test_a_helper_that_dies_while_refining_is_refined_for_here(helper):
    model, z0 = _small_model()
    pending = helper.try_refine(model, z0, None, lobes.SEARCH_TOL)
    assert pending is not None
    os.kill(helper._process.pid, signal.SIGKILL)
    helper._process.wait()
    with pytest.raises(fit_helper.HelperLost):
        pending.result()
    here = lobes._answer(pending, model, z0, None, lobes.SEARCH_TOL)
    assert _same_refined(here, lobes._least_squares(model, z0, tol=lobes.SEARCH_TOL))
    assert helper.try_refine(model, z0, None, lobes.SEARCH_TOL) is None  # gone for good


def test_a_busy_helper_takes_nothing_more_and_its_answer_is_exact(helper):
    model, z0 = _small_model()
    os.kill(helper._process.pid, signal.SIGSTOP)  # it cannot answer until continued
    try:
        pending = helper.try_refine(model, z0, None, lobes.SEARCH_TOL)
        assert pending is not None
        assert helper.try_refine(model, z0, None, lobes.SEARCH_TOL) is None
        assert helper.try_costs(model, [z0]) is None
    finally:
        os.kill(helper._process.pid, signal.SIGCONT)
    assert _same_refined(pending.result(), lobes._least_squares(model, z0, tol=lobes.SEARCH_TOL))
    costs = helper.try_costs(model, [z0, z0 + 0.1])
    assert costs.result() == [model.cost(z0), model.cost(z0 + 0.1)]


def test_ctrl_c_is_left_to_the_caller(helper):
    model, z0 = _small_model()
    os.kill(helper._process.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends the whole group
    pending = helper.try_refine(model, z0, None, lobes.SEARCH_TOL)
    assert pending is not None
    assert _same_refined(pending.result(), lobes._least_squares(model, z0, tol=lobes.SEARCH_TOL))
    assert helper.alive and helper._process.poll() is None


def test_the_environment_turns_the_helper_off(monkeypatch):
    monkeypatch.setattr(fit_helper, "_helper", None)
    monkeypatch.setenv("CLMATCAP_FIT_HELPER", "0")
    assert fit_helper.start() is None and fit_helper.current() is None


def test_one_conversion_at_a_time_over_several_files_gets_a_helper(monkeypatch):
    monkeypatch.setattr(fit_helper, "_helper", None)
    monkeypatch.setenv("CLMATCAP_FIT_HELPER", "1")
    single = make_executor(jobs=1, todo=1)
    assert isinstance(single, InProcessExecutor) and fit_helper.current() is None
    single.close()
    several = make_executor(jobs=1, todo=3)
    try:
        assert fit_helper.current() is not None
    finally:
        several.close()
    assert fit_helper.current() is None
