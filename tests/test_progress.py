"""Progress meters as a policy: host runs update them between chunks, traced runs (jit, grad, vmap) from the
graph; the meter never changes the numbers. On the landed main progress was a bool and said nothing
under a trace."""

import io

import jax
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.progress import ProgressMeter, TextProgress
from otmjax.sweep import traced_run

SCENE, PARAMS = scenes.get("consolidation", height=2.0, spacing=0.25)
T_END = 0.02  # 540 steps at 0.8 x CFL


class Log(ProgressMeter):
    def __init__(self, every=None):
        self.every, self.steps, self.closed = every, [], 0

    def update(self, step):
        self.steps.append(step)

    def close(self):
        self.closed += 1


def test_a_host_run_updates_the_meter_at_every_chunk_and_at_the_end():
    meter = Log()
    res = otmjax.simulate(SCENE, PARAMS, t_end=T_END, chunk=100, progress=meter)
    n = res.info["n_steps"]
    assert meter.steps == [*range(100, n, 100), n] and meter.closed == 1


# grad: test_robust.py::test_grad_with_progress (slow too)
@pytest.mark.slow  # ~40 s each on 2 cores; the host-run progress tests stay in the default suite
@pytest.mark.parametrize("transform", ["jit", "vmap"])
def test_a_traced_run_updates_the_meter_from_the_graph_and_gives_the_same_numbers(transform):
    dt = otmjax.simulate(SCENE, PARAMS, t_end=T_END, snapshot_times=()).info["dt"]
    n = round(T_END / dt)

    def pw_end(k, meter=None):
        return traced_run(SCENE, PARAMS.replace(k=k), t_end=T_END, dt=dt, progress=meter or False).probes["z=1"]["pw"][-1]

    meter = Log(every=100)
    k = np.array([1e-5, 2e-5]) if transform == "vmap" else float(PARAMS.k)
    wrap = {"jit": lambda f: f, "vmap": jax.vmap}[transform]
    with_meter = jax.jit(wrap(lambda k: pw_end(k, meter)))(k)
    assert meter.steps == [*range(100, n, 100), n]  # under vmap once per step reached, not per member
    # bit for bit: the same arithmetic (reverse mode sums the nested scans' cotangents in another order:
    # 1.0e-15 relative, measured)
    np.testing.assert_array_equal(with_meter, jax.jit(wrap(pw_end))(k))


def test_the_text_meter_prints_an_eta_and_ends_its_line():
    stream = io.StringIO()
    otmjax.simulate(SCENE, PARAMS, t_end=T_END, chunk=100, progress=TextProgress(interval=0.0, stream=stream))
    text = stream.getvalue()
    assert "step 540/540" in text and "ETA" in text and text.endswith("\n")
    with pytest.raises(ValueError, match="must be True, False or an otmjax.progress.ProgressMeter"):
        otmjax.simulate(SCENE, PARAMS, t_end=T_END, progress="yes")
    with pytest.raises(ValueError, match="every must be a whole number of steps >= 1"):
        TextProgress(every=0)
